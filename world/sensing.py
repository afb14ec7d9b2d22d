"""What each robot perceives: the v-TVCS of Eq. (5) and the nine rangers."""

from __future__ import annotations

import numpy as np

from agent.geometry import wrap_angle
from world.shapes import ObstacleArrays


def relative_geometry(pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, N) distance and bearing of j in i's frame (Eq. 2, bearing in (-pi, pi])."""
    dx = pose[None, :, 0] - pose[:, None, 0]
    dy = pose[None, :, 1] - pose[:, None, 1]
    return np.hypot(dx, dy), wrap_angle(np.arctan2(dy, dx) - pose[:, None, 2])


def visibility(dist_m: np.ndarray, bearing_rad: np.ndarray, sensing_radius_m: float, fov_rad: float,
               alive: np.ndarray) -> np.ndarray:
    """Eq. (5): j in i's v-TVCS iff within R and inside i's field of view; only live members."""
    vis = (dist_m <= sensing_radius_m) & (np.abs(bearing_rad) <= 0.5 * fov_rad) & alive[None, :]
    np.fill_diagonal(vis, False)
    return vis


def _ray_circle(px, py, ux, uy, cx, cy, r):
    """Distance along unit rays (px,py)+t(ux,uy) to circles; inf on a miss. Broadcasting arrays."""
    ox, oy = cx - px, cy - py
    b = ox * ux + oy * uy
    disc = b * b - (ox * ox + oy * oy - r * r)
    t = b - np.sqrt(np.maximum(disc, 0.0))
    return np.where((disc >= 0) & (t >= 0), t, np.inf)


def _ray_rect(px, py, ux, uy, x0, x1, y0, y1):
    """Slab test: distance along unit rays to axis-aligned rectangles; inf on a miss."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_x, inv_y = 1.0 / ux, 1.0 / uy
        tx1, tx2 = (x0 - px) * inv_x, (x1 - px) * inv_x
        ty1, ty2 = (y0 - py) * inv_y, (y1 - py) * inv_y
    # rays parallel to a slab: inside it -> unbounded, outside -> miss
    tx_lo = np.where(ux == 0, np.where((px >= x0) & (px <= x1), -np.inf, np.inf), np.minimum(tx1, tx2))
    tx_hi = np.where(ux == 0, np.where((px >= x0) & (px <= x1), np.inf, -np.inf), np.maximum(tx1, tx2))
    ty_lo = np.where(uy == 0, np.where((py >= y0) & (py <= y1), -np.inf, np.inf), np.minimum(ty1, ty2))
    ty_hi = np.where(uy == 0, np.where((py >= y0) & (py <= y1), np.inf, -np.inf), np.maximum(ty1, ty2))
    t_in, t_out = np.maximum(tx_lo, ty_lo), np.minimum(tx_hi, ty_hi)
    hit = (t_out >= np.maximum(t_in, 0.0))
    return np.where(hit, np.maximum(t_in, 0.0), np.inf)


def rangers(
    pose: np.ndarray,
    body_xy: np.ndarray,
    body_radius_m: np.ndarray,
    obstacles: ObstacleArrays,
    centers_rad: np.ndarray,
    width_rad: float,
    max_range_m: float,
    self_index: np.ndarray | None = None,
) -> np.ndarray:
    """(N, S) ranger readings: distance from each robot's centre to the nearest surface in each sector.

    For a convex shape the nearest point inside a wedge is either the shape's nearest
    point (when its bearing lies inside the wedge) or a hit on one of the two edge rays.
    body_xy / body_radius_m are the robot bodies (self excluded via self_index[i] = own
    body row), circles and rects the static obstacles.
    """
    n, s = len(pose), len(centers_rad)
    out = np.full((n, s), max_range_m)
    if n == 0:
        return out
    half = 0.5 * width_rad
    circ_xy = np.concatenate([body_xy, obstacles.circles[:, :2]])
    circ_r = np.concatenate([body_radius_m, obstacles.circles[:, 2]])
    # circles: only pairs within reach
    d = np.hypot(circ_xy[None, :, 0] - pose[:, None, 0], circ_xy[None, :, 1] - pose[:, None, 1])
    near = d - circ_r[None, :] < max_range_m
    if self_index is not None:
        near[np.arange(n), self_index] = False
    ii, jj = np.nonzero(near)
    if len(ii):
        px, py, a = pose[ii, 0:1], pose[ii, 1:2], pose[ii, 2:3]
        cx, cy, r = circ_xy[jj, 0:1], circ_xy[jj, 1:2], circ_r[jj, None]
        dist = d[ii, jj][:, None]
        centre_bearing = wrap_angle(np.arctan2(cy - py, cx - px) - a - centers_rad[None, :])
        direct = np.where(np.abs(centre_bearing) <= half, np.maximum(dist - r, 0.0), np.inf)
        reading = direct
        for edge in (-half, half):
            ang = a + centers_rad[None, :] + edge
            reading = np.minimum(reading, _ray_circle(px, py, np.cos(ang), np.sin(ang), cx, cy, r))
        reading = np.where(dist <= r, 0.0, reading)
        np.minimum.at(out, ii, reading)
    if len(obstacles.rects):
        q = obstacles.rects
        px, py, a = pose[:, None, None, 0], pose[:, None, None, 1], pose[:, None, None, 2]
        x0, x1, y0, y1 = (q[None, :, None, k] for k in range(4))
        qx, qy = np.clip(px, x0, x1), np.clip(py, y0, y1)
        dist = np.hypot(qx - px, qy - py)
        cb = wrap_angle(np.arctan2(qy - py, qx - px) - a - centers_rad[None, None, :])
        reading = np.where((np.abs(cb) <= half) | (dist == 0), dist, np.inf)
        for edge in (-half, half):
            ang = a + centers_rad[None, None, :] + edge
            reading = np.minimum(reading, _ray_rect(px, py, np.cos(ang), np.sin(ang), x0, x1, y0, y1))
        out = np.minimum(out, reading.min(axis=1))
    return np.minimum(out, max_range_m)


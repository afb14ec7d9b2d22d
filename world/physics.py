"""Eq. (1) for every robot at once, with bodies that cannot pass through each other."""

from __future__ import annotations

import numpy as np

from agent.geometry import wrap_angle
from world.shapes import ObstacleArrays, distance_to_circles, distance_to_rects


def integrate(pose: np.ndarray, v_mps: np.ndarray, omega_radps: np.ndarray, dt_s: float) -> np.ndarray:
    """Eq. (1): x += v cos(alpha) T, y += v sin(alpha) T, alpha += omega T (alpha at the start of the tick)."""
    out = pose.copy()
    out[:, 0] += v_mps * np.cos(pose[:, 2]) * dt_s
    out[:, 1] += v_mps * np.sin(pose[:, 2]) * dt_s
    out[:, 2] = wrap_angle(pose[:, 2] + omega_radps * dt_s)
    return out


def _blocked(xy_new, xy_old, movable, body_radius_m, obstacles: ObstacleArrays):
    """Robots whose new position overlaps a body and comes closer to it than before."""
    n = len(xy_new)
    blocked = np.zeros(n, bool)
    for dist_fn, arr in ((distance_to_circles, obstacles.circles), (distance_to_rects, obstacles.rects)):
        if len(arr):
            new = dist_fn(xy_new, arr)
            old = dist_fn(xy_old, arr)
            blocked |= np.any((new < body_radius_m) & (new < old), axis=1)
    d_new = np.hypot(xy_new[:, None, 0] - xy_new[None, :, 0], xy_new[:, None, 1] - xy_new[None, :, 1])
    d_old = np.hypot(xy_old[:, None, 0] - xy_new[None, :, 0], xy_old[:, None, 1] - xy_new[None, :, 1])
    np.fill_diagonal(d_new, np.inf)
    np.fill_diagonal(d_old, np.inf)
    blocked |= np.any((d_new < 2 * body_radius_m) & (d_new < d_old), axis=1)
    return blocked & movable


def move(pose: np.ndarray, v_mps: np.ndarray, omega_radps: np.ndarray, dt_s: float, body_radius_m: float,
         obstacles: ObstacleArrays) -> tuple[np.ndarray, np.ndarray]:
    """Integrate, then refuse (stall) every translation that would overlap a body; turning is kept.

    Refusals are resolved to a fixed point so the outcome does not depend on robot order.
    Returns (new pose, refused mask).
    """
    proposed = integrate(pose, v_mps, omega_radps, dt_s)
    refused = np.zeros(len(pose), bool)
    movable = v_mps > 0
    for _ in range(len(pose) + 1):
        xy = np.where(refused[:, None], pose[:, :2], proposed[:, :2])
        newly = _blocked(xy, pose[:, :2], movable & ~refused, body_radius_m, obstacles)
        if not newly.any():
            break
        refused |= newly
    out = proposed.copy()
    out[refused, :2] = pose[refused, :2]
    return out, refused

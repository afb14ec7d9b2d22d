"""Simplified polar VFH for anti-collision and obstacle avoidance, paper Eqs. (14)-(20)."""

from __future__ import annotations

from functools import lru_cache

import numpy as np


def sector_density(rangers_m: np.ndarray, safe_distance_m: float) -> np.ndarray:
    """Eq. (15): f(k) = (1 - min(d_s, d(k)) / d_s)^2 per sector."""
    return (1.0 - np.minimum(safe_distance_m, rangers_m) / safe_distance_m) ** 2


@lru_cache(maxsize=8)
def smoothing_weights(window: int) -> np.ndarray:
    """Eq. (16): w(i) = (l - |i| + 1) / sum, for i = -l..l."""
    i = np.arange(-window, window + 1)
    w = (window - np.abs(i) + 1).astype(float)
    w = w / w.sum()
    w.flags.writeable = False  # cached: shared by every call
    return w


def smoothed_density(rangers_m: np.ndarray, safe_distance_m: float, window: int) -> np.ndarray:
    """Eq. (14): rho_k = sum_i w(i) f(k + i); neighbours outside the FOV weigh 0 (Eq. 16)."""
    f = sector_density(rangers_m, safe_distance_m)
    return np.convolve(f, smoothing_weights(window)[::-1], mode="same")


def choose_sector(rho: np.ndarray, target_sector: int, side: int = 0, tol: float = 1e-12,
                  rangers_m: np.ndarray | None = None) -> int:
    """Eq. (17): the unique argmin of rho, else the minimiser closest to the target sector.

    Sectors are indexed -a..a (0 = straight ahead); further ties go to the smaller |k|.
    side (+1 left, -1 right, 0 none) keeps a robot going round an obstacle on the side
    it chose first: without it, a blocked target direction makes it flip between the
    free sectors either side every tick and stall (a VFH local minimum).
    Given rangers_m, a tie between k and -k goes to the side whose readings add up to
    more (the more open side); otherwise, and on a tie there too, to the right.
    """
    a = (len(rho) - 1) // 2
    ks = np.arange(-a, a + 1)
    cands = ks[rho <= rho.min() + tol]
    if side and np.any(cands * side >= 0):
        cands = cands[cands * side >= 0]
    if len(cands) == 1:
        return int(cands[0])
    dist = np.abs(cands - target_sector)
    best = cands[dist == dist.min()]
    best = best[np.abs(best) == np.abs(best).min()]  # ascending: a pair k, -k is (-k, k)
    if rangers_m is not None and len(best) == 2:
        left, right = float(rangers_m[a + 1:].sum()), float(rangers_m[:a].sum())
        if left > right:
            return int(best[1])
    return int(best[0])


def avoidance_command(
    rangers_m: np.ndarray,
    target_sector: int,
    safe_distance_m: float,
    window: int,
    step_rad: float,
    v_cap_mps: float,
    omega_max_radps: float,
    side: int = 0,
    touch_m: float = 0.0,
    open_side: bool = False,
) -> tuple[float, float, int]:
    """Eqs. (17)-(20): (v, omega, k_s).

    The paper's v = rho_min cos(k_s beta) is a distance, not a speed: scale the speed cap
    by the clearance in the chosen sector over d_s, by the nearest reading over d_s / 2,
    and by cos(k_s beta), never negative (a sector behind the shoulder turns the robot in
    place). omega turns toward the
    chosen sector, limited by omega_max (left positive). Within touch_m of something in
    front it turns in place away from it. open_side: choose_sector's tie rule by the readings.
    """
    rho = smoothed_density(rangers_m, safe_distance_m, window)
    k_s = choose_sector(rho, target_sector, side, rangers_m=rangers_m if open_side else None)
    a = (len(rangers_m) - 1) // 2
    clearance = min(1.0, float(rangers_m[k_s + a]) / safe_distance_m)
    # and slow down with whatever is nearest, wherever it is: a free sector beside a robot that is
    # closing in is not free for long (two robots side by side otherwise drive into each other)
    crowding = min(1.0, float(np.min(rangers_m)) / (0.5 * safe_distance_m))
    v = v_cap_mps * clearance * crowding * max(0.0, float(np.cos(k_s * step_rad)))
    omega = min(max(k_s * step_rad, -omega_max_radps), omega_max_radps)
    k_near = int(np.argmin(rangers_m)) - a
    if rangers_m[k_near + a] < touch_m and abs(k_near * step_rad) < 0.5 * np.pi:
        # touching something in front: any move forward closes on it and is refused, so two robots
        # nose to nose would stall for ever; turn in place away from it until it is behind the shoulder
        away = -1.0 if k_near > 0 else 1.0 if k_near < 0 else (1.0 if k_s >= 0 else -1.0)
        return 0.0, away * omega_max_radps, k_s
    return v, omega, k_s


def sector_of(bearing_rad: float, step_rad: float, half_sectors: int) -> int:
    """The sector index (-a..a) containing a direction in the robot's frame (clipped to the FOV)."""
    return int(min(max(round(bearing_rad / step_rad), -half_sectors), half_sectors))

"""Angles and frame changes shared by the controller and the world."""

from __future__ import annotations

import math

import numpy as np

TWO_PI = 2.0 * math.pi


def wrap_angle(angle_rad):
    """Wrap to (-pi, pi]; works on floats and numpy arrays."""
    if isinstance(angle_rad, np.ndarray):
        return math.pi - np.mod(math.pi - angle_rad, TWO_PI)
    return math.pi - (math.pi - float(angle_rad)) % TWO_PI  # float: numpy scalar arithmetic is slow, not different


def bearing_rad(from_xy, from_heading_rad: float, to_xy) -> float:
    """Eq. (2)/(5) bearing phi_ij of a point in the frame of a robot at from_xy heading from_heading_rad."""
    dx = to_xy[0] - from_xy[0]
    dy = to_xy[1] - from_xy[1]
    return float(wrap_angle(math.atan2(dy, dx) - from_heading_rad))


def polar_to_local(range_m: float, bearing: float) -> tuple[float, float]:
    """Eq. (2): (l, phi) in a robot's frame -> (x, y) in that frame."""
    return range_m * math.cos(bearing), range_m * math.sin(bearing)


def rotate(x: float, y: float, angle_rad: float) -> tuple[float, float]:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return c * x - s * y, s * x + c * y


def in_field_of_view(bearing: float, fov_rad: float) -> bool:
    """Eq. (5) visual-field test: the FOV is symmetric about the heading (250 deg -> +-125 deg)."""
    return abs(bearing) <= 0.5 * fov_rad

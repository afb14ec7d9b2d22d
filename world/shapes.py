"""Static obstacles: circles and axis-aligned rectangles, as arrays for vectorised queries."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Circle:
    x_m: float
    y_m: float
    radius_m: float


@dataclass(frozen=True)
class Rect:
    x_min_m: float
    x_max_m: float
    y_min_m: float
    y_max_m: float


@dataclass(frozen=True)
class ObstacleArrays:
    circles: np.ndarray  # (C, 3): x, y, radius
    rects: np.ndarray  # (Q, 4): x_min, x_max, y_min, y_max

    @staticmethod
    def build(obstacles) -> ObstacleArrays:
        circles = [(o.x_m, o.y_m, o.radius_m) for o in obstacles if isinstance(o, Circle)]
        rects = [(o.x_min_m, o.x_max_m, o.y_min_m, o.y_max_m) for o in obstacles if isinstance(o, Rect)]
        return ObstacleArrays(np.array(circles, float).reshape(-1, 3), np.array(rects, float).reshape(-1, 4))


def walls_around(x_range_m: tuple[float, float], y_range_m: tuple[float, float], thickness_m: float = 1.0
                 ) -> list[Rect]:
    """Four wall slabs just outside an arena."""
    (x0, x1), (y0, y1), t = x_range_m, y_range_m, thickness_m
    return [
        Rect(x0 - t, x1 + t, y0 - t, y0),
        Rect(x0 - t, x1 + t, y1, y1 + t),
        Rect(x0 - t, x0, y0, y1),
        Rect(x1, x1 + t, y0, y1),
    ]


def distance_to_rects(xy: np.ndarray, rects: np.ndarray) -> np.ndarray:
    """(N, Q) distance from points to rectangles (0 inside)."""
    if len(rects) == 0:
        return np.full((len(xy), 0), np.inf)
    qx = np.clip(xy[:, 0:1], rects[None, :, 0], rects[None, :, 1])
    qy = np.clip(xy[:, 1:2], rects[None, :, 2], rects[None, :, 3])
    return np.hypot(qx - xy[:, 0:1], qy - xy[:, 1:2])


def distance_to_circles(xy: np.ndarray, circles: np.ndarray) -> np.ndarray:
    """(N, C) distance from points to circle surfaces (negative inside)."""
    if len(circles) == 0:
        return np.full((len(xy), 0), np.inf)
    return np.hypot(xy[:, 0:1] - circles[None, :, 0], xy[:, 1:2] - circles[None, :, 1]) - circles[None, :, 2]

"""Realtime: has a sensor frame come too late to be answered in time? A robot that falls behind (more robots than
cores) finds its frames queued; answering each in turn, it acts on ever older ones (201 robots on two cores: a p99 of
1,035 ms from a frame going out to its command coming in). A frame that came after its tick's deadline is skipped
instead: its answer would be late, and acted on only if the newer frame, out already, were answered late too.

A frame's age is its transit, arrival less the world's stamp, over the least transit seen lately: the two clocks
need not agree (another machine's is offset by any constant), and a bad stamp is forgotten within two windows."""

from __future__ import annotations

import math

WINDOW_FRAMES = 50  # the least transit is kept over the last 50-100 frames (5-10 s at dt = 0.1 s)


class FrameAge:
    def __init__(self, window_frames: int = WINDOW_FRAMES):
        self.window = window_frames
        self.least_s = self.before_s = math.inf  # the least transit of this window, and of the one before
        self.count = 0

    def age_s(self, transit_s: float) -> float:
        """How much longer than the least transit of the last one or two windows this frame took (0 for the
        quickest)."""
        if self.count == self.window:
            self.before_s, self.least_s, self.count = self.least_s, math.inf, 0
        self.count += 1
        self.least_s = min(self.least_s, transit_s)
        return transit_s - min(self.least_s, self.before_s)

    def too_late(self, arrived_s: float, sent_s: float, due_s: float) -> bool:
        """Whether a frame sent at sent_s for a deadline at due_s (the world's clock) came, at arrived_s (this
        robot's), past its deadline. One whose deadline had passed before it went out is not: the world is
        behind, and a late answer is the newest it will have (skipping those froze every robot's command)."""
        age_s = self.age_s(arrived_s - sent_s)
        return due_s > sent_s and age_s > due_s - sent_s

"""Snapshots: the swarm at chosen moments of a run (vform sim/report --snapshots), as the paper's figures show it.

A moment is a sim time in seconds, or a word: `first` (the first formed window's start), `formed` (the run's
formed_at_s, the final window's start) or `end` (the last tick). Each is drawn at the first tick at or after it."""

from __future__ import annotations

import argparse
import math

import numpy as np

WORDS = ("first", "formed", "end")
DEFAULT_MOMENTS = "0,first,formed,end"


def moments(text: str) -> tuple:
    """argparse type: 'T,T,...' of seconds >= 0 and the words above, in the order given."""
    out = []
    for item in (t.strip() for t in text.split(",")):
        if item in WORDS:
            out.append(item)
            continue
        try:
            t = float(item)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{item!r} is neither seconds nor one of {', '.join(WORDS)}") from None
        if not (math.isfinite(t) and t >= 0):
            raise argparse.ArgumentTypeError(f"{item!r}: a moment is >= 0 s")
        out.append(t)
    return tuple(out)


class Frames:
    """Every tick's poses, parts, life and targets, compact (float32 and small ints: 16 bytes a robot a tick, 96 MB
    for a whole 3,000 s `large` run), from world/state-like dicts; then the frames for the moments asked for."""

    def __init__(self):
        self.time_s: list[float] = []
        self.rows: list[tuple] = []

    def add(self, msg: dict) -> None:
        self.time_s.append(float(msg["time_s"]))
        self.rows.append((np.asarray(msg["pose"], np.float32).reshape(-1, 3), np.asarray(msg["role"], np.int8),
                          np.asarray(msg["alive"], bool), np.asarray(msg["target"], np.int32)))

    def pick(self, asked: tuple, summary: dict) -> list[tuple]:
        """(title, poses, roles, alive, targets) for each moment asked, in order; a word whose moment the run did not
        reach (never formed) and a time past the run's end are left out; moments on one tick share its frame."""
        if not self.rows:
            return []
        times = np.array(self.time_s)
        out, drawn = [], {}  # tick -> its frame's place in out
        for m in asked:
            if m == "end":
                t, name = float(times[-1]), "end"
            else:
                t = summary.get("first_formed_at_s") if m == "first" else summary.get("formed_at_s") \
                    if m == "formed" else m
                name = {"first": "first formed", "formed": "formed"}.get(m, "")
                if t is None or t > times[-1] + 1e-9:
                    continue
            k = int(np.searchsorted(times, t - 1e-9))
            if k not in drawn:
                drawn[k] = len(out)
                out.append([f"t = {times[k]:.1f} s", [], *self.rows[k]])
            if name:
                out[drawn[k]][1].append(name)
        return [(title + (f" ({', '.join(names)})" if names else ""), *rest) for title, names, *rest in out]

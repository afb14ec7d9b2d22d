"""Snapshots: the swarm at chosen moments of a run (vform sim/report --snapshots), as the paper's figures show it.

A moment is a sim time in seconds, or a word: `first` (the first formed window's start), `formed` (the run's
formed_at_s, the final window's start) or `end` (the last tick). Each is drawn at the first tick at or after it."""

from __future__ import annotations

import argparse
import math

import numpy as np

from world.metrics import FormationTracker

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
    """The ticks a run's snapshots can need, kept as the run goes (world/state-like dicts): the first tick at or after
    each time asked, the start of the first formed window and of the final one, and the last tick. A handful of ticks
    however long the run (keeping every tick took 96 MB for a whole 3,000 s `large` run). The formed windows are found
    as the run's own monitor finds them, from each tick's `formed` and `settled` (a tick without them: not formed)."""

    def __init__(self, asked: tuple, hold_s: float):
        self.asked = asked
        self.pending = sorted({m for m in asked if not isinstance(m, str)})  # seconds not reached yet
        self.tracker = FormationTracker(hold_s)
        self.kept: dict[float, dict] = {}  # time_s -> the tick's message
        self.streak = self.settle = self.last = None  # (time_s, message): current formed run's start, disturbances' end

    def add(self, msg: dict) -> None:
        t, tr = float(msg["time_s"]), self.tracker
        here, running, settled, windows = (t, msg), tr.run_start_s is not None, tr.settle_time_s is not None, \
            len(tr.windows)
        final = tr.update(t, bool(msg.get("formed", False)), bool(msg.get("settled", False)))
        if tr.run_start_s is None or not running:
            self.streak = here if tr.run_start_s is not None else None
        if tr.settle_time_s is not None and not settled:
            self.settle = here
        if tr.windows and not windows:  # the first formed window: it started at the current run's start
            self.kept.setdefault(self.streak[0], self.streak[1])
        if final is not None:  # the final window starts at its run's start or, if later, at the disturbances' end
            start = self.streak if self.streak[0] >= final - 1e-9 else self.settle
            self.kept.setdefault(start[0], start[1])
        while self.pending and t >= self.pending[0] - 1e-9:
            self.pending.pop(0)
            self.kept.setdefault(t, msg)
        self.last = here

    def pick(self, summary: dict) -> list[tuple]:
        """(title, poses, roles, alive, targets) for each moment asked, in order, the run's summary telling when it
        formed; a word whose moment the run did not reach (never formed) and a time past the run's end are left out;
        moments on one tick share its frame."""
        if self.last is None:
            return []
        kept = {**self.kept, self.last[0]: self.last[1]}
        times = np.array(sorted(kept))
        out, drawn = [], {}  # tick's time -> its frame's place in out
        for m in self.asked:
            if m == "end":
                t, name = float(times[-1]), "end"
            else:
                t = summary.get("first_formed_at_s") if m == "first" else summary.get("formed_at_s") \
                    if m == "formed" else m
                name = {"first": "first formed", "formed": "formed"}.get(m, "")
                if t is None or t > times[-1] + 1e-9:
                    continue
            at = float(times[int(np.searchsorted(times, t - 1e-9))])
            if at not in drawn:
                drawn[at] = len(out)
                msg = kept[at]
                out.append([f"t = {at:.1f} s", [], np.asarray(msg["pose"], float).reshape(-1, 3),
                            np.asarray(msg["role"], np.int8), np.asarray(msg["alive"], bool),
                            np.asarray(msg["target"], np.int32)])
            if name:
                out[drawn[at]][1].append(name)
        return [(title + (f" ({', '.join(names)})" if names else ""), *rest) for title, names, *rest in out]

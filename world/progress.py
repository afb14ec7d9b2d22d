"""Progress on stderr: a redrawn line on a terminal, a plain line every half minute elsewhere (a log file, CI);
and the --trace option that writes above it."""

from __future__ import annotations

import argparse
import sys
import time

from agent.argtypes import positive_seconds


def add_trace_option(parser: argparse.ArgumentParser) -> None:
    """--trace S, as `vform sim`, `vform run` and the world process take it (world.monitor.tracer)."""
    parser.add_argument("--trace", type=positive_seconds, metavar="S",
                        help="every S simulated seconds, write to stderr who is in slot and why the others are not")


PLAIN_EVERY_S = 30.0  # wall seconds between the lines written where stderr is no terminal


class Progress:
    def __init__(self, label: str, total_s: float, enabled: bool | None = None, plain: bool = True):
        self.label = label
        self.total_s = total_s
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self.plain = plain and not self.enabled  # a run of twenty minutes is not silent in a log
        self._last = 0.0
        self.start()

    def start(self) -> None:
        """Count wall time from now (the world: from tick 0, after its robots came up, as its summary does)."""
        self.t0 = self._last_plain = time.perf_counter()

    def update(self, sim_time_s: float, extra: str = "") -> None:
        now = time.perf_counter()
        if self.plain and now - self._last_plain >= PLAIN_EVERY_S:
            self._last_plain = now
            sys.stderr.write(f"{self.label}: t = {sim_time_s:.1f}/{self.total_s:.0f} s simulated, "
                             f"{now - self.t0:.0f} s wall, {extra}\n")
            sys.stderr.flush()
        if not self.enabled or now - self._last < 0.2:
            return
        self._last = now
        frac = min(1.0, sim_time_s / self.total_s) if self.total_s else 0.0
        bar = "#" * int(frac * 30)
        sys.stderr.write(f"\r{self.label} [{bar:<30}] t={sim_time_s:7.1f}/{self.total_s:.0f} s "
                         f"wall {now - self.t0:6.1f} s {extra}\x1b[K")
        sys.stderr.flush()

    def note(self, text: str) -> None:
        """A line of its own on stderr, above the progress line (whether or not stderr is a terminal)."""
        sys.stderr.write(("\r\x1b[K" if self.enabled else "") + text + "\n")
        sys.stderr.flush()
        self._last = 0.0  # redraw the bar at the next update

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()
            self.enabled = False  # closed once: the world closes it before it waits for its logger, and on any exit

"""Progress on stderr: a redrawn line on a terminal, a plain line every half minute elsewhere (a log file, CI);
the --trace option that writes above it; and stderr written from a thread of its own on a terminal."""

from __future__ import annotations

import argparse
import contextlib
import io
import queue
import sys
import threading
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


HELD_WRITES = 20_000  # writes held for a terminal that takes none (Ctrl-S): an hour of the bar; later ones dropped


class _Behind(io.RawIOBase):
    """What is written goes out from a thread of its own, in order; the writer waits for nothing."""

    def __init__(self, under):
        super().__init__()
        self.under = under  # the binary stream it stands in for
        self.held: queue.SimpleQueue = queue.SimpleQueue()
        self.thread = threading.Thread(target=self._write_out, name="stderr-behind", daemon=True)
        self.thread.start()

    def writable(self) -> bool:
        return True

    def fileno(self) -> int:
        return self.under.fileno()

    def isatty(self) -> bool:
        return self.under.isatty()

    def write(self, data) -> int:
        if self.held.qsize() < HELD_WRITES:
            self.held.put(bytes(data))
        return len(data)

    def _write_out(self) -> None:
        while (data := self.held.get()) is not None:
            view = memoryview(data)
            try:
                while view:  # a raw stream (python -u) can take part of it
                    view = view[self.under.write(view) or len(view):]
                self.under.flush()
            except (OSError, ValueError):
                pass  # the terminal's own failure (its hang-up is dropped below): nothing a run can mend

    def finish(self) -> None:
        """Write out what is held, and stop the thread."""
        self.held.put(None)
        self.thread.join()


@contextlib.contextmanager
def stderr_behind():
    """On a terminal, stderr (the progress bar, warnings) is written from a thread of its own while inside: a
    terminal that stops taking output (Ctrl-S, a stalled SSH link) holds that thread, not the caller. A realtime
    run's world went from 2.0 to 2.9 simulated seconds in 5 s of Ctrl-S, its clock held by its progress line. What
    is held is written at the end (waiting for Ctrl-Q if need be)."""
    stream = sys.stderr
    if stream is None or not hasattr(stream, "buffer") or not stream.isatty():
        yield
        return
    stream.flush()
    behind = _Behind(stream.buffer)
    # a line one write, as before: the world's and the launcher's lines share the terminal
    sys.stderr = io.TextIOWrapper(behind, encoding=stream.encoding, errors=stream.errors, line_buffering=True)
    try:
        yield
    finally:
        with contextlib.suppress(OSError, ValueError):
            sys.stderr.flush()
        sys.stderr = stream
        behind.finish()

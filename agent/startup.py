"""What a swarm process sets before numpy loads."""

from __future__ import annotations

import os
import sys


def one_blas_thread() -> None:
    """numpy's OpenBLAS starts a worker thread per extra core as it loads, and that cost each robot process
    0.15 s of CPU to start (median of 8, `import agent.process`: 0.49 s against 0.35 s), 201 of them on two
    cores. Nothing here multiplies matrices. Call before numpy is imported; a value already set wins."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def whole_lines_on_stderr() -> None:
    """A swarm's processes share one log file (runs/<id>/processes.log). Python writes stderr through at once,
    so print() makes two writes, its text and then its newline, and lines of 201 robots ending together came out
    spliced ("...exitingrobot 2: ..."): 359 of 8,000 lines from 40 processes. Buffered to the line, each line is
    one write, and one write to a file opened for appending lands whole."""
    if hasattr(sys.stderr, "reconfigure"):  # a TextIOWrapper, as Python makes it
        sys.stderr.reconfigure(write_through=False, line_buffering=True)


def quiet_interrupt() -> None:
    """Until the process sets handlers of its own (as soon as it has something to close), Ctrl-C ends it at once as
    SIGTERM does, not with a KeyboardInterrupt traceback out of whatever it was importing or opening (the first
    0.7 s of a world's start). A SIGINT ignored by the parent (a job started with '&' by a script) stays ignored."""
    import signal

    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, signal.SIG_DFL)

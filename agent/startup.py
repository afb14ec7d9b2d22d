"""What a swarm process sets before numpy loads."""

from __future__ import annotations

import contextlib
import errno
import faulthandler
import io
import os
import signal
import stat
import sys
import threading

# Ctrl-C, SIGTERM, SIGHUP (its terminal hung up: a window closed, an SSH session dropped) and Ctrl-\ (SIGQUIT, whose
# default ended a launcher at once, its children with it and its run's summary lost) end a process alike: what it
# was writing is written, what it started is stopped
ENDING_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT)
STACKS_SIGNAL = signal.SIGUSR2  # where a process is stuck: every thread's stack on stderr (stacks_on_signal)
SAY_AT_END_S = 0.5  # a second signal's line waits this long for a terminal that takes no output (Ctrl-S)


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
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, signal.SIG_DFL)


def end_at_once(said: str, code: int) -> None:
    """A second signal's end: said on stderr if it can be (a terminal hung up fails the write, which raised in the
    handler instead of ending; one that takes no output, Ctrl-S, holds it), then the process ends there, waiting
    for nothing (a Zenoh close can hang)."""
    saying = threading.Thread(target=_say, args=(said.encode() + b"\n",), daemon=True)
    saying.start()
    saying.join(SAY_AT_END_S)
    os._exit(code)


def _say(line: bytes) -> None:
    with contextlib.suppress(OSError):
        os.write(2, line)


def stacks_on_signal() -> None:
    """At STACKS_SIGNAL, every thread's Python stack on stderr, the process going on. Written by faulthandler's C
    handler, so a main thread waiting in native code (a Zenoh call) answers too. Without a stderr, nothing."""
    with contextlib.suppress(AttributeError, ValueError, OSError):
        faulthandler.register(STACKS_SIGNAL, file=sys.__stderr__, all_threads=True)


def swarm_process() -> None:
    """What a robot, a world and a logger set as they start, before numpy loads. Their stacks at STACKS_SIGNAL from
    here, not from once their Zenoh session is open: a robot waits in its open up to --wait-world for a router
    (60 s as vform run starts it), and there the signal's default ended it instead of saying where it was."""
    quiet_interrupt()
    one_blas_thread()
    outlast_the_terminal()  # before the stacks' handler takes stderr's descriptor: a closed one is /dev/null
    whole_lines_on_stderr()
    stacks_on_signal()


def on_ending_signals(handler) -> dict:
    """handler for each of ENDING_SIGNALS; the handlers it replaced, to put back. A SIGHUP ignored stays ignored: a
    run started with nohup goes on past its terminal."""
    return {s: signal.signal(s, handler) for s in ENDING_SIGNALS
            if s != signal.SIGHUP or signal.getsignal(s) != signal.SIG_IGN}


def second_signal_ends(said: str, code: int) -> None:
    """From here on a second of ENDING_SIGNALS ends the process at once (end_at_once), wherever its main thread
    is; the first is left to the handlers (on_ending_signals), to close what the process opened. A Python handler
    runs only between the main thread's bytecodes, and a Zenoh close can wait in native code: a robot whose router
    had stopped (SIGSTOP) 2 s before took 10 s to close, a second signal doing nothing meanwhile. Python's own C
    handler writes each handled signal's number to the wake-up descriptor at once; a thread reads them."""
    readable, writable = os.pipe()
    os.set_blocking(writable, False)  # set_wakeup_fd's rule: a signal never waits on a full pipe
    signal.set_wakeup_fd(writable, warn_on_full_buffer=False)
    ending = {int(s) for s in ENDING_SIGNALS}

    def count() -> None:
        seen = 0
        while numbers := os.read(readable, 64):
            seen += sum(n in ending for n in numbers)  # other handled signals (a world's SIGUSR1) come here too
            if seen >= 2:
                end_at_once(said, code)

    threading.Thread(target=count, name="second-signal", daemon=True).start()


def interrupt(signum, frame) -> None:
    """A handler: SIGTERM, SIGHUP and SIGQUIT end what runs as Ctrl-C does (its finally blocks remove what it made)."""
    raise KeyboardInterrupt


@contextlib.contextmanager
def ending_signals(handler=interrupt):
    """on_ending_signals(handler) inside the block, the handlers it replaced put back at its end."""
    old = on_ending_signals(handler)
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


class _Outlasting(io.RawIOBase):
    """A standard stream's file descriptor that outlasts what it writes to. Once a write fails because the terminal
    hung up (EIO) or the pipe's reader is gone (EPIPE), the descriptor is pointed at /dev/null, and what was to
    be written is dropped, rather than raised in the middle of writing a run's summary and recording."""

    def __init__(self, fd: int):
        super().__init__()
        self.fd = fd

    def writable(self) -> bool:
        return True

    def fileno(self) -> int:
        return self.fd

    def isatty(self) -> bool:
        return os.isatty(self.fd)

    def write(self, data) -> int:
        try:
            return os.write(self.fd, data)
        except OSError as exc:
            if exc.errno not in (errno.EIO, errno.EPIPE):
                raise
            null = os.open(os.devnull, os.O_WRONLY)
            os.dup2(null, self.fd)  # Zenoh's and Rerun's own lines go there too, and a write no longer fails
            os.close(null)
            return len(data)


def outlast_the_terminal() -> None:
    """stdout and stderr on a terminal or a pipe survive its end (a closed terminal, `| head` done): a write there
    drops its text instead of failing. Such a failure was a traceback out of the progress line, the process ended
    with its Zenoh session open, and that waits for ever at exit: a run told nothing of its terminal's end
    (`& disown`, `setsid`) never ended once it closed. Files are left as they are (their errors, say a full
    disk, are said).
    A standard descriptor closed (`2>&-`) is /dev/null from here: a file the process opens would take its number,
    and its children start with it closed too (the world of `vform run ... 2>&-` exited before tick 0)."""
    for fd in (0, 1, 2):
        try:
            os.fstat(fd)
        except OSError:
            null = os.open(os.devnull, os.O_RDWR)  # the lowest number free: fd itself
            if null != fd:
                os.dup2(null, fd)
                os.close(null)
    for number, name in ((1, "stdout"), (2, "stderr")):
        stream = getattr(sys, name)
        if stream is None:  # closed as Python started; print() to None writes to stdout (a --json run's object)
            setattr(sys, name, io.TextIOWrapper(io.BufferedWriter(_Outlasting(number)), errors="backslashreplace",
                                                line_buffering=True))
            continue
        try:
            fd = stream.fileno()
            kind = os.fstat(fd).st_mode
        except (AttributeError, OSError, ValueError):  # not on a file descriptor (pytest's capture)
            continue
        below = getattr(stream, "buffer", None)
        if _Outlasting in (type(below), type(getattr(below, "raw", None))) or not (stat.S_ISCHR(kind)
                                                                                  or stat.S_ISFIFO(kind)):
            continue
        stream.flush()
        raw = _Outlasting(fd)
        # as Python made it: unbuffered (python -u, PYTHONUNBUFFERED) writes each text through to the descriptor
        setattr(sys, name, io.TextIOWrapper(raw if isinstance(below, io.RawIOBase) else io.BufferedWriter(raw),
                                            encoding=stream.encoding, errors=stream.errors,
                                            line_buffering=stream.line_buffering, write_through=stream.write_through))

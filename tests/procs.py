"""Helpers for tests that start real processes."""

from __future__ import annotations

import contextlib
import os
import re
import subprocess
import time
from pathlib import Path


def pids_with(text: str) -> list[int]:
    """Live processes whose command line contains text (zombies excluded)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            stat = (d / "stat").read_text()
        except OSError:
            continue
        if text in cmd and ") Z " not in stat:
            out.append(int(d.name))
    return out


def wait_until(pred, timeout_s: float, step_s: float = 0.1) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(step_s)
    return bool(pred())


def pid_alive(pid: int) -> bool:
    """The process is there and not a zombie (exited, not yet reaped by its parent)."""
    try:
        return ") Z " not in Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False


def main_thread_stacks(dump: str) -> list[list[str]]:
    """The main thread's stacks in faulthandler's dumps (its "File" lines, innermost first), one a dump: the thread
    whose outermost frame is a module's. Not the one marked "Current thread": that mark is for the thread the signal
    reached when it is a Python thread, and the kernel gives a process's signal to any of its threads, Zenoh's and
    Rerun's native ones too (then every thread is a plain "Thread", one run in some hundreds)."""
    stacks: list[list[str]] = []
    for line in dump.splitlines():
        if re.match(r"(Current thread|Thread) 0x[0-9a-f]+ \(most recent call first\):$", line):
            stacks.append([])
        elif stacks and line.startswith('  File "'):
            stacks[-1].append(line)
    return [s for s in stacks if s and s[-1].endswith(" in <module>")]


@contextlib.contextmanager
def killed_if_left(p: subprocess.Popen):
    """Whatever the test asserts inside, p does not outlive it: killed and reaped if it is still running."""
    try:
        yield p
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()

import ctypes
import os
import signal
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
VENV_BIN = Path(sys.executable).parent
PR_SET_CHILD_SUBREAPER = 36  # linux/prctl.h
# multiprocessing's helper, started by a test's spawn pool, serves this process until it exits, by design
RESOURCE_TRACKER = "from multiprocessing.resource_tracker import main"
LINGER_S = float(os.environ.get("VFORM_TEST_LINGER_S", "10"))  # how long a test's processes may take to end


def pytest_configure(config):
    # orphans of the processes tests start (a launcher's robots, had it died first) come to this process, not to
    # init, so the check below sees every process a test left behind, however it was left
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0)


def _descendants(root: int) -> dict[int, tuple[int, str, str]]:
    """pid -> (parent pid, state letter, command line) of every process under root, from /proc."""
    procs = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
        except OSError:  # gone meanwhile
            continue
        state, ppid = stat[stat.rindex(")") + 2:].split()[:2]
        procs[int(d.name)] = (int(ppid), state, cmd)
    out, todo = {}, [root]
    while todo:
        parent = todo.pop()
        for pid, info in procs.items():
            if info[0] == parent and pid not in out:
                out[pid] = info
                todo.append(pid)
    return out


def _reap_zombies() -> None:
    for pid, (ppid, state, _) in _descendants(os.getpid()).items():
        if ppid == os.getpid() and state == "Z":
            try:
                os.waitpid(pid, os.WNOHANG)
            except ChildProcessError:  # reaped by its Popen meanwhile
                pass


@pytest.fixture(autouse=True)
def leaves_no_process_behind():
    """Every test: once it is over, no process it started (or theirs) is still running; any that is gets killed and
    fails the test, named."""
    yield
    deadline = time.monotonic() + LINGER_S
    while True:
        _reap_zombies()
        left = {pid: info for pid, info in _descendants(os.getpid()).items()
                if info[1] != "Z" and RESOURCE_TRACKER not in info[2]}
        if not left or time.monotonic() > deadline:
            break
        time.sleep(0.2)
    for pid in left:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    if left:
        time.sleep(0.5)
        _reap_zombies()
        pytest.fail(f"{len(left)} processes still running {LINGER_S:g} s after the test: "
                    + "; ".join(f"{pid} {cmd[:120]}" for pid, (_, _, cmd) in sorted(left.items())[:8]))


@pytest.fixture
def vform():
    """The installed vform console script."""
    exe = VENV_BIN / "vform"
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "deploy.cli"]


@pytest.fixture
def env():
    e = dict(os.environ)
    e["PYTHONPATH"] = str(ROOT)
    return e

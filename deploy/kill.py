"""vform kill: signal robots of a swarm that `vform run` started on this host, by robot id."""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import signal
from pathlib import Path

from world.scenario import ScenarioError

SIGNALS = {"KILL": signal.SIGKILL, "STOP": signal.SIGSTOP, "CONT": signal.SIGCONT, "TERM": signal.SIGTERM}


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # it exists, under another user
        pass
    return True


def find_run(runs_dir: str, run: str | None) -> Path:
    """The run's folder: `run` as a run id under runs_dir or as a path, else the newest run still going."""
    if run is not None:
        for d in (Path(runs_dir) / run, Path(run)):
            if (d / "pids.json").exists():
                return d
        raise ScenarioError(f"--run {run!r}: no run there (looked for {Path(runs_dir) / run / 'pids.json'})")
    going = []
    for f in Path(runs_dir).glob("*/pids.json"):
        try:
            if _alive(int(json.loads(f.read_text())["launcher"])):
                going.append(f)
        except (OSError, ValueError, KeyError):
            continue
    if not going:
        raise ScenarioError(f"no run is going under {runs_dir}/ (start one with vform run, or pass --run)")
    return max(going, key=lambda f: f.stat().st_mtime).parent


def _cmdline(pid: int) -> list[str]:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")
    except OSError:
        return []


def _is_robot(pid: int, robot: int, run_id: str) -> bool:
    """The pid still runs this robot of this run (a pid of a robot that ended may have been reused)."""
    args = _cmdline(pid)
    pairs = set(zip(args, args[1:], strict=False))
    return ("--id", str(robot)) in pairs and ("--run-id", run_id) in pairs


LOCK_FILE = "launcher.lock"


@contextlib.contextmanager
def holding_run(run_dir: Path, run_id: str):
    """Hold the run folder for one launch: an flock on its launcher.lock, which the kernel lets go of when the
    file closes or its process ends, however it ends (its children do not inherit it). Held by another launch,
    of this process or another, the run is still going and its files would be written over mid-run: a
    ScenarioError naming the folder and, from its pids.json, the launcher's pid."""
    try:
        f = open(run_dir / LOCK_FILE, "a")  # closed on leaving, or at once if refused
    except OSError as exc:
        raise ScenarioError(f"cannot write {run_dir / LOCK_FILE}: {exc.strerror}") from None
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.close()
        raise ScenarioError(f"--run-id {run_id}: that run is still going in {run_dir}{_its_launcher(run_dir)}: "
                            "give another --run-id, or another --runs-dir") from None
    with f:
        yield


def _its_launcher(run_dir: Path) -> str:
    try:
        launcher = int(json.loads((run_dir / "pids.json").read_text())["launcher"])
    except (OSError, ValueError, KeyError, TypeError):  # not written yet: the run is starting
        return ""
    return f" (its launcher is pid {launcher})" if _alive(launcher) else ""


def signal_robots(run_dir: Path, robots: list[int], sig: str = "KILL") -> list[tuple[int, int | None]]:
    """Send sig to each robot's process; returns (robot, pid) per robot, pid None when it was not running."""
    d = json.loads((run_dir / "pids.json").read_text())
    out = []
    for r in robots:
        pid = d["pids"].get(f"robot-{r}")
        if pid is None or not _is_robot(pid, r, d["run_id"]):
            out.append((r, None))
            continue
        os.kill(pid, SIGNALS[sig])
        out.append((r, pid))
    return out

"""vform kill: signal robots of a swarm that `vform run` started on this host, by robot id."""

from __future__ import annotations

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


def _runs(pid: int, run_id: str, *more: tuple[str, str]) -> bool:
    """The pid still runs a process of this run (a pid of one that ended may have been reused): its command line
    has --run-id run_id, and each (option, value) of more."""
    args = _cmdline(pid)
    pairs = set(zip(args, args[1:], strict=False))
    return ("--run-id", run_id) in pairs and all(m in pairs for m in more)


def _is_robot(pid: int, robot: int, run_id: str) -> bool:
    return _runs(pid, run_id, ("--id", str(robot)))


def run_going(run_dir: Path, run_id: str) -> int | None:
    """The launcher's pid, if the run whose pids.json is in run_dir is still going: its launcher runs, and so does
    its world, or the launcher's own command line names the run (it is past its world, writing the summary)."""
    try:
        d = json.loads((run_dir / "pids.json").read_text())
        launcher, world = int(d["launcher"]), d["pids"].get("world")
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None
    if launcher == os.getpid() or not _alive(launcher):
        return None
    if (world is not None and _runs(int(world), run_id)) or _runs(launcher, run_id):
        return launcher
    return None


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

"""vform kill: signal robots of a swarm that `vform run` or `vform robots` started on this host, by robot id, or
a vform run's world or logger, or a vform world's alone."""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import json
import os
import signal
from pathlib import Path

from agent.leads_file import NAME as LEADS_FILE
from agent.startup import STACKS_SIGNAL
from world.scenario import ScenarioError

SIGNALS = {"KILL": signal.SIGKILL, "STOP": signal.SIGSTOP, "CONT": signal.SIGCONT, "TERM": signal.SIGTERM,
           "USR2": STACKS_SIGNAL}  # USR2: the process writes where its threads are, and goes on
# a vform run's processes beside its robots, by what follows -m in their command lines (or vform: vform world alone)
OTHERS = {"world": "world", "logger": "viz"}
DEFAULT_RUN_ID = "default"  # a robot's, the world's and the logger's --run-id when none is given


# the robot leading now, as the world's status file says (an heir once the first leader died), or on a host of vform
# robots only its robots' leads files
LEADER = "leader"


def target(text: str) -> int | str:
    """A robot id, leader, world or logger (argparse's type for vform kill's targets)."""
    if text in OTHERS or text == LEADER:
        return text
    if text.isdigit():
        return int(text)
    raise argparse.ArgumentTypeError(f"a robot id (0 is the first leader), leader, world or logger (got {text!r})")


def leader_of(world_dir: Path) -> int | None:
    """The robot that leads now, from the status file the world writes each tick into its vform run's folder, or a
    vform world's alone (world_dir); robot 0 before the first tick; None while none does (the leader died, and no
    heir has yet taken over)."""
    try:
        leader = json.loads((world_dir / "status.json").read_text())["leader"]
        return None if leader is None else int(leader)
    except FileNotFoundError:  # the world has not served its first tick
        return 0
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ScenarioError(f"{world_dir / 'status.json'}: no leader in it ({exc})") from None


def leads_here(group_dirs: list[Path]) -> int | None:
    """The robot that says it leads among those vform robots started on this host (where the world's status is not):
    one whose leads file is in its group's folder and whose process still runs, lowest id first as the world has it.
    None when none of them does: the leader runs on another host, or it died and no heir has yet taken over."""
    ids = []
    for folder in group_dirs:
        try:
            d = json.loads((folder / "pids.json").read_text())
            run_id, pids = str(d["run_id"]), dict(d["pids"])
        except (OSError, ValueError, KeyError, TypeError):  # ended since it was found
            continue
        ids += [i for i, pid in robot_pids(pids).items()
                if (folder / LEADS_FILE.format(id=i)).exists() and runs_as(pid, i, run_id)]
    return min(ids, default=None)


def robot_pids(pids: dict) -> dict[int, int]:
    """{robot id: pid} of a pids.json's processes, the robots among them (robot-N)."""
    return {int(n): pid for name, pid in pids.items() if (n := name.removeprefix("robot-")).isdigit()}


def robots_listed(run_dirs: list[Path]) -> list[int]:
    """The ids of the robots started in these run folders (running or not), in order."""
    ids: set[int] = set()
    for folder in run_dirs:
        try:
            ids.update(robot_pids(json.loads((folder / "pids.json").read_text())["pids"]))
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            continue
    return sorted(ids)


def named(who: int | str) -> str:
    """As vform kill says it: robot 3, the world."""
    return f"the {who}" if isinstance(who, str) else f"robot {who}"


def started_by(folder: Path, pids: dict) -> str:
    """What started the processes a run folder lists: vform run (the folder named for its run id), vform robots
    (RUN_ID-robots-PID: robots only) or vform world (RUN_ID-world-PID: a world alone, its pids.json says so)."""
    return pids.get("started_by") or ("vform run" if folder.name == pids["run_id"] else "vform robots")


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # it exists, under another user
        pass
    return True


def going_runs(runs_dir: str) -> list[tuple[Path, str]]:
    """(folder, run id) of each run under runs_dir whose launcher (vform run, or vform robots) is alive."""
    going = []
    for f in sorted(Path(runs_dir).glob("*/pids.json")):
        try:
            d = json.loads(f.read_text())
            if pid_alive(int(d["launcher"])):
                going.append((f.parent, str(d["run_id"])))
        except (OSError, ValueError, KeyError, TypeError):
            continue
    return going


def find_runs(runs_dir: str, run: str | None) -> list[Path]:
    """The folders of a run on this host: `run` as a run folder's name under runs_dir or as a path, or as the run id
    of the runs going (each `vform robots` of it has a folder of its own, RUN_ID-robots-PID); else of the one run
    going. With several runs going, which one is meant is not guessed: a ScenarioError names them."""
    going = going_runs(runs_dir)
    if run is not None:
        named = [d for d in (Path(runs_dir) / run, Path(run)) if (d / "pids.json").exists()][:1]
        folders = named + [d for d, rid in going if rid == run and d not in named]
        if not folders:
            raise ScenarioError(f"--run {run!r}: no run there (looked for {Path(runs_dir) / run / 'pids.json'}, and "
                                f"for runs going under {runs_dir}/ with that run id)")
        return folders
    ids = sorted({rid for _, rid in going})
    if not ids:
        raise ScenarioError(f"no run is going under {runs_dir}/ (start one with vform run, or pass --run)")
    if len(ids) > 1:
        raise ScenarioError(f"{len(ids)} runs are going under {runs_dir}/ ({', '.join(ids)}): give the one you mean "
                            "with --run RUN_ID")
    return [d for d, _ in going]


def _cmdline(pid: int) -> list[str]:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")
    except OSError:
        return []


def runs_as(pid: int, who: int | str, run_id: str) -> bool:
    """The pid still runs this robot (or the world, the logger) of this run (a pid of one that ended may have been
    reused)."""
    args = _cmdline(pid)
    pairs = set(zip(args, args[1:], strict=False))
    if isinstance(who, str):  # python -m world, as vform run starts it, or vform world alone
        own = ("-m", OTHERS[who]) in pairs or any(Path(a).name in ("vform", "deploy.cli") and b == OTHERS[who]
                                                  for a, b in pairs)
    else:
        own = ("--id", str(who)) in pairs
    return own and _run_id_of(args) == run_id


def _run_id_of(args: list[str]) -> str:
    """The run id a process's command line gives it, as its parser reads it: the last --run-id (also as
    --run-id=ID), else the parsers' default. A vform robots without --run-id runs its robots as run 'default', and
    they were taken for not running."""
    run_id = DEFAULT_RUN_ID
    for arg, value in zip(args, [*args[1:], None], strict=True):
        if arg == "--run-id" and value is not None:
            run_id = value
        elif arg.startswith("--run-id="):
            run_id = arg.removeprefix("--run-id=")
    return run_id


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
    return f" (its launcher is pid {launcher})" if pid_alive(launcher) else ""


def handles(pid: int, signum: int) -> bool:
    """Whether the process has a handler of its own for signum (its SigCgt mask in /proc)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    caught = int(next(line for line in status.splitlines() if line.startswith("SigCgt:")).split()[1], 16)
    return bool(caught >> (signum - 1) & 1)


def signal_processes(run_dirs: list[Path], targets: list[int | str],
                     sig: str = "KILL") -> list[tuple[int | str, int | None, Path, bool]]:
    """Send sig to each target's process (a robot id, world or logger), found in whichever of the run's folders
    lists it running; returns (target, pid, folder, sent) per target, pid None when it was not running (and the
    folder then the first). USR2 is not sent to a process still starting, without its handler yet: the signal's
    default would have ended it."""
    runs = [(d, json.loads((d / "pids.json").read_text())) for d in run_dirs]
    out = []
    for who in targets:
        name = who if isinstance(who, str) else f"robot-{who}"
        found = next(((d, pid) for d, p in runs if (pid := p["pids"].get(name)) is not None
                      and runs_as(pid, who, p["run_id"])), None)
        if found is None:
            out.append((who, None, run_dirs[0], False))
            continue
        sent = sig != "USR2" or handles(found[1], STACKS_SIGNAL)
        if sent:
            os.kill(found[1], SIGNALS[sig])
        out.append((who, found[1], found[0], sent))
    return out

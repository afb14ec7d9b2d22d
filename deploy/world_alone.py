"""vform world on a host of its own (a run over several machines): its pid and its status in a folder under runs/,
RUN_ID-world-PID, so that vform ps lists it there and vform kill finds it (a vform run's world is in its run's
folder already)."""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import sys
import tempfile
from pathlib import Path

WORLD_ALONE = "vform world"  # a pids.json's started_by
TEMP_PREFIX = "vform-world-"  # a temporary folder's, for the summary of a world given no --summary-out


@contextlib.contextmanager
def listed(rest: list[str], runs_dir: str = "runs"):
    """The world's options, with --status-out into its folder added (a --status-out given is linked there instead);
    the folder goes when the world ends. Options the world's parser refuses, or --help, are passed on alone: the
    world says what is wrong. A folder that cannot be written is said, and the world runs without it."""
    opts = _parsed(rest)
    if opts is None:
        yield rest
        return
    _clear_ended(Path(runs_dir))
    folder = Path(runs_dir) / f"{opts.run_id}-world-{os.getpid()}"
    status = folder / "status.json"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        if opts.status_out:
            status.symlink_to(Path(opts.status_out).resolve())
        tmp = folder / "pids.json.tmp"
        tmp.write_text(json.dumps({"launcher": os.getpid(), "run_id": opts.run_id, "pids": {"world": os.getpid()},
                                   "started_by": WORLD_ALONE, "scenario": opts.scenario, "seed": opts.seed,
                                   "mode": opts.mode}))
        tmp.replace(folder / "pids.json")
    except OSError as exc:
        shutil.rmtree(folder, ignore_errors=True)
        print(f"vform world: warning: cannot write {folder} ({exc.strerror}): vform ps and vform kill on this host "
              "will not find this world", file=sys.stderr)
        yield rest
        return
    try:
        yield rest if opts.status_out else [*rest, "--status-out", str(status)]
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def _parsed(rest: list[str]):
    """The world's options, or None for those its parser refuses (or --help): the world says what is wrong."""
    from world.process import build_parser

    try:
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            return build_parser().parse_args(rest)
    except SystemExit:
        return None


@contextlib.contextmanager
def summed_up(rest: list[str]):
    """The world's options, with a --summary-out of a temporary folder's added where none is given; once the world
    has ended and written it, its summary printed on stdout as vform run prints its own. A world alone printed
    none unless given --json (then it prints its JSON, and nothing more is)."""
    opts = _parsed(rest)
    if opts is None or opts.json:
        yield rest
        return
    _clear_ended_temp()
    with tempfile.TemporaryDirectory(prefix=f"{TEMP_PREFIX}{os.getpid()}-") as tmp:
        path = Path(opts.summary_out or Path(tmp) / "summary.json")
        before = _written_at(path)  # a --summary-out of an earlier run is not this one's
        yield rest if opts.summary_out else [*rest, "--summary-out", str(path)]
        try:
            summary = json.loads(path.read_text()) if _written_at(path) != before else None
        except (OSError, ValueError):
            summary = None
        if summary is None:  # none written: the world failed, or ended before tick 0, and said why
            return
        from deploy.summary import format_summary

        print(format_summary(summary))


def _clear_ended_temp() -> None:
    """Remove the temporary folders of worlds alone that were killed or ended at once (os._exit skips every finally):
    each is named after its world's pid, the way the runs/ folders are."""
    from deploy.kill import pid_alive

    for folder in Path(tempfile.gettempdir()).glob(f"{TEMP_PREFIX}*-*"):
        pid = folder.name.removeprefix(TEMP_PREFIX).split("-", 1)[0]
        if pid.isdigit() and int(pid) != os.getpid() and not pid_alive(int(pid)):
            shutil.rmtree(folder, ignore_errors=True)


def _written_at(path: Path) -> tuple[int, int] | None:
    try:
        st = path.stat()
    except OSError:
        return None
    return st.st_mtime_ns, st.st_ino


def _clear_ended(runs_dir: Path) -> None:
    """Remove the folders of worlds alone that ended without removing theirs: killed, or ended at once (a second
    signal, a Zenoh close that did not return) by os._exit, which skips every finally."""
    from deploy.kill import pid_alive

    for pids in runs_dir.glob("*-world-*/pids.json"):
        try:
            d = json.loads(pids.read_text())
            ended = d["started_by"] == WORLD_ALONE and not pid_alive(int(d["launcher"]))
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if ended:
            shutil.rmtree(pids.parent, ignore_errors=True)

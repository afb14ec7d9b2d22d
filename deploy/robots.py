"""vform robots: several robot processes on this host, for a run whose world is elsewhere (DESIGN's several
machines). Each is `python -m agent --id N` with the same options; this process watches them, passes Ctrl-C and
SIGTERM on, and says how each ended. Their pids go in a run folder, so `vform kill` on this host finds them."""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import sys
import time
from collections import Counter
from pathlib import Path

from agent.startup import ending_signals

# the robot's exit codes (agent/process.py), not imported from there: the vform command line builds its parser
# with parse_ids, and would import Zenoh for every command
EXIT_OK, EXIT_FAILED, EXIT_BAD_SETUP, EXIT_NO_WORLD, EXIT_WORLD_GONE, EXIT_INTERRUPTED = 0, 1, 2, 3, 4, 130
ENDED = {EXIT_OK: "stopped", EXIT_WORLD_GONE: "ended with their world", EXIT_NO_WORLD: "found no world",
         EXIT_BAD_SETUP: "refused the world's setup", EXIT_FAILED: "failed",
         EXIT_INTERRUPTED: "ended at once at a second signal"}


def _ended(code: int) -> str:
    try:
        return f"killed by {signal.Signals(-code).name}" if code < 0 else "ended"
    except ValueError:
        return "ended"


def parse_ids(text: str) -> list[int]:
    """Robot ids as '0-3,7': each once, in order."""
    ids: dict[int, None] = {}  # in order, each once: with a list's `in`, 0-19999,10000-29999 took 3.9 s
    for part in text.split(","):
        first, dash, last = part.strip().partition("-")
        try:
            lo, hi = int(first), int(last) if dash else int(first)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{part.strip()!r} in {text!r}: expected an id or a range A-B") from None
        if lo < 0 or hi < lo:
            raise argparse.ArgumentTypeError(f"{part.strip()!r} in {text!r}: ids are >= 0, a range A-B has A <= B")
        ids.update(dict.fromkeys(range(lo, hi + 1)))
    return list(ids)


def robot_options(rest: list[str], ids: list[int] = ()) -> argparse.Namespace:
    """The robots' own options, checked once here (else each robot would print the same error), and that each of ids
    has a certificate and a sign-in line with --tls and --secret-file."""
    from agent.access import access_of, robot_name
    from agent.process import build_parser
    from deploy.certs import not_its_own

    if "--id" in rest or any(a.startswith("--id=") for a in rest):
        print("vform robots: error: give the ids before '--', not --id", file=sys.stderr)
        raise SystemExit(2)
    if any(a == "--leads-file" or a.startswith("--leads-file=") for a in rest):
        print("vform robots: error: give no --leads-file: vform robots gives each robot its own, in its folder",
              file=sys.stderr)
        raise SystemExit(2)
    options = build_parser(prog="vform robots IDS --").parse_args(["--id", "0", *rest])
    access = access_of(options)
    try:
        access.check_endpoints(options.connect or [], "--connect")
        for i in ids:
            own = access.for_robot(i).tls_dir
            if own and Path(own).name == f"robot-{i}" and (wrong := not_its_own(Path(own), robot_name(i))):
                raise ValueError(f"--tls {wrong}")
    except ValueError as exc:
        print(f"vform robots: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    return options


def run_robots(ids: list[int], rest: list[str], runs_dir: str = "runs", log=print) -> int:
    from agent.leads_file import NAME as LEADS_FILE
    from deploy.capacity import check_capacity
    from deploy.launcher import ROBOT_NICE, Swarm

    rest = rest[1:] if rest[:1] == ["--"] else rest
    check_capacity(len(ids), "IDS")  # first: the options are checked for each id
    run_id = robot_options(rest, ids).run_id
    run_dir = Path(runs_dir) / f"{run_id}-robots-{os.getpid()}"
    run_dir.mkdir(parents=True, exist_ok=True)
    swarm = Swarm(run_dir, run_id=run_id)
    stop: list[int] = []

    def on_signal(signum, frame):
        stop.append(signum)
        swarm.hurry = len(stop) > 1  # a second: the robots still up killed at once, not given their grace

    with ending_signals(on_signal):
        try:
            for i in ids:
                if stop:  # else a Ctrl-C waited for every robot to start
                    break
                leads = run_dir / LEADS_FILE.format(id=i)  # vform kill leader reads who leads here
                swarm.spawn(f"robot-{i}", ["-m", "agent", "--id", str(i), *rest, "--leads-file", str(leads)],
                            inherit_stderr=True, nice=ROBOT_NICE)
            log(f"vform robots: {len(swarm.procs)} robot processes of run {run_id} (pids in {run_dir}/pids.json: "
                f"vform kill finds them)")
            while swarm.alive() and not stop:
                time.sleep(0.2)
        finally:
            swarm.stop_all()  # a no-op once they all ended
    codes = {name: p.returncode for name, p in swarm.procs.items()}
    by_code = Counter(codes.values())
    said = ", ".join(f"{n} {ENDED.get(c) or _ended(c)} (exit {c})" for c, n in sorted(by_code.items()))
    log(f"vform robots: {len(codes)} robots: {said}" + (" (interrupted)" if stop else ""))
    bad = sorted((int(n.split("-")[1]), c) for n, c in codes.items() if c not in (EXIT_OK, EXIT_WORLD_GONE))
    if bad and not stop:
        log(f"vform robots: see robots {', '.join(str(i) for i, _ in bad)} above")
    swarm.close()
    if not (run_dir / "processes.log").stat().st_size:  # nothing said on stdout: the folder's pids are of the past
        shutil.rmtree(run_dir, ignore_errors=True)
    if stop:
        return EXIT_INTERRUPTED
    return bad[0][1] if bad else 0


def main(args) -> int:
    try:
        return run_robots(args.ids, args.rest, args.runs_dir, log=lambda m: print(m, file=sys.stderr, flush=True))
    except (OSError, ValueError) as exc:
        print(f"vform robots: error: {exc}", file=sys.stderr)
        return 2

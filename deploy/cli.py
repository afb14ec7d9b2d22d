"""vform: the command line."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shlex
import sys
from typing import NamedTuple

from agent.argtypes import (
    non_negative_int,
    non_negative_number,
    output_file,
    positive_int,
    positive_metres,
    positive_seconds,
    run_id_arg,
)
from agent.startup import ending_signals, outlast_the_terminal, swarm_process, whole_lines_on_stderr

# world/ and the rest are imported where a command needs them: `vform agent` runs a robot, which imports
# neither world, viz nor rerun (as `python -m agent`)


def _scenario(args) -> object:
    from world.scenario import load_scenario

    s = load_scenario(args.scenario)
    if getattr(args, "radius", None) is not None:
        s = s.with_radius(args.radius)
    if getattr(args, "channel", None):
        s = s.with_channel(args.channel)
    if getattr(args, "variant", None):  # sim and run: one variant
        s = s.with_variant(args.variant)
    s = s.with_settings(getattr(args, "set", None) or [])
    return s if args.time_limit is None else dataclasses.replace(s, time_limit_s=args.time_limit)


def _fits(robots: int, what: str, runs: int = 1, processes: bool = False) -> None:
    """The machine's room for runs runs at once of robots robots, in-process or (processes) as a process each
    (deploy/capacity.py), or a ScenarioError saying why not, which the CLI prints."""
    from deploy.capacity import check_capacity, check_inproc_capacity
    from world.scenario import ScenarioError

    try:
        if processes:
            check_capacity(runs * robots, what, "give fewer --workers")
        else:
            check_inproc_capacity(robots, what, runs, "give fewer robots" if runs == 1 else
                                  "give fewer --workers, or fewer robots")
    except ValueError as exc:
        raise ScenarioError(str(exc)) from None


TIME_LIMIT_HELP = ("end the run at S simulated seconds at the latest, not at the scenario's own time limit (a fault "
                   "late in a run leaves it that much more time to form again)")
HANG_HELP = ("the leader hung (SIGSTOP) at T (seconds or 'formed') and let go (SIGCONT) S seconds later, "
             "e.g. formed:30")
SET_HELP = ("controller parameter KEY=VALUE, KEY as a scenario file's [controller] section names it (the keys and "
            "their defaults: vform scenarios --params), set after the variant (repeatable)")
CHANNEL_HELP = ("channel fault KEY=VALUE (repeatable): broadcast_loss (fraction), broadcast_delay_ticks, "
                "range_noise_frac, bearing_noise_deg, heading_noise_deg, ranger_noise_m")


def _variant_name(name: str) -> str:
    from agent.params import variant_overrides

    try:
        variant_overrides(name)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return name


def _variant_option(p: argparse.ArgumentParser, repeatable: bool = False) -> None:
    from agent.params import VARIANTS

    p.add_argument("--variant", type=_variant_name, action="append" if repeatable else "store",
                   default=None if repeatable else "default", metavar="NAME",
                   help=f"algorithm variant: {', '.join(VARIANTS)}, or several joined by '+'"
                   + (" (repeatable)" if repeatable else "") + " (docs/algorithm.md; default: default)")


def cmd_scenarios(args) -> int:
    from world.scenario import builtin_names, builtin_text, controller_toml, describe, load_scenario

    if args.show:
        sys.stdout.write(builtin_text(args.show))
    elif args.params:
        sys.stdout.write(controller_toml())
    else:
        for name in builtin_names():
            print(describe(load_scenario(name)))
    return 0


def _faults(args, s) -> list:
    """The run's fault schedule from the fault options, each robot id checked against the scenario's."""
    from world.faults import parse_faults
    from world.scenario import ScenarioError

    faults = parse_faults(args.kill, args.kill_random, args.kill_leader, args.stop, args.respawn, args.cont,
                          args.hang_leader)
    for f in faults:
        if f.robot >= s.robots:
            raise ScenarioError(f"fault {f.kind} {f.robot}@{f.time_s:g}: {s.name} has robots 0..{s.robots - 1}")
    _check_counts(faults, s)
    _check_the_dead(faults, args.kill_leader)
    return faults


def _check_the_dead(faults, kill_leader) -> None:
    """A fault of a robot killed earlier, and not respawned since, did nothing, unsaid: --kill 0@10
    --kill-leader 50 reads as the heir killed at 50 s, and killed robot 0 a second time. Faults at 'formed' have
    no time to order them by, and are left alone."""
    from world.faults import AT_FORMATION
    from world.scenario import ScenarioError

    killed_at: dict[int, float] = {}
    for f in sorted((f for f in faults if f.robot >= 0 and f.time_s != AT_FORMATION), key=lambda f: f.time_s):
        if f.kind == "respawn":
            killed_at.pop(f.robot, None)
        elif f.robot in killed_at:
            done = {"kill": "killed", "stop": "stopped", "cont": "continued"}[f.kind]
            why = (" --kill-leader kills robot 0, the scenario's leader, not an heir that took over: kill the heir "
                   "by its id, or with vform kill leader on a swarm that runs (vform run --keep-going)."
                   if kill_leader is not None and f.robot == 0 else "")
            raise ScenarioError(f"faults: robot {f.robot} would be {done} at {f.time_s:g} s, but it is dead from "
                                f"{killed_at[f.robot]:g} s (--respawn {f.robot}@T brings it back first).{why}")
        elif f.kind == "kill":
            killed_at[f.robot] = f.time_s


def _say_unfired(summary: dict) -> None:
    """The faults that did not happen, from the summary (vform run's summary.json keeps them too)."""
    for said in summary.get("faults_unfired", ()):
        print(f"vform: warning: {said}", file=sys.stderr)


def _check_counts(faults, s) -> None:
    """A kill-random of more followers than the scenario has is a mistake, not 'all of them' (it killed them all)."""
    from world.faults import AT_FORMATION
    from world.scenario import ScenarioError

    for f in faults:
        if f.kind == "kill_random" and f.count > s.robots - 1:
            when = "formed" if f.time_s == AT_FORMATION else f"{f.time_s:g}"
            raise ScenarioError(f"fault --kill-random {f.count}@{when}: {s.name} has {s.robots - 1} followers")


def cmd_sim(args) -> int:
    from deploy.summary import format_summary, unfired_faults
    from world.ending import note_ending
    from world.engine import run_inproc
    from world.fingerprint import provenance
    from world.monitor import tracer
    from world.progress import Progress

    at = _snapshot_moments(args)
    s = _scenario(args)
    _fits(s.robots, args.scenario)
    faults = _faults(args, s)
    made_by = {**provenance(args.scenario), "command": args.command_line}
    total = args.duration or s.time_limit_s
    bar = Progress(f"{s.name} seed {args.seed}", total)
    recorder = table = frames = None
    failed: list[str] = []  # the output files that could not be written
    sinks = []  # each tick's world/state message, made once for all of them
    if args.record or args.live:
        from viz.live import require_viewer
        from viz.record import inproc_recording

        require_viewer(args.live)
        recorder = inproc_recording(s, args.seed, args.record, args.live, made_by)
        sinks.append(recorder.tick)
    if args.csv:
        from viz.trajectory_csv import TrajectoryCsv

        table = TrajectoryCsv(args.csv)
        sinks.append(table.tick)
    if args.snapshots:
        from viz.snapshots import Frames

        frames = Frames(at, s.formed_hold_s)
        sinks.append(frames.add)
    hooks = []
    if sinks:
        from viz.record import StateFeed

        hooks.append(StateFeed(sinks).on_tick)
    if args.trace is not None:
        hooks.append(tracer(args.trace, s.params.dt_s, bar.note))
    last = {}  # the last tick's state: the plot marks who died, as vform run's and vform report's do
    if args.plot:
        hooks.append(lambda state, *rest: last.__setitem__("state", state))
    # Ctrl-C, Ctrl-\, SIGTERM or SIGHUP ends the run at the tick: its summary, plot and recording so far kept
    interrupted = []
    try:
        with ending_signals(lambda signum, frame: interrupted.append(signum)):
            summary, monitor = run_inproc(
                s, args.seed, args.duration,
                progress=lambda m, st: bar.update(st.time_s, f"in slot {m.last.in_slot}/{m.last.followers}"),
                on_tick=(lambda *a: [h(*a) for h in hooks]) if hooks else None,
                faults=tuple(faults),
                stop=lambda: bool(interrupted),
            )
            summary.update(made_by)
            summary["faults_unfired"] = unfired_faults(faults, summary)
            note_ending(summary, s.time_limit_s, args.duration, monitor.run_past_formation)
    finally:
        bar.close()
        if recorder:
            _written(failed, args.record, recorder.close)
        if table:
            _written(failed, args.csv, table.close)
    if args.plot:
        from viz.plot import plot_trajectories

        _written(failed, args.plot, lambda: plot_trajectories(monitor.trail, s, args.plot, roles=monitor.final_roles,
                                                              targets=monitor.final_targets,
                                                              alive=last["state"].alive if last else None))
    if frames is not None:
        from viz.plot import plot_snapshots

        picked = frames.pick(summary)
        _written(failed, args.snapshots,
                 lambda: plot_snapshots(picked, s, args.snapshots, s.params.fov_rad, s.sensing_radius_m))
        if not picked:
            _no_snapshots(args.snapshots)
    print(json.dumps(summary) if args.json else format_summary(summary))
    _say_unfired(summary)
    for said in failed:
        print(f"vform: error: {said}", file=sys.stderr)
    if summary["interrupted"]:
        print(f"vform: interrupted at t = {summary['sim_time_s']:g} s: the summary is of the run so far",
              file=sys.stderr)
        return 130
    return 1 if failed else 0


def _written(failed: list[str], path: str, write) -> None:
    """write() of an output file; its error (a full disk) noted in failed rather than raised, so that the run's
    summary is still printed (it was lost, after a whole run)."""
    try:
        write()
    except OSError as exc:
        failed.append(f"cannot write {path}: {exc.strerror}")


def cmd_run(args) -> int:
    from deploy.launcher import launch
    from deploy.summary import format_summary

    s = _scenario(args)
    faults = _faults(args, s)
    from agent.access import access_of
    from agent.transport import default_endpoint
    from viz.live import in_the_clear

    access = access_of(args)
    listen = args.listen or default_endpoint(access)
    if args.live and (warning := in_the_clear(args.live, access.guarded)):
        print(f"vform: warning: {warning}", file=sys.stderr)
    code, summary = launch(args.scenario, s.robots, args.seed, args.mode, listen, args.run_id, args.radius,
                           args.duration, record=not args.no_record, runs_dir=args.runs_dir, plot=not args.no_plot,
                           faults=faults, keep_going=args.keep_going, csv=args.csv, live=args.live,
                           command=args.command_line, access=access, variant=args.variant, settings=args.set,
                           channel=args.channel, time_limit=args.time_limit,
                           extra_world_args=["--tick-timeout", str(args.tick_timeout),
                                             *(("--trace", str(args.trace)) if args.trace else ())])
    if "error" in summary:  # the world wrote no summary (stopped before tick 0, or failed): --json still gets one
        print(f"vform: {summary['error']}; {summary['processes_left']} of {summary['processes_started']} processes "
              f"left; see {summary['run_dir']}", file=sys.stderr)
        if args.json:
            print(json.dumps(summary))
        return code or 3
    print(json.dumps(summary) if args.json else format_summary(summary))
    _say_unfired(summary)
    if summary.get("processes_left"):
        print(f"vform: warning: {summary['processes_left']} processes outlived the run", file=sys.stderr)
    if "recorded_ticks" in summary and summary["recorded_ticks"] is None:
        print(f"vform: warning: the logger gave no account of its recording (it died?); see "
              f"{summary['run_dir']}/processes.log", file=sys.stderr)
    elif summary.get("recording_missing"):
        from viz.ticks import ranges_text

        print(f"vform: warning: the recording lacks ticks {ranges_text(summary['recording_missing'])} (the logger "
              f"fell behind, hung or died; see {summary['run_dir']}/processes.log)", file=sys.stderr)
    if summary.get("live_left"):
        print(f"vform: warning: {summary['live_left']}", file=sys.stderr)
    return code


def _rest(args) -> list[str]:
    return args.rest[1:] if args.rest[:1] == ["--"] else args.rest


def cmd_router(args) -> int:
    from deploy.router import main

    return main(args)


def cmd_robots(args) -> int:
    from deploy.robots import main

    return main(args)


def cmd_compare(args) -> int:
    from viz.compare import compare, format_comparison, plot_comparison
    from viz.report import ReportError

    try:
        c = compare(args.a, args.b, args.tolerance, progress=True)
    except ReportError as exc:
        print(f"vform: error: {exc}", file=sys.stderr)
        return 2
    if args.plot:
        plot_comparison(c, args.plot)
    series = c.pop("series")
    print(json.dumps(c) if args.json else format_comparison(c))
    if args.plot:
        print(f"vform: wrote {args.plot} ({len(series)} ticks)", file=sys.stderr)
    return 0 if c["identical"] else 1


def cmd_certs(args) -> int:
    from agent.access import Access, id_ranges, identities_said
    from deploy.certs import add_certs, describe, make_certs, names_of, revoke_certs

    if args.check:
        try:
            held, problems = describe(args.folder)
        except ValueError as exc:
            print(f"vform: error: {exc}", file=sys.stderr)
            return 2
        print("\n".join([*held, *(f"problem: {p}" for p in problems)] or ["nothing"]))
        print("fine: nothing in it would be refused" if not problems else
              "refused: the world would not start, or the parts named would not get in", file=sys.stderr)
        return 1 if problems else 0
    if args.revoke:
        try:
            paths = revoke_certs(args.folder, args.robots, args.logger, args.loggers)
        except (ValueError, OSError) as exc:
            print(f"vform: error: {getattr(exc, 'strerror', None) or exc}", file=sys.stderr)
            return 2
        gone = [*([f"robot{'s' * (len(args.robots) > 1)} {id_ranges(args.robots)}"] if args.robots else []),
                *(["the logger"] if args.logger else []), *(f"logger {n}" for n in args.loggers)]
        print(f"wrote {paths['identities.json']}: {' and '.join(gone)} revoked\n"
              f"copy it to the world's machine and start the world again: its router then refuses their old "
              f"certificates everything (vform certs {args.folder} --add ... gives them new ones)")
        return 0
    if args.add and not args.authority_key:
        print("vform: error: --add needs --authority-key FILE (the authority's key that vform certs "
              "--authority-key kept)", file=sys.stderr)
        return 2
    try:
        if args.add:
            return _added(args, add_certs(args.folder, args.authority_key, args.days, args.host, args.robots,
                                          args.logger, args.force, args.loggers))
        paths = make_certs(args.folder, args.host, args.days, args.force, args.robots, args.logger,
                           args.authority_key, args.loggers)
    except (FileExistsError, ValueError) as exc:  # a file named: mkdir's, of a file where the folder would go
        print(f"vform: error: {f'{exc.filename}: a file, not a folder' if getattr(exc, 'filename', None) else exc}",
              file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"vform: error: cannot write the certificates into {args.folder}: {exc.strerror}", file=sys.stderr)
        return 2
    kept = paths.pop("authority key", None)
    print(f"wrote {', '.join(str(p) for p in paths.values())} (key.pem readable by you only)\n"
          f"the certificate names: {', '.join(names_of(paths['cert.pem']))}; valid {args.days} days")
    if kept:
        print(f"kept the authority's key in {kept} (readable by you only; keep it off the machines of a run): "
              f"vform certs {args.folder} --add --authority-key {kept} --robots IDS gives robots that join later "
              "certificates of their own")
    if said := identities_said(Access(tls_dir=args.folder)):
        own = [*(["robot-ID"] if args.robots else []), *(["logger"] if args.logger else []),
               *(["logger-NAME"] if args.loggers else [])]
        print(f"{said} (in {' and '.join(f'{args.folder}/{p}/' for p in own)})\n"
              f"copy {args.folder} to the world's machine, and to each other machine only the folders of its robots "
              f"(or logger), into a folder {args.folder} (each process takes its own in it), then:")
    else:
        print(f"copy {args.folder} to every machine of the run, then:")
    print(f"  world:  vform world SCENARIO --listen tls/0.0.0.0:7447 --tls {args.folder}\n"
          f"  robots: vform robots IDS -- --connect tls/{args.host[0] if args.host else 'localhost'}:7447 "
          f"--tls {args.folder}\n"
          f"  one host: vform run SCENARIO --tls {args.folder}")
    return 0


def _added(args, paths: dict) -> int:
    """What vform certs --add wrote, and where it goes."""
    until = paths.pop("until")
    print(f"wrote {', '.join(str(p) for p in paths.values())}; valid to {until:%Y-%m-%d %H:%M} UTC")
    if world := [str(paths[p]) for p in ("cert.pem", "key.pem", "identities.json") if p in paths]:
        print(f"copy {', '.join(world)} to the world's machine (its router reads them when it starts)")
    own = [p for p in paths if p not in ("cert.pem", "key.pem", "identities.json")]  # the parts' folders
    if own:
        print(f"copy {', '.join(f'{args.folder}/{p}/' for p in own)} to the machines of those parts; "
              + ("a part's old certificate is refused from then on (if it had one), the others made before still "
                 "hold" if args.force else "the certificates made before still hold"))
    return 0


def _logger_names(text: str) -> list[str]:
    from agent.access import logger_name_arg

    return list(dict.fromkeys(logger_name_arg(n.strip()) for n in text.split(",")))


def cmd_world(args) -> int:
    from deploy.world_alone import listed, summed_up
    from world.process import main as world_main

    # in runs/, for vform ps and vform kill on this host; its summary printed at its end, as vform run's
    with summed_up(_rest(args)) as rest, listed(rest) as rest:
        return world_main(rest, prog="vform world")


def cmd_agent(args) -> int:
    from agent.process import main as agent_main

    return agent_main(_rest(args), prog="vform agent")


def cmd_viz(args) -> int:
    from viz.logger import main as viz_main

    return viz_main(_rest(args), prog="vform viz")


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def cmd_stats(args) -> int:
    from pathlib import Path

    from deploy import stats
    from world.scenario import ScenarioError, load_scenario

    if args.again:
        return _stats_again(args)
    if args.code is not None:
        raise ScenarioError("--code picks the stored runs --again makes again: give --again too")
    if args.paper:
        given = [o for o, v in (("SCENARIO", args.scenario), ("--radius", args.radius), ("--seeds", args.seeds)) if v]
        if given:  # they were ignored
            raise ScenarioError(f"--paper runs the paper's Table 1, its scenarios, radii and run counts: not with "
                                f"{', '.join(given)}")
        specs = [(s, r, n) for s, r, n in stats.PAPER_RUNS]
    else:
        if not args.scenario:
            raise ScenarioError("give one or more scenarios, or --paper")
        radii = args.radius or [None]
        specs = [(s, r, args.seeds or 10) for s in args.scenario for r in radii]
    # values of a --channel key joined by ',' sweep it, as --set's do, and so do --kill-leader's: a condition each
    kill_leader = args.kill_leader.split(",") if args.kill_leader is not None else [None]
    conds = [stats.Condition(tuple(args.kill_random), when, tuple(combo), args.hang_leader, args.mode,
                             args.time_limit)
             for when in dict.fromkeys(kill_leader) for combo in stats.sweep_settings(args.channel)]
    # realtime runs share the machine's cores with each other: one at a time unless told
    workers = args.workers or (1 if args.mode == "realtime" else 2)
    faults = [cond.faults() for cond in conds][0]  # each parsed: a bad spec fails before any run
    labels = {}  # scenario -> the variants run, with what --set sets (checked against each scenario's parameters)
    most = 0  # robots of the largest scenario: as processes, a run of it on each worker at once
    limits = {}  # scenario -> its time limit: a fault late in a run leaves it less time to form again
    for s, r, _ in specs:  # and on a bad name, radius or setting
        sc = load_scenario(s)
        most = max(most, sc.robots)
        limits[sc.name] = args.time_limit or sc.time_limit_s
        if r is not None:
            sc.with_radius(r)
        _check_counts(faults, sc)
        labels[s] = list(dict.fromkeys(stats.variant_label(sc, v, combo) for v in args.variant  # each once
                                       for combo in stats.sweep_settings(args.set)))
    for cond in conds:
        if cond.channel:
            load_scenario(specs[0][0]).with_channel(list(cond.channel))
    if not args.table_only:
        processes = args.mode != "inproc"
        _fits(most, f"--workers {workers}{f' --mode {args.mode}' if processes else ''}", workers, processes)
    jobs = [(s, r, v, seed, cond) for s, r, n in specs for v in labels[s] for cond in dict.fromkeys(conds)
            for seed in range(args.seed_start, args.seed_start + n)]
    swept = stats.swept_keys(args.set) + stats.swept_keys(args.channel)
    swept += [stats.KILL_LEADER] if len(kill_leader) > 1 else []
    if args.plot and len(swept) > 1:
        raise ScenarioError(f"--plot draws against one swept --set, --channel or --kill-leader key, and "
                            f"{' and '.join(swept)} are swept")
    items = [*args.set, *args.channel, *([f"{stats.KILL_LEADER}={args.kill_leader}"] if args.kill_leader else [])]
    for key, _, values in (item.partition("=") for item in items):
        if args.plot and swept == [key] and not all(_is_number(v) for v in values.split(",")):
            raise ScenarioError(f"--plot draws against {key}, and its values are not all numbers ({values})")
    if args.plot and not swept and not any(s == "large" for s, _, _ in specs):
        raise ScenarioError("--plot draws the large swarm against R, or any scenario against a --set, --channel or "
                            "--kill-leader key given several values: include 'large' (or use --paper), or sweep a key")
    done = stats.run_all(jobs, Path(args.results), workers, progress=True, run=not args.table_only,
                         remeasure=args.remeasure)
    rows = stats.table(jobs, done)
    table = _tabulated(args, rows)
    if args.plot:
        from viz.plot import plot_sweep

        if swept == [stats.KILL_LEADER]:
            plot_sweep(stats.sweep_points(rows, swept[0]), args.plot, "the leader killed at (s, simulated)",
                       "the leader (robot 0) killed: " + ", ".join(f"{n}, its runs ending at {t:g} s"
                                                                   for n, t in limits.items()), after_faults=True)
        elif swept:
            plot_sweep(stats.sweep_points(rows, swept[0]), args.plot, swept[0],
                       ", ".join(dict.fromkeys(r["scenario"] for r in rows)))
        else:
            plot_sweep(stats.sweep_points([r for r in rows if r["scenario"] == "large"], None), args.plot,
                       "sensing radius R (m)", "large: 201 robots",
                       {r: v[:2] for (s, r), v in stats.PAPER.items() if s == "large"})
    print(table)
    return 0


def _tabulated(args, rows: list[dict]) -> str:
    """vform stats' table as it prints it (JSON with --json, else Markdown and the failed seeds), its Markdown
    written to --markdown first."""
    from pathlib import Path

    from deploy import stats

    md = stats.markdown(rows)
    if args.markdown:
        Path(args.markdown).write_text(md + "\n", encoding="utf-8")  # its "−" and "–", whatever the locale
    return json.dumps(rows) if args.json else md + stats.failed_seeds(rows)


def _stats_again(args) -> int:
    """vform stats --again: every run the results file holds (with --code, those measured with that code), run
    again with this code where it was measured with other code, each compared with what it gave then; realtime
    runs one at a time after the rest. A controller changed: the stored tables measured again by one command."""
    from pathlib import Path

    from deploy import stats
    from world.scenario import ScenarioError, load_scenario

    given = [o for o, v in (("SCENARIO", args.scenario), ("--paper", args.paper), ("--seeds", args.seeds),
                            ("--radius", args.radius), ("--kill-random", args.kill_random),
                            ("--kill-leader", args.kill_leader), ("--hang-leader", args.hang_leader),
                            ("--time-limit", args.time_limit), ("--channel", args.channel), ("--set", args.set),
                            ("--plot", args.plot),
                            ("--table-only", args.table_only), ("--variant", args.variant != ["default"]),
                            ("--mode", args.mode != "inproc"), ("--seed-start", args.seed_start)) if v]
    if given:  # each run says its own
        raise ScenarioError(f"--again makes the stored runs again, as they were made: not with {', '.join(given)}")
    path = Path(args.results)
    if not path.exists():
        raise ScenarioError(f"--again: {path}: no such results file")
    jobs, left = stats.stored_jobs(path, args.code)
    kept, most = [], {False: 0, True: 0}  # robots of the largest scenario, in-process and as processes
    for j in jobs:
        name, *settings = j[2].split(" ")
        try:
            sc = load_scenario(j[0]).with_variant(name).with_settings(settings)
        except ScenarioError as exc:  # a variant since renamed, a scenario file gone
            left.append(f"{stats.job_key(*j)}: {exc}")
            continue
        kept.append(j)
        most[j[4].processes] = max(most[j[4].processes], sc.robots)
    for why in left:
        print(f"vform stats: not made again: {why}", file=sys.stderr)
    if not kept:
        raise ScenarioError(f"--again: {path} holds no run to make again" + (f" measured with {args.code}"
                                                                            if args.code else ""))
    workers = args.workers or 2
    for processes, robots in most.items():
        if robots:
            _fits(robots, f"--again --workers {workers}", workers, processes)
    for realtime, n in ((False, workers), (True, args.workers or 1)):  # realtime runs keep the wall clock: alone
        if batch := [j for j in kept if (j[4].mode == "realtime") == realtime]:
            done = stats.run_all(batch, path, n, remeasure=True)  # every finished run, the batches before too
    print(_tabulated(args, stats.table(kept, done)))
    return 0


def cmd_bench(args) -> int:
    from deploy.bench import bench_logger, bench_tls, bench_transport, format_bench

    def log(m):
        print(m, file=sys.stderr, flush=True)

    with ending_signals():  # between its runs too (each sets its own): its temporary folders are removed
        if args.what in ("logger", "tls"):
            b = (bench_logger(args.realtime_seconds, log=log, live=args.live) if args.what == "logger" else
                 bench_tls(args.turn_seconds, args.large_seconds, args.realtime_seconds, log=log, rounds=args.rounds,
                           robot_certs=args.robot_certs))
            width = max(map(len, b))
            print(json.dumps(b) if args.json else "\n".join(f"{k:<{width}}  {v}" for k, v in b.items()))
            return 0
        b = bench_transport(args.turn_seconds, args.large_seconds, args.realtime_seconds, log=log)
        print(json.dumps(b) if args.json else format_bench(b))
        return 1 if b.get("failed") else 0


class _RunFolder(NamedTuple):
    """A folder of a run, as vform kill says it."""
    run: str  # the run id
    where: str  # the run id, and for a vform robots' or vform world's folder its path
    when: str  # " at t = 12.3 s" from its world's status, or "" before it
    kind: str  # what started it: vform run, vform robots, vform world
    stderr: str  # where its processes' stderr goes


def cmd_kill(args) -> int:
    from agent.access import id_ranges
    from deploy.kill import (
        LEADER,
        find_runs,
        leader_of,
        leads_here,
        named,
        robots_listed,
        signal_processes,
        started_by,
    )
    from deploy.launcher import sim_status

    def said(run_dir):
        """How a folder of the run is named, when (its world's status: a vform run's, or a vform world's alone), what
        started it, and where its processes' stderr goes: a vform run's processes.log, but its world's is the vform
        run's own, as a vform robots' robots' are the vform robots' own (and a vform world's, its own)."""
        pids = json.loads((run_dir / "pids.json").read_text())
        run, kind = pids["run_id"], started_by(run_dir, pids)
        t, _, _ = sim_status(run_dir / "status.json")
        where = run if kind == "vform run" else f"{run} ({run_dir})"
        return _RunFolder(run, where, f" at t = {t:.1f} s" if t >= 0 else "", kind,
                          f"the stderr of its {kind} (pid {pids['launcher']})")

    run_dirs = find_runs(args.runs_dir, args.run)
    names = {d: said(d) for d in run_dirs}
    run = names[run_dirs[0]].run
    # the world's status, where the world runs on this host: a vform run's folder, or a vform world's alone
    world_dir = next((d for d in run_dirs if names[d].kind != "vform robots"), None)
    # else this host runs only some of the run's robots, its world and logger elsewhere (vform world, vform viz)
    whole = any(names[d].kind == "vform run" for d in run_dirs)
    leader = None
    if LEADER in args.targets:
        leader = leader_of(world_dir) if world_dir is not None else leads_here(run_dirs)
    targets = [t for t in dict.fromkeys(leader if who == LEADER else who for who in args.targets) if t is not None]
    code = 0
    if LEADER in args.targets and leader is None:
        if world_dir is not None:
            where, when = names[world_dir].where, names[world_dir].when
            print(f"vform kill: no robot of run {where} leads{when}: its leader died, and no heir has said it leads "
                  "yet (one does within seconds); the leader not signalled", file=sys.stderr)
        else:
            print(f"vform kill: no robot of run {run} that vform robots started on this host "
                  "says it leads: the leader runs on another host (vform kill leader there), or it died and no heir "
                  "has said it leads yet (one does within seconds); the leader not signalled", file=sys.stderr)
        code = 1
    only = {"vform robots": "vform robots starts robots only", "vform world": "vform world starts the world alone"}
    for who, pid, run_dir, sent in signal_processes(run_dirs, targets, args.signal):
        _, where, when, kind, launcher = names[run_dir]
        name = f"{named(who)} (the leader)" if who == leader else named(who)
        stderr = launcher if kind != "vform run" or who == "world" else run_dir / "processes.log"
        if pid is None and isinstance(who, str) and not whole:
            told = names[world_dir or run_dir]  # a world alone's folder says more than a group's
            where, kind = told.where, told.kind
            print(f"vform kill: run {where} has no {who} started on this host: {only[kind]} (signal the {who} where "
                  "it runs)", file=sys.stderr)
            code = 1
        elif pid is None and not whole and who not in (here := robots_listed(run_dirs)):
            runs_here = f"vform robots started robots {id_ranges(here)} here" if here else "no robot of it runs here"
            print(f"vform kill: {name} of run {run} was not started on this host ({runs_here}): signal it on the host "
                  "that runs it", file=sys.stderr)
            code = 1
        elif pid is None:
            print(f"vform kill: {name} of run {where} is not running", file=sys.stderr)
            code = 1
        elif not sent:
            print(f"vform kill: {name} (pid {pid}) of run {where} is still starting, with no SIGUSR2 handler "
                  "yet: not signalled (it would have ended it); try again once it is up", file=sys.stderr)
            code = 1
        else:
            stacks = f": its threads' stacks go to {stderr}" if args.signal == "USR2" else ""
            print(f"vform kill: SIG{args.signal} to {name} (pid {pid}) of run {where}{when}{stacks}")
    return code


def cmd_ps(args) -> int:
    from deploy.ps import format_runs, run_rows

    rows = run_rows(args.runs_dir)
    print(json.dumps(rows) if args.json else format_runs(rows, args.runs_dir))
    return 0


def cmd_report(args) -> int:
    from viz.report import ReportError, report, run_file
    from viz.ticks import ranges_text

    try:
        path = run_file(args.file)
        r = report(path, plot=args.plot, csv_path=args.csv, snapshots=args.snapshots, at=_snapshot_moments(args))
    except ReportError as exc:
        print(f"vform: error: {exc}", file=sys.stderr)
        return 2
    if r["cut_short"]:
        print(f"vform: warning: {path} was cut short; read up to tick {r['last_tick']} "
              f"({r['sim_time_s']:.1f} s)", file=sys.stderr)
    if r["missing_ticks"]:
        print(f"vform: warning: {path} lacks ticks {ranges_text(r['missing_ticks'])} (its logger lost them); "
              "the formation is judged across the gap", file=sys.stderr)
    if r.get("snapshots") == 0:
        _no_snapshots(args.snapshots)
    print(json.dumps(r) if args.json else _report_text(r))
    return 0


def _report_text(r: dict) -> str:
    """vform report's table: a key a line, the events and disturbances a line each."""
    from deploy.summary import disturbance_lines

    listed = {"events": lambda v: [f"{t:.1f} s {text}" for t, _, text in v], "disturbances": disturbance_lines}
    lines = []
    for k, v in r.items():
        if k in listed:
            lines += [f"{k if i == 0 else '':<18} {line}" for i, line in enumerate(listed[k](v) or ["-"])]
        elif k != "notes":  # a time of tick x dt as the tick has it, not 136.20000000000002
            lines.append(f"{k:<18} {f'{v:.10g}' if isinstance(v, float) else v}")
    return "\n".join(lines)


def cmd_view(args) -> int:
    from viz.view import view
    from world.scenario import ScenarioError

    if bool(args.files) == args.live:
        raise ScenarioError("give recordings to open (FILE.rrd ...) or --live: one of them")
    return view(args.files, args.port, args.web_port, force_web=args.web, bind=args.bind)


def _live_option(p: argparse.ArgumentParser) -> None:
    from viz.live import DEFAULT_URL, viewer_url

    p.add_argument("--live", nargs="?", const=DEFAULT_URL, type=viewer_url, metavar="PORT|URL",
                   help="also stream the recording, as it is made, to the Rerun viewer listening there: start it "
                        "first with vform view --live (default its 127.0.0.1:9876; a port, or "
                        "rerun+http://HOST:PORT/proxy)")


def _command(sub, name: str, text: str) -> argparse.ArgumentParser:
    """A subcommand whose --help starts with what it does."""
    return sub.add_parser(name, help=text, description=text)


def image_file(text: str) -> str:
    """An output_file that matplotlib can draw, by its ending: an unknown one was a traceback after the run, and
    none made it write FILE.png instead."""
    from matplotlib.backend_bases import FigureCanvasBase

    output_file(text)
    kinds = FigureCanvasBase.get_supported_filetypes()
    if text.rpartition(".")[2].lower() not in kinds or "." not in text.rpartition("/")[2]:
        raise argparse.ArgumentTypeError(f"{text!r}: an image file ends with one of "
                                         f"{', '.join('.' + k for k in sorted(kinds))}")
    return text


def port_number(text: str) -> int:
    """A TCP port, 1..65535 (0 made the viewer's address end in :0, and 99999 was the viewer's own error)."""
    value = positive_int(text)
    if value > 65535:
        raise argparse.ArgumentTypeError(f"a port is 1..65535 (got {text})")
    return value


def results_file(text: str) -> str:
    """vform stats' results file: read, then added to, its folder made if need be; a folder (or a file on the way
    to it) was a traceback."""
    from pathlib import Path

    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is a folder, not a file")
    folder = next(p for p in path.absolute().parents if p.exists())  # the one it is made in, if not there yet
    if not folder.is_dir():
        raise argparse.ArgumentTypeError(f"cannot make the folder of {text}: {folder} is a file")
    return text


def _snapshot_moments(args) -> tuple:
    """--at's moments, or the default ones; --at without --snapshots is refused (it was ignored)."""
    from viz.snapshots import DEFAULT_MOMENTS, moments
    from world.scenario import ScenarioError

    if args.at is not None and not args.snapshots:
        raise ScenarioError("--at: the moments of --snapshots FILE.png, and no --snapshots is given")
    return moments(DEFAULT_MOMENTS) if args.at is None else args.at


def _no_snapshots(path: str) -> None:
    print(f"vform: warning: {path} not written: the run reached none of the --at moments", file=sys.stderr)


def _snapshot_options(p: argparse.ArgumentParser) -> None:
    from viz.snapshots import DEFAULT_MOMENTS, moments

    p.add_argument("--snapshots", type=image_file, metavar="FILE.png",
                   help="draw the swarm at the moments --at, side by side, with the fields of view (the paper's "
                        "Figures 8, 9, 11, 13)")
    p.add_argument("--at", type=moments, metavar="T,T,...",
                   help="the snapshots' moments: seconds, 'first' (the first formation), 'formed' (the final one) or "
                        f"'end' (default {DEFAULT_MOMENTS})")


def _fault_options(p: argparse.ArgumentParser, processes: bool) -> None:
    """The fault options of vform run (signals to the robot processes) and vform sim (the same faults in-process:
    a killed robot's body stays, a stopped one stands still, a continued one goes on with its memory). T is sim
    time in seconds, or 'formed': at the first formation."""
    kill, stop, cont = ("SIGKILL", "SIGSTOP", "SIGCONT") if processes else ("kill", "stop", "continue")
    p.add_argument("--kill", action="append", default=[], metavar="ID@T", help=f"{kill} robot ID at sim time T")
    p.add_argument("--kill-random", action="append", default=[], metavar="K@T",
                   help=f"{kill} K random followers at sim time T (seeded by --seed)")
    p.add_argument("--kill-leader", metavar="T", help=f"{kill} the leader, robot 0, at sim time T (or 'formed'); "
                                                     "not an heir that took over")
    p.add_argument("--stop", action="append", default=[], metavar="ID@T", help=f"{stop} robot ID (a hung robot)")
    p.add_argument("--cont", action="append", default=[], metavar="ID@T",
                   help=f"{cont} robot ID, stopped earlier: it rejoins with the memory it had"
                        + (" (past the 2 s lease, its link dropped and Zenoh brings it back)" if processes else ""))
    p.add_argument("--hang-leader", metavar="T:S", help=HANG_HELP)
    p.add_argument("--respawn", action="append", default=[], metavar="ID@T",
                   help="start robot ID again at sim time T (killing it first if it runs); it rejoins as a "
                        "follower" + (". Lockstep holds the clock at each fault until it is done" if processes else
                                      ", with a fresh memory"))


def _run_options(p: argparse.ArgumentParser) -> None:
    """What a run is, the same for vform sim and vform run (the same seed gives the same run)."""
    p.add_argument("scenario", help="built-in name (see 'vform scenarios') or path to a .toml file")
    p.add_argument("--seed", type=non_negative_int, default=0,
                   help="random seed for the start layout and robots (default 0)")
    p.add_argument("--radius", type=positive_metres, help="override the sensing radius R in metres")
    p.add_argument("--duration", type=positive_seconds, help="stop after this many simulated seconds")
    p.add_argument("--time-limit", type=positive_seconds, metavar="S", help=TIME_LIMIT_HELP)


def version_text() -> str:
    """This install's version, and what its runs are known by: what to compare across the machines of a run."""
    from importlib.metadata import PackageNotFoundError, version

    from agent.code_id import agent_code_id
    from world.fingerprint import code_fingerprint

    try:
        number = version("vformation")
    except PackageNotFoundError:  # run from a checkout not installed
        number = "(not installed)"
    return (f"vform {number}: code {code_fingerprint()} in-process, {code_fingerprint(processes=True)} as processes "
            f"(a summary's and vform stats' \"code\"); robot code {agent_code_id()} (a robot of other code is refused "
            "unless given --other-code)")


class _Version(argparse.Action):
    """--version, its text made only when asked (it reads the sources)."""

    def __init__(self, option_strings, dest, **kwargs):
        super().__init__(option_strings, dest, nargs=0, help="print the version, the code's fingerprints and the "
                         "robot code's id (the same on every machine of a run), and exit")

    def __call__(self, parser, namespace, values, option_string=None):
        print(version_text())
        parser.exit()


def build_parser() -> argparse.ArgumentParser:
    from deploy.kill import target
    from world.progress import add_trace_option

    ap = argparse.ArgumentParser(prog="vform", description="V formation of field-of-view-limited robot swarms "
                                 "(Yang, Wang, Bauer 2018): in-process, or one OS process per robot over Zenoh.")
    ap.add_argument("--version", action=_Version)
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = _command(sub, "scenarios", "list the built-in scenarios (docs/scenarios.md: the file format)")
    show = p.add_mutually_exclusive_group()
    show.add_argument("--show", metavar="NAME", help="print a built-in scenario's TOML, to copy and edit")
    show.add_argument("--params", action="store_true",
                      help="print a [controller] section with every parameter a file may set, at its default")
    p.set_defaults(func=cmd_scenarios)

    p = _command(sub, "sim", "run a scenario in-process (no transport) and print a summary")
    _run_options(p)
    p.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")
    p.add_argument("--channel", action="append", default=[], metavar="KEY=VALUE", help=CHANNEL_HELP)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=SET_HELP)
    p.add_argument("--record", type=output_file, metavar="FILE.rrd", help="write a Rerun recording of the run")
    _live_option(p)
    p.add_argument("--plot", type=image_file, metavar="FILE.png", help="write a trajectory plot")
    p.add_argument("--csv", type=output_file, metavar="FILE.csv",
                   help="write every robot's pose, speeds, role, state and target at every tick")
    _snapshot_options(p)
    _fault_options(p, processes=False)
    add_trace_option(p)
    _variant_option(p)
    p.set_defaults(func=cmd_sim)

    from agent.access import add_access_options
    from agent.transport import DEFAULT_ENDPOINT, DEFAULT_TLS_ENDPOINT, TICK_TIMEOUT_S

    p = _command(sub, "run", "run a scenario as real processes: world (Zenoh router), logger, one per robot")
    p.epilog = ("exit codes: 0 done, 2 bad input, 3 the world failed, 4 a robot or the logger exited before tick 0, "
                "130 interrupted")
    _run_options(p)
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep",
                   help="lockstep (deterministic, default) or realtime (wall-clock ticks)")
    p.add_argument("--listen", help=f"router endpoint (default {DEFAULT_ENDPOINT}, with --tls {DEFAULT_TLS_ENDPOINT})")
    p.add_argument("--tick-timeout", type=positive_seconds, default=TICK_TIMEOUT_S, metavar="S",
                   help="lockstep: seconds the world waits for a live robot's command before holding it still "
                   f"(default {TICK_TIMEOUT_S:g}; missed ticks are counted in the summary)")
    p.add_argument("--run-id", type=run_id_arg,
                   help="name of the run: letters, digits, _ . - (default: a timestamp); its folder is "
                   "RUNS_DIR/RUN_ID")
    p.add_argument("--runs-dir", default="runs", help="where run folders go (default ./runs)")
    p.add_argument("--no-record", action="store_true", help="do not start the Rerun logger")
    p.add_argument("--no-plot", action="store_true",
                   help="do not draw trajectories.png into the run folder (about 1 s of CPU a run, matplotlib's)")
    _live_option(p)
    add_access_options(p)
    p.add_argument("--csv", action="store_true", help="also write trajectory.csv into the run folder: every "
                   "robot's pose, speeds, role, state and target at every tick (exact, from the world)")
    p.add_argument("--channel", action="append", default=[], metavar="KEY=VALUE", help=CHANNEL_HELP)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=SET_HELP)
    _fault_options(p, processes=True)
    add_trace_option(p)
    p.add_argument("--keep-going", action="store_true",
                   help="run on past the formation to --duration or the time limit (to kill robots with vform kill)")
    p.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")
    _variant_option(p)
    p.set_defaults(func=cmd_run)

    p = _command(sub, "stats", "many seeds in parallel, resumable, tabulated beside the paper's Table 1")
    p.add_argument("scenario", nargs="*", help="scenarios to run (or use --paper)")
    p.add_argument("--paper", action="store_true", help="the paper's Table 1 layout with its run counts")
    p.add_argument("--seeds", type=positive_int, help="runs per scenario and radius (default 10)")
    p.add_argument("--seed-start", type=non_negative_int, default=0,
                   help="the first seed (default 0): seeds SEED_START .. SEED_START + SEEDS - 1")
    p.add_argument("--radius", type=positive_metres, action="append", help="sensing radius (repeatable)")
    _variant_option(p, repeatable=True)
    p.add_argument("--workers", type=positive_int,
                   help="worker processes (default 2; with --mode realtime 1: its runs keep the wall clock)")
    p.add_argument("--mode", choices=("inproc", "lockstep", "realtime"), default="inproc",
                   help="inproc (default): the in-process engine; lockstep or realtime: each run as real processes, "
                        "as vform run makes it (no recording), its row's faults column saying so")
    p.add_argument("--kill-random", action="append", default=[], metavar="K@T",
                   help="kill K random followers at T (seconds, or 'formed': at the first formation)")
    p.add_argument("--kill-leader", metavar="T[,T...]",
                   help="kill the leader, robot 0, at T (seconds or 'formed'); several times: a row for each")
    p.add_argument("--hang-leader", metavar="T:S", help=HANG_HELP)
    p.add_argument("--time-limit", type=positive_seconds, metavar="S", help=TIME_LIMIT_HELP)
    p.add_argument("--channel", action="append", default=[], metavar="KEY=V[,V...]",
                   help=CHANNEL_HELP + "; with values joined by ',' a sweep, as --set's")
    p.add_argument("--set", action="append", default=[], metavar="KEY=V[,V...]",
                   help="controller parameter KEY=VALUE for every run, as vform sim's --set (repeatable); with "
                   "values joined by ',' a sweep: a row for each, and for each combination of several such keys")
    p.add_argument("--results", type=results_file, default="runs/stats.jsonl",
                   help="results file; finished runs are not redone")
    p.add_argument("--remeasure", action="store_true",
                   help="run again the finished runs measured with other code (the controller, the world's engine "
                   "or the scenarios changed since), each compared with what it gave then; the new result counts")
    p.add_argument("--table-only", action="store_true",
                   help="run nothing: tabulate the runs already in the results file (say, of a sweep still going)")
    p.add_argument("--again", action="store_true",
                   help="make every run the results file holds again with this code, where it was measured with "
                        "other code (the controller changed: its tables measured again), each compared with what "
                        "it gave then; no SCENARIO or sweep options: each run says its own")
    p.add_argument("--code", metavar="HASH",
                   help="with --again: only the runs measured with that code (a summary's 'code', vform --version)")
    p.add_argument("--markdown", type=output_file, metavar="FILE.md", help="also write the table as Markdown")
    p.add_argument("--plot", type=image_file, metavar="FILE.png",
                   help="also plot success and formation time against the one swept --set or --channel key (or "
                        "forming again, and how soon, against --kill-leader's times), or else against R (the large "
                        "swarm, beside the paper's)")
    p.add_argument("--json", action="store_true", help="print the table as JSON")
    p.set_defaults(func=cmd_stats)

    p = _command(sub, "bench", "benchmarks that print ratios side by side in one run")
    p.add_argument("what", choices=["transport", "logger", "tls"],
                   help="transport: in-process vs processes over Zenoh; logger: the recorder's cost at 201 robots; "
                   "tls: the same runs over plain TCP and over TLS (--tls)")
    p.add_argument("--turn-seconds", type=positive_seconds, default=60.0, help="simulated seconds of turn (default 60)")
    p.add_argument("--large-seconds", type=positive_seconds, default=10.0,
                   help="simulated seconds of large lockstep (default 10)")
    p.add_argument("--realtime-seconds", type=positive_seconds, default=20.0,
                   help="seconds of large in realtime mode (default 20)")
    p.add_argument("--live", action="store_true",
                   help="logger: a second run streaming live to a viewer too (--live), beside the first")
    p.add_argument("--rounds", type=positive_int, default=1,
                   help="tls: pairs of runs per stage, which goes first alternating (default 1: plain first)")
    p.add_argument("--robot-certs", action="store_true",
                   help="tls: TLS with one certificate for all against TLS with each robot's own (vform certs "
                   "--robots), whose messages the router checks against its access control")
    p.add_argument("--json", action="store_true", help="print the figures as one JSON object on stdout")
    p.set_defaults(func=cmd_bench)

    p = _command(sub, "kill", "signal robots of a running swarm (started by vform run or vform robots on this host) "
                 "by id or as the one leading, or a vform run's world or logger, or a vform world's")
    p.add_argument("targets", type=target, nargs="+", metavar="ID",
                   help="robot ids to signal (0 is the first leader); leader: the robot leading now, as the world's "
                   "status says (an heir, once the first leader died), or on a host of vform robots only the robot "
                   "of theirs that says it leads; or world, logger: a vform run's, or a vform world's alone (killed, "
                   "the world is a world that failed: the run ends, its robots stop their wheels and leave)")
    p.add_argument("--run", metavar="RUN_ID",
                   help="the run's id or folder (default: the run going on this host; with several going, say which)")
    p.add_argument("--runs-dir", default="runs", help="where vform run keeps its runs (default runs)")
    p.add_argument("--signal", choices=("KILL", "STOP", "CONT", "TERM", "USR2"), default="KILL",
                   help="KILL (default: a dead robot), STOP (a hung one), CONT (it resumes), TERM, USR2 (it writes "
                   "its threads' stacks on its stderr, and goes on: where one that seems stuck is; vform kill says "
                   "where they go)")
    p.set_defaults(func=cmd_kill)

    p = _command(sub, "ps", "the runs going on this host (vform run, vform robots, vform world): how far each is, "
                 "who leads, which of its processes still run")
    p.add_argument("--runs-dir", default="runs", help="where vform run keeps its runs (default runs)")
    p.add_argument("--json", action="store_true", help="print a JSON list, an object per run, on stdout")
    p.set_defaults(func=cmd_ps)

    p = _command(sub, "report", "read a .rrd recording back and recompute the run's summary")
    p.add_argument("file", metavar="FILE.rrd", help="a recording, say runs/RUN_ID/run.rrd, or a vform run folder")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object on stdout")
    p.add_argument("--plot", type=image_file, metavar="FILE.png",
                   help="also draw the run's trajectories, as vform sim --plot does")
    p.add_argument("--csv", type=output_file, metavar="FILE.csv",
                   help="also write the recorded trajectories, a row per robot per tick (float32 poses, as recorded)")
    _snapshot_options(p)
    p.set_defaults(func=cmd_report)

    p = _command(sub, "compare", "two runs tick by tick, from recordings or trajectory CSVs: the same run, or where "
                 "they part and by how much (exit code 0 the same, 1 not)")
    p.add_argument("a", metavar="A", help="a run's recording (.rrd) or trajectory CSV (vform sim/run/report --csv), "
                   "or a vform run folder (its trajectory.csv, else its run.rrd)")
    p.add_argument("b", metavar="B", help="the other run's, either kind")
    p.add_argument("--tolerance", type=non_negative_number, default=0.0, metavar="X",
                   help="pose numbers (metres, radians) differing by no more than X are equal (default 0: exactly)")
    p.add_argument("--plot", type=image_file, metavar="FILE.png", help="also plot the distance over time")
    p.add_argument("--json", action="store_true", help="print the comparison as one JSON object on stdout")
    p.set_defaults(func=cmd_compare)

    p = _command(sub, "view", "open recordings, or (--live) wait for runs to stream theirs: the native viewer "
                 "with a display, else the web viewer")
    p.add_argument("files", metavar="FILE.rrd", nargs="*",
                   help="the recordings to open, or vform run folders (several: side by side in one viewer, each "
                   "its own recording)")
    p.add_argument("--live", action="store_true",
                   help="open no file: listen on --port for runs started with --live (vform run, sim or viz)")
    p.add_argument("--bind", default="127.0.0.1",
                   help="address the viewer listens on (default 127.0.0.1; 0.0.0.0 for runs on other machines)")
    from viz.live import DEFAULT_PORT

    p.add_argument("--port", type=port_number, default=DEFAULT_PORT,
                   help=f"gRPC port of the served recording, or the one --live listens on (default {DEFAULT_PORT})")
    p.add_argument("--web-port", type=port_number, default=9090, help="web viewer port (default 9090)")
    p.add_argument("--web", action="store_true", help="serve the web viewer even where there is a display")
    p.set_defaults(func=cmd_view)

    p = _command(sub, "router", "a Zenoh router alone, for a world that joins routers of your own "
                 "(vform world -- --connect) instead of hosting one")
    p.add_argument("--listen", action="append", help=f"endpoint to listen on (repeatable; default {DEFAULT_ENDPOINT}, "
                   f"with --tls {DEFAULT_TLS_ENDPOINT})")
    p.add_argument("--connect", action="append", default=[],
                   help="another router to link up with (repeatable): one router per site, say")
    add_access_options(p)
    p.set_defaults(func=cmd_router)

    from deploy.robots import parse_ids

    p = _command(sub, "robots", "several robot processes on this host for a world elsewhere: started, watched, "
                 "stopped together on Ctrl-C (vform robots 0-3,7 -- --connect tcp/HOST:7447 --run-id ID ...)")
    p.usage = "vform robots [-h] [--runs-dir RUNS_DIR] IDS -- ROBOT_OPTIONS..."
    p.add_argument("ids", type=parse_ids, metavar="IDS", help="robot ids, as 0-3,7")
    p.add_argument("--runs-dir", default="runs",
                   help="where the robots' pids go, in RUN_ID-robots-PID/ (default ./runs), for vform kill")
    p.epilog = ("after '--': every robot's options, the same for each (vform agent -- --help): --connect, --run-id, "
                "--tls, --secret-file, ...; exit code 0 when every robot stopped or ended with its world")
    p.set_defaults(func=cmd_robots, rest=[])

    p = _command(sub, "certs", "make the certificates of a run over TLS (--tls DIR): an authority, a certificate "
                 "naming the world's hosts, and (--robots, --logger) robots' and loggers' own")
    p.add_argument("folder", metavar="DIR", help="where ca.pem, cert.pem and key.pem go (made if missing)")
    from deploy.certs import host_name, valid_days

    p.add_argument("--host", action="append", default=[], metavar="NAME", type=host_name,
                   help="a name or address robots connect to the world by (repeatable; localhost, 127.0.0.1 "
                   "and ::1 are always named)")
    p.add_argument("--days", type=valid_days, default=365, help="how long they are valid, up to 36500 (default 365)")
    p.add_argument("--robots", type=parse_ids, default=[], metavar="IDS",
                   help="also a certificate of its own for each of these robots (as 0-30 or 0-3,7), in DIR/robot-ID/: "
                   "the world's router then lets the holder speak only as that robot, and refuses certificates of "
                   "this authority other than the world's and theirs")
    p.add_argument("--logger", action="store_true",
                   help="also a certificate for loggers, in DIR/logger/: the world's router then lets its holder only "
                   "record (hear the world's state, ask for its history), not steer or hear the robots")
    p.add_argument("--loggers", type=_logger_names, default=[], metavar="NAMES",
                   help="also a certificate for each logger named (as observer,lab), in DIR/logger-NAME/, with a "
                   "logger's rights: loggers told apart, each revoked alone (vform viz -- --logger-name NAME)")
    p.add_argument("--force", action="store_true", help="replace the folder's certificates (robot and logger folders "
                   "too; with --add, only those named)")
    p.add_argument("--authority-key", metavar="FILE",
                   help="keep the authority's private key in FILE (owner-only; not in DIR, which goes to every "
                   "machine), for --add; without it the key is dropped")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--add", action="store_true",
                      help="add to DIR, signed by its authority (--authority-key FILE): certificates for --robots that "
                      "join later, a --logger or --loggers, and with --host the world's certificate again naming "
                      "those hosts too; identities.json gains them and every certificate made before still holds (with "
                      "--force, a part given a new one: its old one is then refused)")
    mode.add_argument("--check", action="store_true",
                      help="make nothing: say what DIR's certificate names, until when, which certificates end within "
                      "30 days, and what in it the world would refuse (exit code 1 then); DIR may be a robots' host's, "
                      "holding only robot-N/ (or logger) folders")
    mode.add_argument("--revoke", action="store_true",
                      help="take away the certificates of --robots IDS (or --logger, --loggers NAMES), lost or stolen: "
                      "identities.json names them no more, so the world's router started with it refuses them "
                      "everything, and their names are never given again; needs no authority key")
    p.set_defaults(func=cmd_certs)

    for name, text, func in (
            ("world", "the world process alone (for multi-host runs), its summary printed at its end; see "
                      "'vform world -- --help'", cmd_world),
            ("agent", "one robot process (for multi-host runs); see 'vform agent -- --help'", cmd_agent),
            ("viz", "the Rerun logger alone: record a running swarm; see 'vform viz -- --help'", cmd_viz)):
        p = sub.add_parser(name, help=text, add_help=False)
        p.add_argument("rest", nargs=argparse.REMAINDER, help="the process's own options")
        p.set_defaults(func=func)
    return ap


PASS_THROUGH = {"world": cmd_world, "agent": cmd_agent, "viz": cmd_viz}


def _stdout_to_null() -> None:
    """stdout to /dev/null: what its buffer still holds goes there at exit, and cannot fail again."""
    null = os.open(os.devnull, os.O_WRONLY)
    os.dup2(null, sys.stdout.fileno())
    os.close(null)


def _stdout_written(code: int) -> int:
    """What is left of stdout written, or said where it cannot be (a full disk under `--json > F`): Python's own
    flush at exit printed "Exception ignored" and a traceback, exit code 120. Exit code 1 then, unless worse."""
    try:
        sys.stdout.flush()
    except OSError as exc:
        _stdout_to_null()
        print(f"vform: error: cannot write its output (stdout): {exc.strerror}", file=sys.stderr)
        return code or 1
    return code


def main(argv: list[str] | None = None) -> int:
    try:
        code = _main(argv)
    except KeyboardInterrupt:  # in the imports or the parser, before the command's own handling: no traceback
        print("vform: interrupted", file=sys.stderr)
        code = 130
    code = _stdout_written(code)
    if (recording := sys.modules.get("viz.rerun_log")) is not None:  # vform sim --live (vform viz: its main)
        code = recording.exit_past_left_streams(code)
    return code


def _main(argv: list[str] | None) -> int:
    outlast_the_terminal()
    if hasattr(sys.stdout, "reconfigure"):  # a stdout that cannot encode the tables' "−" (ascii, latin-1): "?"
        sys.stdout.reconfigure(errors="replace")
    whole_lines_on_stderr()  # vform agent, world and viz write to a run's shared log too
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] and argv[0] in PASS_THROUGH:  # their own parsers take every option, with or without '--'
        swarm_process()  # as python -m world/agent/viz (the part of it done above already does nothing twice)
        return PASS_THROUGH[argv[0]](argparse.Namespace(rest=argv[1:]))
    from world.scenario import ScenarioError

    rest = None
    if argv[:1] == ["robots"] and "--" in argv:  # what follows is every robot's, for the robots' own parser
        argv, rest = argv[:argv.index("--")], argv[argv.index("--") + 1:]
    ap = build_parser()
    args, unknown = ap.parse_known_args(argv)
    if unknown and getattr(args, "func", None) is cmd_robots:
        print(f"vform robots: error: {' '.join(unknown)}: the robots' options go after '--' (vform robots IDS -- "
              "--connect ...)", file=sys.stderr)
        return 2
    if unknown:
        ap.error(f"unrecognized arguments: {' '.join(unknown)}")  # as parse_args says it
    if rest is not None:
        args.rest = rest
    args.command_line = shlex.join(["vform", *argv])  # in summaries: what to type to run it again
    if getattr(args, "variant", "x") is None:
        args.variant = ["default"]
    try:
        return args.func(args)
    except ScenarioError as exc:
        print(f"vform: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("vform: interrupted", file=sys.stderr)
        if getattr(args, "json", False) and args.func in (cmd_sim, cmd_run):  # before the run's own handlers
            print(json.dumps({"scenario": args.scenario, "seed": args.seed, "mode": getattr(args, "mode", "inproc"),
                              "success": False, "formed_at_s": None, "sim_time_s": 0.0, "interrupted": True,
                              "error": "interrupted before the run started", "command": args.command_line}))
        return 130
    except BrokenPipeError:  # e.g. piped into head: not an error of ours
        _stdout_to_null()
        return 0
    except OSError as exc:
        from world.files import DISK_ERRORS

        if exc.errno not in DISK_ERRORS:
            raise
        print(f"vform: error: cannot write {exc.filename or 'its output'}: {exc.strerror}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())

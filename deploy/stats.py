"""vform stats: many seeds of one or more scenarios in worker processes, resumable, tabulated
beside the paper's Table 1 with 95 % intervals."""

from __future__ import annotations

import json
import math
import os
import shlex
import shutil
import signal
import statistics
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import contextmanager, suppress
from dataclasses import dataclass, replace
from multiprocessing import get_context, parent_process
from pathlib import Path

from agent.startup import interrupt, on_ending_signals
from deploy.launcher import die_with_parent
from world.files import naming
from world.fingerprint import code_fingerprint, scenario_id
from world.metrics import format_out_of_slot

# Paper, Table 1 (and Section 4 for the single runs): (robots, R) -> (success %, mean s, runs)
PAPER = {
    ("obstacles", 30.0): (100, 130.4, 20),
    ("turn", 30.0): (100, None, 20),  # the table's 31-robot row gives 100 %; its run count is not legible
    ("large", 30.0): (0, None, 10),
    ("large", 50.0): (10, 1801.3, 10),
    ("large", 70.0): (50, 1405.8, 10),
    ("large", 100.0): (100, 1283.6, 10),
}
PAPER_RUNS = [("obstacles", None, 20), ("turn", None, 20), ("large", 30.0, 10), ("large", 50.0, 10),
              ("large", 70.0, 10), ("large", 100.0, 10)]


@dataclass(frozen=True)
class Condition:
    """Faults applied to every run of a sweep (empty: none)."""

    kill_random: tuple[str, ...] = ()
    kill_leader: str | None = None
    channel: tuple[str, ...] = ()
    hang_leader: str | None = None  # T:S
    mode: str = "inproc"  # or a run as real processes (vform run): "lockstep", "realtime"
    time_limit_s: float | None = None  # the scenario's own unless given: a late fault given time to re-form

    @property
    def processes(self) -> bool:
        return self.mode != "inproc"

    @property
    def label(self) -> str:
        parts = [f"{self.mode} processes"] if self.processes else []
        parts += [f"kill-random {k}" for k in self.kill_random]
        parts += [f"kill-leader @{self.kill_leader}"] if self.kill_leader is not None else []
        if self.hang_leader is not None:
            when, _, hold = self.hang_leader.partition(":")
            parts.append(f"hang-leader @{when} for {hold} s")
        parts += [f"time limit {self.time_limit_s:g} s"] if self.time_limit_s is not None else []
        parts += list(self.channel)
        return ", ".join(parts) or "none"

    def faults(self) -> tuple:
        """The fault schedule of each run (raises ScenarioError on a bad spec)."""
        from world.faults import parse_faults

        return tuple(parse_faults(kill_random=self.kill_random, kill_leader=self.kill_leader,
                                  hang_leader=self.hang_leader))


def condition_of(label: str) -> Condition:
    """The Condition a label names (Condition.label read back): to make a stored run's job again."""
    kill_random, channel, kw = [], [], {}
    for part in [] if label == "none" else label.split(", "):
        if part.endswith(" processes"):
            kw["mode"] = part.removesuffix(" processes")
        elif part.startswith("kill-random "):
            kill_random.append(part.removeprefix("kill-random "))
        elif part.startswith("kill-leader @"):
            kw["kill_leader"] = part.removeprefix("kill-leader @")
        elif part.startswith("hang-leader @"):
            when, _, hold = part.removeprefix("hang-leader @").removesuffix(" s").partition(" for ")
            kw["hang_leader"] = f"{when}:{hold}"
        elif part.startswith("time limit "):
            kw["time_limit_s"] = float(part.removeprefix("time limit ").removesuffix(" s"))
        else:
            channel.append(part)
    return Condition(tuple(kill_random), channel=tuple(channel), **kw)


def stored_jobs(path: Path, code: str | None = None) -> tuple[list[tuple], list[str]]:
    """The jobs of the runs a results file holds (each key's last line; with code, of the runs measured with that
    code only), to run them again with this code (vform stats --again); and those that cannot be, each with why:
    a scenario file changed since, or gone."""
    jobs, left = [], []
    for key, r in load_results(path).items():
        if code is not None and r.get("code") != code:
            continue
        scen, radius, variant, label, seed = key.rsplit("|", 4)
        name = scen.rpartition("#")[0] or scen  # a file is known by its path and its content's hash
        if name != scen and scenario_id(name) != scen:
            left.append(f"{key}: {name} no longer holds what it held then")
            continue
        jobs.append((name, None if radius == "-" else float(radius), variant, int(seed), condition_of(label)))
    return jobs, left


def job_key(scenario: str, radius: float | None, variant: str, seed: int, cond: Condition = Condition()) -> str:
    return f"{scenario_id(scenario)}|{radius if radius is not None else '-'}|{variant}|{cond.label}|{seed}"


def rerun_command(job: tuple, seed: int) -> str:
    """The command that makes one run of a job again, to plot, record or trace a failed one: vform sim, the very
    run (an in-process run is deterministic), or for a run as processes vform run in its mode (in realtime, one
    like it)."""
    scenario, radius, variant = job[:3]
    cond = _condition(job)
    name, settings = _split_label(variant)
    parts = ["vform", "run", scenario, "--mode", cond.mode] if cond.processes else ["vform", "sim", scenario]
    parts += ["--seed", str(seed)]
    parts += ["--radius", f"{radius:g}"] if radius is not None else []
    parts += ["--variant", name] if name != "default" else []
    options = [("--set", settings), ("--channel", cond.channel), ("--kill-random", cond.kill_random),
               ("--kill-leader", [cond.kill_leader] if cond.kill_leader is not None else []),
               ("--hang-leader", [cond.hang_leader] if cond.hang_leader is not None else []),
               ("--time-limit", [f"{cond.time_limit_s:g}"] if cond.time_limit_s is not None else [])]
    for opt, values in options:
        for v in values:
            parts += [opt, v]
    return shlex.join(parts)


def sweep_settings(items: list[str]) -> list[list[str]]:
    """--set KEY=V1,V2,... options as the settings of each run of a sweep: every combination of the values."""
    combos: list[list[str]] = [[]]
    for item in items:
        key, sep, values = item.partition("=")
        combos = [c + [f"{key}{sep}{v}"] for c in combos for v in (values.split(",") if sep else [""])]
    return combos


def variant_label(scenario, variant: str, settings: list[str]) -> str:
    """The variant a sweep's run is stored and tabulated under: the named variant, then what --set sets (as
    Scenario.with_settings writes it; a bad setting raises ScenarioError naming it)."""
    return scenario.with_variant(variant).with_settings(settings).variant


def _split_label(label: str) -> tuple[str, list[str]]:
    name, *settings = label.split(" ")
    return name, settings


def swept_keys(items: list[str]) -> list[str]:
    """The keys of --set options given several values."""
    return sorted({key for key, _, values in (i.partition("=") for i in items) if "," in values})


KILL_LEADER = "kill-leader"  # swept by --kill-leader T1,T2,...: its row's faults say "kill-leader @T"


def _swept_value(key: str, settings: list[str]) -> str | None:
    """The value a variant's setting or a row's fault gives key: "k=v" or, for the leader's kill, "kill-leader @T"."""
    for s in settings:
        name, sep, value = s.partition(" @" if key == KILL_LEADER else "=")
        if sep and name == key:
            return value
    return None


def sweep_points(rows: list[dict], key: str | None) -> list[dict]:
    """Table rows as points of a sweep plot (viz.plot.plot_sweep): against the value of the --set or --channel key
    swept, read off each row's variant or faults, the series being the rest of them (with the scenario and R where
    several are); with key None against R, a series per variant."""
    many = {f: len({r[f] for r in rows}) > 1 for f in ("scenario", "radius_m")}
    points = []
    for r in rows:
        if key is None:
            points.append({**r, "x": r["radius_m"], "series": r["variant"]})
            continue
        name, settings = _split_label(r["variant"])
        faults = [] if r["condition"] == "none" else r["condition"].split(", ")
        x = float(_swept_value(key, settings + faults))
        series = [r["scenario"]] * many["scenario"] + [f"R {r['radius_m']:g} m"] * many["radius_m"]
        series += [name] + [s for s in settings + faults if _swept_value(key, [s]) is None]
        points.append({**r, "x": x, "series": " ".join(series)})
    return points


def _condition(job: tuple) -> Condition:
    return job[4] if len(job) > 4 else Condition()


def _process_run(scenario: str, radius: float | None, variant: str, seed: int, cond: Condition) -> dict:
    """A sweep's run as real processes, as vform run makes it (no recording). The launcher's and the world's words
    go to a log of the run's own (fd 2, which the world inherits), read only if the run failed."""
    from deploy.launcher import free_port, launch
    from world.scenario import load_scenario

    name, settings = _split_label(variant)
    with tempfile.TemporaryDirectory(prefix="vform-stats-", dir=_SCRATCH) as tmp:
        log_path = os.path.join(tmp, "run.log")
        log, saved = os.open(log_path, os.O_WRONLY | os.O_CREAT, 0o600), os.dup(2)
        os.dup2(log, 2)
        try:
            _, summary = launch(scenario, load_scenario(scenario).robots, seed, cond.mode,
                                f"tcp/127.0.0.1:{free_port()}", "stats", radius, None, record=False, runs_dir=tmp,
                                plot=False, variant=name, settings=settings, channel=cond.channel,
                                faults=list(cond.faults()), time_limit=cond.time_limit_s)
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            os.close(log)
        if "error" in summary:
            with open(log_path) as f:
                said = f.read()[-1500:]
            raise RuntimeError(f"{scenario} seed {seed} as {cond.mode} processes: {summary['error']}\n{said}")
    return summary


def run_job(scenario: str, radius: float | None, variant: str, seed: int, cond: Condition = Condition()) -> dict:
    from world.engine import run_inproc
    from world.scenario import load_scenario

    if cond.processes:
        summary = _process_run(scenario, radius, variant, seed, cond)
    else:
        s = load_scenario(scenario)
        if radius is not None:
            s = s.with_radius(radius)
        if cond.channel:
            s = s.with_channel(list(cond.channel))
        name, settings = _split_label(variant)
        s = s.with_variant(name).with_settings(settings)
        if cond.time_limit_s is not None:
            s = replace(s, time_limit_s=cond.time_limit_s)
        summary, _ = run_inproc(s, seed, faults=cond.faults())
    keep = ("scenario", "seed", "robots", "sensing_radius_m", "success", "formed_at_s", "first_formed_at_s",
            "sim_time_s", "wall_time_s", "contacts", "min_separation_m", "left", "right", "in_slot",
            "out_of_slot", "start_apart")
    out = {k: summary[k] for k in keep}
    if "late_command_fraction" in summary:  # realtime: the robots that missed their tick
        out["late_command_fraction"] = summary["late_command_fraction"]
    # re-formed after each robot lost, and after each one back (a hung one let go)
    reform = [d["time_to_reform_s"] for d in summary.get("disturbances", []) if d["kind"] in ("died", "rejoined")]
    out.update(variant=variant, condition=cond.label, key=job_key(scenario, radius, variant, seed, cond),
               reformed=bool(reform) and all(t is not None for t in reform),
               time_to_reform_s=max(reform) if reform and all(t is not None for t in reform) else None)
    return out


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval for k successes in n runs."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, centre - half), min(1.0, centre + half)


def load_results(path: Path) -> dict[str, dict]:
    """key -> run of a results file; of a run stored more than once (two files joined, or a variant renamed onto
    another's runs) the last line counts, and how many were so is said."""
    done, repeated = {}, set()
    if path.exists():
        for n, line in enumerate(path.read_text().splitlines(), 1):
            if not line.strip():
                continue
            try:
                r = json.loads(line)
                if r["key"] in done and "remeasured" not in r:  # a run measured again (--remeasure) is no repeat
                    repeated.add(r["key"])
                done[r["key"]] = r
            except (json.JSONDecodeError, KeyError):
                print(f"vform stats: {path}:{n}: skipped an unreadable line", file=sys.stderr)
    if repeated:
        first = min(repeated)
        print(f"vform stats: {path}: runs stored more than once: {len(repeated)} (such as {first}); the last line "
              f"of each is used", file=sys.stderr)
    return done


def _ends_a_line(path: Path) -> bool:
    """Whether the file is empty or its last line is whole (ends with a newline)."""
    with path.open("rb") as f:
        if f.seek(0, os.SEEK_END) == 0:
            return True
        f.seek(-1, os.SEEK_END)
        return f.read(1) == b"\n"


_SCRATCH: str | None = None  # a worker's: where its runs as processes keep their folders (run_all removes it)


def _tracker_outlasting_ctrl_backslash() -> None:
    """multiprocessing's resource tracker, started now with SIGQUIT ignored (an ignored signal stays so across its
    exec). A terminal sends Ctrl-\\ to its whole foreground group, and the tracker, which ignores only SIGINT and
    SIGTERM, died of it: "resource_tracker: process died unexpectedly, relaunching. Some resources might leak"."""
    from multiprocessing import resource_tracker

    before = signal.signal(signal.SIGQUIT, signal.SIG_IGN)
    try:
        resource_tracker.ensure_running()
    finally:
        signal.signal(signal.SIGQUIT, before)


def _worker_start(scratch: str | None = None) -> None:
    global _SCRATCH
    _SCRATCH = scratch
    signal.signal(signal.SIGQUIT, signal.SIG_IGN)  # a terminal's Ctrl-\ reaches it too: the sweep stops it
    parent = parent_process()
    die_with_parent(parent.pid if parent is not None else None)  # the sweep may die before this worker asks


# what a stored run says of how it was measured, not of what came out
NOT_OUTCOME = {"key", "wall_time_s", "code", "measured_at", "measured_as", "remeasured"}


def changes(old: dict, new: dict) -> list[str]:
    """The outcome fields two results of one run disagree on, as 'field old -> new' (fields both hold)."""
    return [f"{k} {old[k]} -> {new[k]}" for k in sorted(set(old) & set(new) - NOT_OUTCOME) if old[k] != new[k]]


def remove_stale_scratch() -> list[str]:
    """Remove the scratch folders of sweeps SIGKILLed (nothing of theirs ran to remove them): each is named by its
    sweep's pid, and is left alone while a process of that pid is there. Returns the folders removed."""
    gone = []
    for d in Path(tempfile.gettempdir()).glob("vform-stats-*-*"):
        pid = d.name.split("-")[2]
        if not (pid.isdecimal() and d.is_dir() and d.stat().st_uid == os.getuid()):
            continue
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            shutil.rmtree(d, ignore_errors=True)
            gone.append(str(d))
        except PermissionError:  # someone else's process has that pid now: the folder may be its
            pass
    return gone


@contextmanager
def _removed(folder: str | None):
    """folder (if any), removed once the block is left, however (after the pool: its workers are gone by then)."""
    try:
        yield folder
    finally:
        if folder:
            shutil.rmtree(folder, ignore_errors=True)


def _workers(n: int) -> str:
    return f"{n} worker{'s' if n != 1 else ''}"


def run_all(jobs: list[tuple], results_path: Path, workers: int, progress: bool = True,
            run: bool = True, remeasure: bool = False) -> dict[str, dict]:
    """Run the jobs not yet in results_path (none when run is False), and with remeasure those measured with other
    code, each compared with what it gave then; returns every finished run."""
    done = load_results(results_path)
    key = {j: job_key(*j) for j in jobs}  # once each: a file scenario's key reads and hashes the file
    todo = [j for j in jobs if key[j] not in done]
    codes = {p: code_fingerprint(processes=p) for p in {_condition(j).processes for j in jobs}}
    code = {j: codes[_condition(j).processes] for j in jobs}
    other = [j for j in jobs if key[j] in done and done[key[j]].get("code") != code[j]]
    if other and not (remeasure and run):
        print(f"vform stats: {len(other)} of the finished runs in {results_path} were measured with other code "
              f"(the controller, the world's engine or the scenarios changed since); they are used as they are. "
              f"Give --remeasure to run them again with this code (each is compared with what it gave)",
              file=sys.stderr)
    if remeasure and run:
        todo += other
    before = {key[j]: done[key[j]] for j in other} if remeasure else {}
    same, changed = 0, []
    if not run:
        if not results_path.exists():  # a mistyped name, else an empty table and no word why
            print(f"vform stats: {results_path}: no such results file (--table-only: none run)", file=sys.stderr)
        elif todo:
            print(f"vform stats: {len(todo)} of {len(jobs)} runs are not in {results_path} yet (--table-only: "
                  f"none run)", file=sys.stderr)
        return done
    if progress:
        again = f" (of them {len(before)} measured with other code, to measure again)" if before else ""
        # a mistyped --results becomes a file of its own, and a folder: said, not made without a word
        new = "" if results_path.exists() else \
            " (a new file)" if results_path.parent.is_dir() else " (a new file, in a new folder)"
        print(f"vform stats: {len(jobs)} runs, {len(jobs) - len(todo)} already in {results_path}{new}, "
              f"{len(todo)} to do{again} on {_workers(workers)}", file=sys.stderr)
    t0 = time.perf_counter()
    tty = sys.stderr.isatty()
    results_path.parent.mkdir(parents=True, exist_ok=True)
    old_term = on_ending_signals(interrupt)  # a sweep ended by any of them: finished runs kept, workers stopped
    # the folders of runs as processes: a worker killed mid-run (Ctrl-C) cannot remove its own; named by this
    # sweep's pid, so that the next sweep removes it if this one is SIGKILLed
    scratch = None
    if any(_condition(j).processes for j in todo):
        remove_stale_scratch()
        scratch = tempfile.mkdtemp(prefix=f"vform-stats-{os.getpid()}-")
    _tracker_outlasting_ctrl_backslash()
    # workers die with this process however it ends (even SIGKILL): a sweep leaves nothing running
    with _removed(scratch), results_path.open("a") as out, ProcessPoolExecutor(
            workers, mp_context=get_context("spawn"), initializer=_worker_start, initargs=(scratch,)) as pool:
        if not _ends_a_line(results_path):
            out.write("\n")  # after a row cut short (a sweep killed as it wrote): the next row would join it
        futures = {pool.submit(run_job, *j): j for j in todo}
        try:
            for i, fut in enumerate(as_completed(futures), 1):
                r = {**fut.result(), "code": code[futures[fut]]}
                old = before.get(r["key"])
                diff = changes(old, r) if old is not None else []
                if old is not None:
                    r["remeasured"] = old.get("code", "unknown")
                    same += not diff
                    changed += [f"{r['key']}: {', '.join(diff)}"] if diff else []
                try:
                    out.write(json.dumps(r) + "\n")
                    out.flush()  # a finished run is never redone, whatever happens next
                except OSError as exc:  # a full disk: said naming the file, and the sweep stops
                    with suppress(OSError):
                        out.close()  # else closed at the with's end, its unwritten row raised again, naming no file
                    raise naming(exc, results_path) from None
                done[r["key"]] = r
                if progress:
                    el = time.perf_counter() - t0
                    eta = el / i * (len(todo) - i)
                    line = f"  {i}/{len(todo)} done, {el:6.0f} s elapsed, ~{eta:6.0f} s left"
                    if tty:
                        sys.stderr.write(f"\r{line}   ")
                    else:  # a log file gets a line per run, with what it gave
                        outcome = f"formed {r['formed_at_s']:.1f} s" if r["success"] else "no formation"
                        if old is not None:
                            outcome += f" ({'changed: ' + ', '.join(diff) if diff else 'as measured before'})"
                        sys.stderr.write(f"{line}: {r['key']} {outcome}\n")
                    sys.stderr.flush()
        except BaseException:  # Ctrl-C, a full disk, a run that raised: the pool's exit would wait for every run
            # its workers killed, the pool is broken and runs nothing more. Its futures are left as they are: the
            # pool's thread sets each one's BrokenProcessPool, and raised on those cancelled here before (Python
            # 3.11's InvalidStateError, a traceback on the terminal after 2 Ctrl-C of 6)
            for proc in list(getattr(pool, "_processes", {}).values()):  # a running job is not waited for
                proc.kill()
            raise
        finally:
            for s, h in old_term.items():
                signal.signal(s, h)
            if same or changed:  # said however the sweep ends: what was measured again is kept
                sys.stderr.write(f"{chr(10) if tty else ''}vform stats: measured again with this code: {same} as "
                                 f"before in every outcome, {len(changed)} changed"
                                 + "".join(f"\n  {c}" for c in changed[:10])
                                 + (f"\n  ... and {len(changed) - 10} more" if len(changed) > 10 else "") + "\n")
    if progress and todo:
        el = time.perf_counter() - t0
        sys.stderr.write(f"{chr(10) if tty else ''}vform stats: {len(todo)} runs in {el:.0f} s ({el / 60:.1f} min) "
                         f"on {_workers(workers)}\n")
    return done


def table(jobs: list[tuple], done: dict[str, dict]) -> list[dict]:
    groups: dict[tuple, list[dict]] = {}
    job_of: dict[tuple, tuple] = {}  # a group's job, for the command that makes one of its runs again
    seeds: dict[tuple, list[int]] = {}  # its runs' seeds, in the order of its runs
    for j in jobs:
        r = done.get(job_key(*j))
        if r is not None:
            cond = _condition(j)
            group = (j[0], r["scenario"], r["sensing_radius_m"], r["variant"], r["robots"], cond)
            groups.setdefault(group, []).append(r)
            seeds.setdefault(group, []).append(j[3])
            job_of.setdefault(group, j)
    files_of: dict[str, set] = {}
    for given, scen, *_ in groups:
        files_of.setdefault(scen, set()).add(given)
    rows = []
    for group, rs in groups.items():
        given, scen, radius, variant, robots, cond = group
        # two files of one name (a sweep by file): each row says which it is
        shown = f"{scen} ({given})" if len(files_of[scen]) > 1 else scen
        faulted = bool(cond.faults())
        # with faults, success means: re-formed after every one (the formed window after it held)
        ok = [r for r in rs if (r.get("reformed") if faulted else r["success"])]
        reform = [r["time_to_reform_s"] for r in rs if r.get("reformed")]
        times = [r["formed_at_s"] for r in ok if r["formed_at_s"] is not None]
        lo, hi = wilson(len(ok), len(rs))
        known_starts = all(r.get("start_apart") is not None for r in rs)
        known = [r["out_of_slot"] for r in rs if r not in ok and r.get("out_of_slot") is not None]
        failed = sorted(seed for seed, r in zip(seeds[group], rs, strict=True) if r not in ok)
        paper = PAPER.get((scen, radius))
        rows.append({
            "scenario": shown, "robots": robots, "radius_m": radius, "variant": variant, "condition": cond.label,
            "runs": len(rs),
            "mean_time_to_reform_s": round(statistics.mean(reform), 1) if reform else None,
            "successes": len(ok), "success_rate": len(ok) / len(rs), "ci95": [round(lo, 3), round(hi, 3)],
            "mean_formed_s": round(statistics.mean(times), 1) if times else None,
            "median_formed_s": round(statistics.median(times), 1) if times else None,
            "mean_contacts": round(statistics.mean(r["contacts"] for r in rs), 2),
            # how uneven the arms end (paper Section 5.2): 0 is a balanced V
            "mean_abs_left_minus_right": round(statistics.mean(abs(r["left"] - r["right"]) for r in rs), 2),
            # runs where some follower started beyond a chain of R-links from the leader, and how many formed
            # (unknown for results files written before runs recorded it)
            "split_starts": sum(1 for r in rs if r["start_apart"]) if known_starts else None,
            "split_starts_ok": sum(1 for r in ok if r["start_apart"]) if known_starts else None,
            # the failed runs' followers out of slot at their end, summed by reason, over the failed runs that
            # recorded it (runs written before results kept it did not)
            "failed_out_of_slot": _summed(known), "failed_out_of_slot_runs": len(known),
            "failed_runs": len(rs) - len(ok),
            "failed_seeds": failed,
            "rerun_first_failed": rerun_command(job_of[group], failed[0]) if failed else None,
            "paper_success_pct": paper[0] if paper else None, "paper_mean_s": paper[1] if paper else None,
            "paper_runs": paper[2] if paper else None,
        })
    return rows


def _summed(counts: list[dict]) -> dict | None:
    return {k: sum(c.get(k, 0) for c in counts) for k in counts[0]} if counts else None


def _why_failed(row: dict) -> str:
    if not row["failed_runs"]:
        return "-"
    if not row["failed_out_of_slot_runs"]:
        return "?"  # its runs came from before results recorded it
    text = format_out_of_slot(row["failed_out_of_slot"]) or "all in slot"
    if row["failed_out_of_slot_runs"] < row["failed_runs"]:
        text += f" ({row['failed_out_of_slot_runs']} of {row['failed_runs']} failed runs)"
    return text


def failed_seeds(rows: list[dict], shown: int = 12) -> str:
    """Below the table: each row's failed seeds, and the command that makes the first again."""
    lines = []
    for r in rows:
        if r["failed_seeds"]:
            seeds = ", ".join(map(str, r["failed_seeds"][:shown])) + (" ..." if len(r["failed_seeds"]) > shown else "")
            lines.append(f"- {r['scenario']} R {r['radius_m']:g} {r['variant']}, {r['condition']}: "
                         f"{r['failed_runs']} failed (seeds {seeds}); the first again"
                         f"{' (a realtime run is never quite the same)' if 'realtime' in r['condition'] else ''}: "
                         f"{r['rerun_first_failed']}")
    return "\n".join(["", "Failed runs:", *lines]) if lines else ""


def markdown(rows: list[dict]) -> str:
    head = ("| scenario | robots | R (m) | variant | faults | runs | success (95 % CI) | mean / median formed (s) "
            "| re-form after the faults (s) | contacts / run | \\|left − right\\| / run | split starts (of them ok) "
            "| failed runs: out of slot at the end | paper: success, mean (runs) |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    lines = [head]
    for r in rows:
        t = "-" if r["mean_formed_s"] is None else f"{r['mean_formed_s']:.1f} / {r['median_formed_s']:.1f}"
        paper = "-" if r["paper_success_pct"] is None else (
            f"{r['paper_success_pct']} %, {r['paper_mean_s'] if r['paper_mean_s'] else '/'} ({r['paper_runs']})")
        rf = "-" if r["mean_time_to_reform_s"] is None else f"{r['mean_time_to_reform_s']:.1f}"
        split = "-" if r["split_starts"] is None else f"{r['split_starts']} ({r['split_starts_ok']})"
        lines.append(f"| {r['scenario']} | {r['robots']} | {r['radius_m']:g} | {r['variant']} | {r['condition']} | "
                     f"{r['runs']} | "
                     f"{r['successes']}/{r['runs']} = {100 * r['success_rate']:.0f} % "
                     f"({100 * r['ci95'][0]:.0f}–{100 * r['ci95'][1]:.0f} %) | {t} | {rf} | {r['mean_contacts']:.2f} | "
                     f"{r['mean_abs_left_minus_right']:.2f} | {split} | {_why_failed(r)} | "
                     f"{paper} |")
    return "\n".join(lines)

"""vform bench transport: in-process vs real processes over Zenoh, measured in one run."""

from __future__ import annotations

import json
import os
import signal
import statistics
import subprocess
import tempfile
import threading
import time
from pathlib import Path

from agent.access import OPEN, Access
from deploy.launcher import EXIT_INTERRUPTED, Swarm, free_port, launch, sim_status
from world.engine import run_inproc
from world.scenario import load_scenario


def pss_mib(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
            if line.startswith("Pss:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def _stop_if_interrupted(code: int) -> None:
    """A run ended by Ctrl-C or SIGTERM (the launcher stops its processes and returns) ends the bench: its stages
    went on, and printed a table with the interrupted run's figures among them."""
    if code == EXIT_INTERRUPTED:
        raise KeyboardInterrupt


def _launch(scenario: str, mode: str, duration: float, runs_dir: str, on_started=None, access: Access = OPEN) -> dict:
    port = free_port()
    run_id = f"bench-{mode}-{scenario}-{port}"
    code, summary = launch(scenario, load_scenario(scenario).robots, 0, mode,
                           f"{'tls' if access.tls_dir else 'tcp'}/127.0.0.1:{port}", run_id, None, duration,
                           record=False, runs_dir=runs_dir, plot=False, on_started=on_started, access=access)
    _stop_if_interrupted(code)
    if "error" in summary:
        log = Path(runs_dir) / run_id / "processes.log"  # in a temporary folder: show its end before it goes
        tail = log.read_text(errors="replace").splitlines()[-15:] if log.exists() else []
        raise RuntimeError(f"bench run of {scenario} ({mode}) ended with no summary: {summary['error']} "
                           f"(exit code {code}); the end of its processes.log:\n" + "\n".join(tail))
    return summary


def _cpu_probe(probe: dict):
    """on_started hook: samples (sim time, robots' CPU s, world's CPU s, robots) every second of a run."""
    def hook(swarm):
        def run():
            status = swarm.run_dir / "status.json"
            while swarm.procs["world"].poll() is None:
                sim_s, _, _ = sim_status(status)
                robots = [_cpu_s(p.pid) for n, p in list(swarm.procs.items()) if n.startswith("robot")]
                world = _cpu_s(swarm.procs["world"].pid)
                if sim_s > 0 and world is not None:
                    sample = (sim_s, sum(c for c in robots if c is not None), world, len(robots))
                    probe.setdefault("first", sample)
                    probe["last"] = sample
                time.sleep(1.0)
        threading.Thread(target=run, daemon=True).start()
    return hook


def _pss_probe(samples: list[float], after_sim_s: float):
    """on_started hook: every robot's PSS, one round, once the run is past after_sim_s simulated seconds. A round
    reads 201 smaps_rollup files, about 68 ms of CPU: taken every 2 s of the realtime run, as it was until the
    twenty-eighth session, it made five times as many commands late (6.2 and 6.9 % against 1.4 and 1.2 %)."""
    def hook(swarm):
        def run():
            status = swarm.run_dir / "status.json"
            while swarm.procs["world"].poll() is None:
                if sim_status(status)[0] >= after_sim_s:
                    got = [pss_mib(p.pid) for n, p in list(swarm.procs.items())
                           if n.startswith("robot") and p.poll() is None]
                    samples[:] = [v for v in got if v is not None]
                    return
                time.sleep(0.5)
        threading.Thread(target=run, daemon=True).start()
    return hook


def transport_floor(robots: int, rounds: int, runs_dir: str) -> dict:
    """deploy/floor.py: lockstep rounds of a router and `robots` echo processes that compute nothing, started
    as a run starts its robots (nice, in the launcher's session); their figures, and the processes left."""
    run_dir = Path(runs_dir) / f"floor-{robots}"
    run_dir.mkdir(parents=True, exist_ok=True)
    out, listen = run_dir / "floor.json", f"tcp/127.0.0.1:{free_port()}"
    swarm = Swarm(run_dir)
    try:  # the echo robots wait for the router to listen, as a run's robots do (their connect timeout)
        world = swarm.spawn("world", ["-m", "deploy.floor", "world", "--robots", str(robots), "--rounds", str(rounds),
                                      "--listen", listen, "--out", str(out)])
        for i in range(robots):
            swarm.spawn_robot(f"robot-{i}", ["-m", "deploy.floor", "robot", "--id", str(i), "--connect", listen])
        world.wait(timeout=120.0 + 5.0 * rounds + 30.0)  # its own waits: for the robots, then per round
    except subprocess.TimeoutExpired:
        pass
    finally:
        swarm.stop_all()
        left = len(swarm.alive())
        swarm.close()
    if not out.exists():
        tail = (run_dir / "processes.log").read_text(errors="replace").splitlines()[-10:]
        raise RuntimeError("the transport floor run gave no figures; the end of its processes.log:\n" + "\n".join(tail))
    return {**json.loads(out.read_text()), "processes_left": left}


def cpu_per_tick(probe: dict, dt_s: float, cores: int) -> dict:
    """CPU ms per tick of each robot process and of the world between the probe's first and last samples,
    and the real-time factor that CPU alone allows in lockstep: the world's share runs alone, the robots'
    spread over the cores."""
    (t0, r0, w0, n), (t1, r1, w1, _) = probe["first"], probe["last"]
    ticks = (t1 - t0) / dt_s
    if ticks <= 0:
        return {}
    robot_ms, world_ms = 1000 * (r1 - r0) / ticks / n, 1000 * (w1 - w0) / ticks
    tick_ms = max(world_ms, (n * robot_ms + world_ms) / cores)
    return {"robot_cpu_ms_per_tick": round(robot_ms, 3), "world_cpu_ms_per_tick": round(world_ms, 2),
            "cpu_bound_realtime_factor": round(1000 * dt_s / tick_ms, 2)}


def _stage(out: dict, name: str, log, fn):
    """Run one bench stage; a failed run is noted under out["failed"] and the bench goes on with the rest."""
    try:
        return fn()
    except RuntimeError as exc:
        out.setdefault("failed", {})[name] = str(exc)
        log(f"    {name} failed: {exc}")
        return None


FLOOR_ROBOTS, FLOOR_ROUNDS = 201, 100


def bench_transport(turn_s: float = 60.0, large_s: float = 10.0, realtime_s: float = 20.0, log=print) -> dict:
    out: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        log(f"[1/5] turn, {turn_s:g} s simulated, in-process ...")
        t0 = time.perf_counter()
        ref, _ = run_inproc(load_scenario("turn"), 0, duration_s=turn_s)
        inproc_wall = time.perf_counter() - t0
        out["turn_inproc_wall_s"] = round(inproc_wall, 2)
        log(f"[2/5] turn, {turn_s:g} s simulated, 31 robot processes over Zenoh, lockstep ...")
        zen = _stage(out, "turn lockstep", log, lambda: _launch("turn", "lockstep", turn_s, tmp))
        if zen:
            out["turn_zenoh_wall_s"] = round(zen["wall_time_s"], 2)
            out["turn_zenoh_over_inproc"] = round(zen["wall_time_s"] / inproc_wall, 2)
            out["turn_identical_final_poses"] = zen["final_poses"] == ref["final_poses"]

        log(f"[3/5] large, {large_s:g} s simulated, 201 robot processes, lockstep, sampling PSS ...")
        probe: dict = {}
        samples: list[float] = []
        cpu, pss = _cpu_probe(probe), _pss_probe(samples, 0.75 * large_s)  # lockstep: a pause costs only time
        lock = _stage(out, "large lockstep", log,
                      lambda: _launch("large", "lockstep", large_s, tmp, on_started=lambda sw: (cpu(sw), pss(sw))))
        if lock:
            out["large_lockstep_realtime_factor"] = round(lock["sim_time_s"] / lock["wall_time_s"], 2)
            if "last" in probe:
                out.update({f"large_lockstep_{k}": v for k, v in
                            cpu_per_tick(probe, lock["dt_s"], os.cpu_count() or 1).items()})
            out["large_robots_up_s"] = lock.get("robots_up_s")
            out["robot_pss_mib_median"] = round(statistics.median(samples), 1) if samples else None
            out["robot_pss_mib_max"] = round(max(samples), 1) if samples else None
            out["robot_pss_samples"] = len(samples)

        log(f"[4/5] large, {realtime_s:g} s, 201 robot processes, realtime at 10 Hz ...")
        rt = _stage(out, "large realtime", log, lambda: _launch("large", "realtime", realtime_s, tmp))
        if rt:
            out["realtime_late_command_fraction"] = rt["late_command_fraction"]
            out["realtime_unanswered_frame_fraction"] = rt.get("unanswered_frame_fraction")
            # below 1x the world itself falls behind (its tick takes longer than dt) and looks for each tick's
            # commands late: the misses above are then counted against a late clock
            out["realtime_clock_factor"] = round(rt["sim_time_s"] / rt["wall_time_s"], 2)
            out["realtime_latency_p50_ms"] = rt["latency_p50_ms"]
            out["realtime_latency_p99_ms"] = rt["latency_p99_ms"]
        log(f"[5/5] the transport alone: a router, {FLOOR_ROBOTS} echo processes, {FLOOR_ROUNDS} lockstep rounds ...")
        floor = _stage(out, "transport floor", log, lambda: transport_floor(FLOOR_ROBOTS, FLOOR_ROUNDS, tmp))
        if floor:
            dt_s = load_scenario("large").params.dt_s
            out["floor_realtime_factor"] = round(floor["rounds_per_s"] * dt_s, 2)
            out["floor_missed_rounds"] = floor["missed_rounds"]
            out["floor_latency_p50_ms"], out["floor_latency_p99_ms"] = floor["latency_p50_ms"], floor["latency_p99_ms"]
        runs = (zen, lock, rt)
        out["processes_left"] = sum(r["processes_left"] for r in (*runs, floor) if r)
        # a robot the world lost mid-run (say its link dropped) makes every later tick cheaper: the figures
        # above mean something only with the whole swarm alive to the end
        out["alive_at_end"] = [f"{r['alive']}/{r['robots']}" if r else "failed" for r in runs]
    return out


def format_bench(b: dict) -> str:
    """The bench as a table; a measure whose run failed reads "failed"."""
    def val(*keys: str, fmt) -> str:
        got = [b.get(k) for k in keys]
        return "failed" if any(v is None for v in got) else fmt(*got)

    rows = [
        ("turn (31 robots): Zenoh lockstep / in-process wall time", val("turn_zenoh_over_inproc", fmt="{:.2f}x".format),
         val("turn_zenoh_wall_s", "turn_inproc_wall_s", "turn_identical_final_poses",
             fmt=lambda z, i, same: f"{z:.1f} s vs {i:.1f} s; identical poses: {same}"), "<= 3x"),
        ("large (201 processes) lockstep real-time factor",
         val("large_lockstep_realtime_factor", fmt="{:.2f}x".format), "simulated / wall seconds", ">= 5x"),
        ("  CPU per tick: each robot process / the world",
         val("large_lockstep_robot_cpu_ms_per_tick", "large_lockstep_world_cpu_ms_per_tick",
             fmt=lambda r, w: f"{r} / {w} ms"),
         val("large_lockstep_cpu_bound_realtime_factor",
             fmt=lambda f: f"that CPU alone allows at most {f}x real time on {os.cpu_count()} cores"), ""),
        ("  the transport alone: 201 echo processes, no controller, no world",
         val("floor_realtime_factor", fmt="{:.2f}x".format),
         val("floor_missed_rounds", fmt="the most lockstep can reach here; {} rounds missed".format), ""),
        ("realtime 10 Hz, 201 processes: commands that miss their tick",
         val("realtime_late_command_fraction", fmt=lambda f: f"{100 * f:.2f} %"),
         val("realtime_unanswered_frame_fraction",
             fmt=lambda f: f"{100 * f:.2f} % of the frames never answered (skipped by robots behind)" if f else ""),
         "<= 1 %"),
        ("realtime 10 Hz: the world's clock, simulated / wall seconds",
         val("realtime_clock_factor", fmt="{:.2f}x".format), "", "1x"),
        ("realtime 10 Hz: sense-to-command latency p50 / p99",
         val("realtime_latency_p50_ms", "realtime_latency_p99_ms", fmt=lambda a, c: f"{a:.1f} / {c:.1f} ms"),
         "", "p99 <= 20 ms"),
        ("  the transport alone: frame-to-command latency p50 / p99",
         val("floor_latency_p50_ms", "floor_latency_p99_ms", fmt=lambda a, c: f"{a:.1f} / {c:.1f} ms"),
         "the least realtime can have here: the echo processes' rounds", ""),
        ("robot process memory (PSS), median / max",
         val("robot_pss_mib_median", "robot_pss_mib_max", fmt=lambda m, x: f"{m} / {x} MiB"),
         val("robot_pss_samples", fmt="{} processes sampled".format), "<= 25 MiB"),
        ("launch to all 201 robots alive", val("large_robots_up_s", fmt="{:.1f} s".format), "", "<= 30 s"),
        ("robots alive at the end: turn / large lockstep / realtime", " / ".join(b.get("alive_at_end", [])),
         "", "all"),
        ("processes left after the runs", str(b["processes_left"]), "", "0"),
    ]
    w = max(len(r[0]) for r in rows)
    lines = [f"{'measure':<{w}}  {'value':>18}  {'target':>12}  notes"]
    lines += [f"{a:<{w}}  {v:>18}  {t:>12}  {n}" for a, v, n, t in rows]
    for stage, why in b.get("failed", {}).items():
        lines.append(f"FAILED: {stage}: {why}")
    return "\n".join(lines)


def _cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of a process so far."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def _logger_run(seconds: float, log, live: str | None) -> dict:
    """One 201-robot realtime run, recorded (and with live, streamed there too): the logger's CPU, memory, file."""
    with tempfile.TemporaryDirectory() as tmp:
        port = free_port()
        probe: dict = {}

        def sample(swarm):
            def run():
                p = swarm.procs["logger"]
                status = swarm.run_dir / "status.json"
                # from the first ticks: the 201 robots take half a minute to start, with the logger idle
                while sim_status(status)[0] < 1.0 and swarm.procs["world"].poll() is None:
                    time.sleep(0.2)
                c0, t0 = _cpu_s(p.pid), time.monotonic()
                time.sleep(seconds / 2)
                c1, t1 = _cpu_s(p.pid), time.monotonic()
                if c0 is not None and c1 is not None:
                    probe["cpu_share_of_one_core"] = round((c1 - c0) / (t1 - t0), 3)
                probe["pss_mib"] = pss_mib(p.pid)
            threading.Thread(target=run, daemon=True).start()

        log(f"large, {seconds:g} s realtime at 10 Hz, 201 robot processes, with the logger"
            f"{' streaming live too' if live else ''} ...")
        code, s = launch("large", 201, 0, "realtime", f"tcp/127.0.0.1:{port}", f"bench-logger-{port}", None,
                         seconds, record=True, runs_dir=tmp, plot=False, on_started=sample, live=live)
        _stop_if_interrupted(code)
        if "error" in s:
            raise RuntimeError(f"bench logger run ended with no summary: {s['error']} (exit code {code})")
        size = (Path(tmp) / f"bench-logger-{port}" / "run.rrd").stat().st_size
        return {
            "logger_cpu_share_of_one_core": probe.get("cpu_share_of_one_core"),
            "logger_pss_mib": round(probe["pss_mib"], 1) if probe.get("pss_mib") else None,
            "rrd_mib_per_sim_minute": round(size / 2**20 / (s["sim_time_s"] / 60.0), 2),
            "rrd_mib": round(size / 2**20, 2), "sim_time_s": s["sim_time_s"],
            "late_command_fraction": s["late_command_fraction"], "processes_left": s["processes_left"],
        }


def bench_logger(seconds: float = 30.0, log=print, live: bool = False) -> dict:
    """The Rerun logger during a 201-robot realtime run: CPU share, memory, recording size; with live, a second run
    streaming to a viewer (a Rerun server on loopback saving what it gets) beside the first, and their ratios."""
    plain = _logger_run(seconds, log, None)
    if not live:
        return plain
    from viz.live import live_url, saving_viewer

    port = free_port()
    with tempfile.TemporaryDirectory() as tmp:
        viewer = saving_viewer(Path(tmp) / "live.rrd", port)
        try:
            streamed = _logger_run(seconds, log, live_url("127.0.0.1", port))
        finally:
            os.killpg(viewer.pid, signal.SIGKILL)
            viewer.wait()
    return side_by_side(plain, streamed, "live", ("logger_cpu_share_of_one_core", "logger_pss_mib"))


def side_by_side(plain: dict, other: dict, label: str, ratios: tuple[str, ...], base: str = "plain") -> dict:
    """Each figure of two runs, the second's marked (label); for the keys in ratios, the second's over the first's
    (base names the first)."""
    out = {}
    for key, value in plain.items():
        out[key], out[f"{key} ({label})"] = value, other.get(key)
        if key in ratios and value and other.get(key):
            out[f"{key}: {label} / {base}"] = round(other[key] / value, 2)
    return out


def _merged(figures: list[dict]) -> dict:
    """Several rounds' figures of one kind of run as one: numbers as their mean (and each), processes left summed,
    the rest joined."""
    if len(figures) == 1:
        return figures[0]
    out: dict = {}
    for key in figures[0]:
        values = [f[key] for f in figures]
        if key == "processes_left":
            out[key] = sum(values)
        elif all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
            out[key], out[f"{key} each"] = round(statistics.mean(values), 4), values
        else:
            out[key] = ", ".join(map(str, values))
    return out


def bench_tls(turn_s: float = 60.0, large_s: float = 10.0, realtime_s: float = 20.0, log=print,
              stages: tuple | None = None, rounds: int = 1, robot_certs: bool = False) -> dict:
    """The same runs over plain TCP and over TLS with certificates both ends check (--tls), in one sitting: turn
    in lockstep, large in lockstep (launch to 201 alive) and large in realtime (or the stages given, as (scenario,
    mode, seconds)). With several rounds, which of the two goes first alternates, so that the order is no cause.
    With robot_certs, TLS with one certificate for all against TLS with the robots' own (vform certs --robots), under
    which the router checks each message against its access control."""
    from deploy.certs import make_certs

    out: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        def certs(name: str, robots=()) -> Access:
            return Access(tls_dir=str(make_certs(str(Path(tmp) / name), [], days=1, robots=robots)["ca.pem"].parent))

        first, second = (certs("tls"), certs("own", range(201))) if robot_certs else (OPEN, certs("tls"))
        said = {first: "TLS" if robot_certs else "plain TCP",
                second: "TLS, robots' own certificates" if robot_certs else "TLS"}
        stages = stages or (("turn", "lockstep", turn_s), ("large", "lockstep", large_s),
                            ("large", "realtime", realtime_s))
        for n, (scenario, mode, seconds) in enumerate(stages, 1):
            runs: dict[Access, list] = {first: [], second: []}  # a round's figures each
            for r in range(rounds):
                for access in ((first, second) if r % 2 == 0 else (second, first)):
                    log(f"[{n}/{len(stages)}] {scenario}, {seconds:g} s, {mode}, round {r + 1}/{rounds}, over "
                        f"{said[access]} ...")
                    s = _launch(scenario, mode, seconds, tmp, access=access)
                    fig = {"wall_s": round(s["wall_time_s"], 2), "robots_up_s": s.get("robots_up_s"),
                           "alive": f"{s['alive']}/{s['robots']}", "processes_left": s["processes_left"]}
                    if mode == "realtime":
                        fig |= {"late_command_fraction": s["late_command_fraction"],
                                "latency_p99_ms": s["latency_p99_ms"]}
                    runs[access].append(fig)
            pair = side_by_side(_merged(runs[first]), _merged(runs[second]), "own" if robot_certs else "tls",
                                ("wall_s", "robots_up_s", "latency_p99_ms", "late_command_fraction"),
                                base="tls" if robot_certs else "plain")
            out |= {f"{scenario} {mode} {k}": v for k, v in pair.items()}
    return out

"""The bench's CPU accounting, on hand-worked samples (the bench itself is a command, not a test)."""

import json
import signal
import subprocess
import sys
import time
from types import SimpleNamespace

import pytest

from deploy.bench import cpu_per_tick


def test_cpu_per_tick_by_hand():
    # 10 simulated seconds = 100 ticks; 200 robots used 40 CPU s (2 ms each a tick), the world 2 s (20 ms);
    # on 2 cores a tick needs (200 * 2 + 20) / 2 = 210 ms of wall time at least: 100 / 210 real time
    got = cpu_per_tick({"first": (1.0, 10.0, 2.0, 200), "last": (11.0, 50.0, 4.0, 200)}, 0.1, 2)
    assert got == {"robot_cpu_ms_per_tick": 2.0, "world_cpu_ms_per_tick": 20.0,
                   "cpu_bound_realtime_factor": pytest.approx(0.48)}


def test_a_busy_world_bounds_the_tick_alone():
    # robots nearly idle: the world's 50 ms a tick, which no other core can share, sets the bound
    got = cpu_per_tick({"first": (0.0, 0.0, 0.0, 10), "last": (10.0, 0.1, 5.0, 10)}, 0.1, 2)
    assert got["world_cpu_ms_per_tick"] == 50.0 and got["cpu_bound_realtime_factor"] == 2.0
    assert cpu_per_tick({"first": (3.0, 0.0, 0.0, 10), "last": (3.0, 0.0, 0.0, 10)}, 0.1, 2) == {}


def test_a_failed_run_costs_only_its_own_rows(monkeypatch):
    """The 201-robot lockstep run fails (its launch is stubbed: the stages around it are under test): the
    bench still reports the turn and realtime runs, marks the lockstep rows failed and says why."""
    from deploy import bench

    def fake_launch(scenario, mode, duration, runs_dir, on_started=None):
        if (scenario, mode) == ("large", "lockstep"):
            raise RuntimeError("bench run of large (lockstep) produced no summary (exit code 3)")
        common = {"processes_left": 0, "alive": 31 if scenario == "turn" else 201,
                  "robots": 31 if scenario == "turn" else 201, "wall_time_s": 4.0}
        if scenario == "turn":
            return {**common, "final_poses": ref["final_poses"]}
        return {**common, "late_command_fraction": 0.25, "latency_p50_ms": 30.0, "latency_p99_ms": 90.0,
                "sim_time_s": 3.0, "unanswered_frame_fraction": 0.1}

    from world.engine import run_inproc
    from world.scenario import load_scenario

    def fake_floor(robots, rounds, runs_dir):
        return {"robots": robots, "rounds": rounds, "rounds_per_s": 12.5, "missed_rounds": 0, "processes_left": 0,
                "latency_p50_ms": 11.0, "latency_p99_ms": 21.5}

    ref, _ = run_inproc(load_scenario("turn"), 0, duration_s=1.0)
    monkeypatch.setattr(bench, "_launch", fake_launch)
    monkeypatch.setattr(bench, "transport_floor", fake_floor)
    b = bench.bench_transport(turn_s=1.0, large_s=1.0, realtime_s=1.0, log=lambda m: None)
    assert b["turn_identical_final_poses"] and b["realtime_latency_p99_ms"] == 90.0
    assert "large_lockstep_realtime_factor" not in b and "exit code 3" in b["failed"]["large lockstep"]
    assert b["alive_at_end"] == ["31/31", "failed", "201/201"] and b["processes_left"] == 0
    text = bench.format_bench(b)
    assert "real-time factor" in text and "FAILED: large lockstep" in text
    assert " failed " in [ln for ln in text.splitlines() if "real-time factor" in ln][0]
    assert "25.00 %" in text and "30.0 / 90.0 ms" in text and "0.75x" in text  # 3 s simulated in 4 s
    assert "10.00 % of the frames never answered" in [ln for ln in text.splitlines() if "miss their tick" in ln][0]
    assert b["floor_realtime_factor"] == 1.25 and "1.25x" in text  # 12.5 rounds a second at dt = 0.1 s
    assert "11.0 / 21.5 ms" in [ln for ln in text.splitlines() if "transport alone: frame-to-command" in ln][0]


def test_the_transport_floor_runs_its_rounds_and_leaves_no_process(tmp_path):
    """A small version of the bench's last stage: a router and 3 echo processes, real ones."""
    from deploy.bench import transport_floor
    from tests.procs import pids_with

    got = transport_floor(3, 20, str(tmp_path))
    assert got["robots"] == 3 and got["rounds"] == 20 and got["missed_rounds"] == 0
    assert got["rounds_per_s"] > 0 and got["processes_left"] == 0
    # a latency per command: 3 x 20 of them, none before its round's frames went out, none after the last round
    assert 0 < got["latency_p50_ms"] <= got["latency_p99_ms"] <= 1000.0 * got["wall_s"]
    assert not pids_with("deploy.floor")  # no echo robot or router outlives it


def test_the_pss_probe_reads_every_robot_once_when_the_run_is_far_enough(tmp_path):
    """One round, taken once the world's status says the run is past its time: reading 201 robots' smaps every
    2 s of the realtime run made five times as many of its commands late."""
    from deploy.bench import _pss_probe

    sleep = [sys.executable, "-c", "import time; time.sleep(60)"]
    procs = {"world": subprocess.Popen(sleep), "robot-1": subprocess.Popen(sleep), "robot-2": subprocess.Popen(sleep)}
    samples: list[float] = []
    try:
        status = tmp_path / "status.json"
        status.write_text(json.dumps({"time_s": 4.9}))
        _pss_probe(samples, 5.0)(SimpleNamespace(run_dir=tmp_path, procs=procs))
        time.sleep(1.5)
        assert samples == []  # not yet
        status.write_text(json.dumps({"time_s": 5.0}))
        deadline = time.monotonic() + 10.0
        while not samples and time.monotonic() < deadline:
            time.sleep(0.1)
        assert len(samples) == 2 and all(1.0 < mib < 100.0 for mib in samples)  # the robots', not the world's
    finally:
        for p in procs.values():
            p.kill()
            p.wait()


@pytest.mark.parametrize("option", ["--turn-seconds", "--large-seconds", "--realtime-seconds"])
def test_a_bench_of_no_seconds_is_refused_before_it_starts_anything(option, capsys):
    """It started the world, which failed before tick 0, and the bench reported the stage failed."""
    from deploy.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["bench", "transport", option, "-1"])
    assert exc.value.code == 2 and f"argument {option}: must be > 0 seconds (got -1)" in capsys.readouterr().err


def test_ctrl_c_ends_the_bench_not_just_its_run(vform, env):
    """SIGINT to the bench while its 31-robot run starts: the launcher stops that run and returns, and the bench
    ends there (it went on to its next stages, and printed a table with the interrupted run's figures), leaving
    no process behind."""
    from tests.procs import pids_with, wait_until

    p = subprocess.Popen([*vform, "bench", "transport", "--turn-seconds", "3", "--large-seconds", "2",
                          "--realtime-seconds", "2"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env=env)
    try:
        err = []
        for line in p.stderr:
            err.append(line)
            if "starting 31 robot processes" in line:
                break
        assert wait_until(lambda: len(pids_with("bench-lockstep-turn")) > 5, 60), "the turn run's robots never came"
        p.send_signal(signal.SIGINT)
        out, rest = p.communicate(timeout=90)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    err = "".join(err) + rest
    assert p.returncode == 130 and "vform: interrupted" in err, err
    assert "[3/5]" not in err and "measure" not in out
    assert wait_until(lambda: not pids_with("bench-lockstep-turn"), 10)


def test_side_by_side_marks_the_second_run_and_divides_only_the_asked_figures():
    from deploy.bench import side_by_side

    got = side_by_side({"wall_s": 2.0, "alive": "7/7", "robots_up_s": None}, {"wall_s": 3.0, "alive": "7/7"}, "tls",
                       ("wall_s", "robots_up_s"))
    assert got == {"wall_s": 2.0, "wall_s (tls)": 3.0, "wall_s: tls / plain": 1.5, "alive": "7/7",
                   "alive (tls)": "7/7", "robots_up_s": None, "robots_up_s (tls)": None}


def test_the_tls_bench_runs_each_stage_over_plain_tcp_and_over_tls_first_one_then_the_other(tmp_path):
    """A small version of vform bench tls: one short lockstep stage, two rounds, each run whole, the first round
    plain first and the second TLS first, the means and their ratio said."""
    from deploy.bench import bench_tls

    said = []
    b = bench_tls(stages=(("obstacles", "lockstep", 2.0),), log=said.append, rounds=2)
    assert [m.split("over ")[1] for m in said] == ["plain TCP ...", "TLS ...", "TLS ...", "plain TCP ..."]
    assert b["obstacles lockstep alive"] == b["obstacles lockstep alive (tls)"] == "7/7, 7/7"
    assert b["obstacles lockstep processes_left"] == b["obstacles lockstep processes_left (tls)"] == 0
    plain, tls = b["obstacles lockstep wall_s each"], b["obstacles lockstep wall_s each (tls)"]
    assert len(plain) == len(tls) == 2 and b["obstacles lockstep wall_s"] == round(sum(plain) / 2, 4)
    assert b["obstacles lockstep wall_s: tls / plain"] == round(b["obstacles lockstep wall_s (tls)"] /
                                                              b["obstacles lockstep wall_s"], 2)


def test_the_tls_bench_with_robot_certs_sets_one_certificate_for_all_against_each_robots_own():
    from deploy.bench import bench_tls

    said = []
    b = bench_tls(stages=(("obstacles", "lockstep", 2.0),), log=said.append, robot_certs=True)
    assert [m.split("over ")[1] for m in said] == ["TLS ...", "TLS, robots' own certificates ..."]
    assert b["obstacles lockstep alive"] == b["obstacles lockstep alive (own)"] == "7/7"
    assert b["obstacles lockstep processes_left"] == b["obstacles lockstep processes_left (own)"] == 0
    assert b["obstacles lockstep wall_s: own / tls"] == round(b["obstacles lockstep wall_s (own)"] /
                                                            b["obstacles lockstep wall_s"], 2)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP], ids=["SIGTERM", "SIGHUP"])
def test_sigterm_or_a_hang_up_between_the_benchs_runs_ends_it_as_ctrl_c_does(vform, env, tmp_path, sig):
    """In its in-process stage, outside any run's handlers: the bench died on the spot, its temporary folder
    left behind."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    p = subprocess.Popen([*vform, "bench", "transport", "--turn-seconds", "600", "--large-seconds", "2",
                          "--realtime-seconds", "2"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env={**env, "TMPDIR": str(tmp)})
    try:
        assert "[1/5] turn" in p.stderr.readline()
        p.send_signal(sig)
        out, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 130 and "vform: interrupted" in err, err
    assert list(tmp.iterdir()) == []

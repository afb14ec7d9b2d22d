"""Every robot its own process over Zenoh: equivalence, clean exits, signals, garbage."""

import json
import os
import random
import select
import signal
import subprocess
import sys
import time

import msgpack
import pytest
import zenoh

from agent.codec import pack_command, pack_observation
from agent.transport import client_config, keys, token_of
from agent.wire import Command
from deploy.kill import handles
from deploy.launcher import EXIT_INTERRUPTED, free_port, sim_status
from deploy.summary import format_summary
from tests.conftest import ROOT
from tests.procs import main_thread_stacks, pid_alive, pids_with, wait_until
from viz.compare import compare
from viz.record import StateFeed
from viz.trajectory_csv import TrajectoryCsv
from world.engine import run_inproc
from world.monitor import tracer
from world.scenario import ScenarioError, load_scenario


def _run(vform, env, tmp_path, *args, timeout=300, scheme="tcp", plot=False):
    port = free_port()
    run_id = f"t{port}"
    cmd = [*vform, "run", *args, "--listen", f"{scheme}/127.0.0.1:{port}", "--run-id", run_id,
           "--runs-dir", str(tmp_path), "--json", *(() if plot else ("--no-plot",))]
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout)
    return out, run_id


def _endpoint(prefix: str) -> tuple[str, str]:
    """(run id, endpoint) on a free loopback port."""
    port = free_port()
    return f"{prefix}{port}", f"tcp/127.0.0.1:{port}"


def _world(env, ep: str, run_id: str, *args: str, **popen) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "world", *args, "--listen", ep, "--run-id", run_id],
                            env=env, text=True, **popen)


def _robots(env, ep: str, run_id: str, n: int, *args: str, stderr=subprocess.PIPE) -> list[subprocess.Popen]:
    return [_robot(env, ep, run_id, i, *args, stderr=stderr) for i in range(n)]


def _robot(env, ep: str, run_id: str, robot_id: int, *args: str, stderr=subprocess.PIPE) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "agent", "--id", str(robot_id), "--connect", ep, "--run-id", run_id,
                             *args], env=env, stderr=stderr, text=True)


def _robot_tokens(z, run_id: str) -> int:
    """How many robot liveliness tokens of this run z can see."""
    k = keys(run_id)
    return sum(token_of(str(r.ok.key_expr), k["root"]) is not None
               for r in z.liveliness().get(k["alive_all"], timeout=2.0) if r.ok)


def _reap(procs) -> None:
    for p in procs:
        if p.poll() is None:
            p.kill()
        p.wait(timeout=10)


def test_lockstep_over_zenoh_equals_inprocess(vform, env, tmp_path):
    out, run_id = _run(vform, env, tmp_path, "obstacles", "--seed", "3", "--duration", "40", "--no-record", "--csv")
    assert out.returncode == 0, out.stderr
    zen = json.loads(out.stdout)
    table = TrajectoryCsv(str(tmp_path / "inproc.csv"))
    ref, _ = run_inproc(load_scenario("obstacles"), 3, duration_s=40.0, on_tick=StateFeed([table.tick]).on_tick)
    table.close()
    assert zen["mode"] == "lockstep" and zen["ended"] == "duration"
    assert zen["final_poses"] == ref["final_poses"]  # exactly, not approximately
    # every robot at every tick, byte for byte (vform run --csv, written by the world)
    assert (tmp_path / run_id / "trajectory.csv").read_bytes() == (tmp_path / "inproc.csv").read_bytes()
    assert not (tmp_path / run_id / "trajectories.png").exists()  # --no-plot (the helper's)
    assert table.rows == 7 * 401
    assert zen["formed_at_s"] == ref["formed_at_s"] and zen["contacts"] == ref["contacts"]
    assert zen["processes_started"] == 8 and zen["processes_left"] == 0
    assert zen["bad_messages"] == {} and zen["missed_ticks"] == 0
    assert not pids_with(run_id)


def test_a_variant_and_settings_reach_the_robot_processes_and_the_trace_is_the_in_process_one(vform, env, tmp_path):
    """The robots take their parameters from the world: a variant and --set (a gain only the robots use, a field
    of view the world's sensing uses too) give the in-process run's poses."""
    settings = ["k_l_per_s=0.5", "fov_deg=200"]
    out, _ = _run(vform, env, tmp_path, "obstacles", "--seed", "3", "--duration", "20", "--no-record",
                  "--variant", "paper", "--trace", "10", *(a for s in settings for a in ("--set", s)))
    assert out.returncode == 0, out.stderr
    zen = json.loads(out.stdout)
    lines = []
    ref, _ = run_inproc(load_scenario("obstacles").with_variant("paper").with_settings(settings), 3, duration_s=20.0,
                        on_tick=tracer(10.0, 0.1, lines.append))
    assert [ln.split()[1] for ln in lines] == ["0.0", "10.0", "20.0"]
    assert [ln for ln in out.stderr.splitlines() if ln.startswith("t ")] == lines, out.stderr
    assert zen["variant"] == "paper fov_deg=200.0 k_l_per_s=0.5" and zen["final_poses"] == ref["final_poses"]
    for other in (load_scenario("obstacles"), load_scenario("obstacles").with_variant("paper"),
                  load_scenario("obstacles").with_variant("paper").with_settings(settings[:1])):
        assert run_inproc(other, 3, duration_s=20.0)[0]["final_poses"] != ref["final_poses"]


def test_run_starts_n_robot_processes_and_leaves_none(vform, env, tmp_path):
    out, run_id = _run(vform, env, tmp_path, "turn", "--seed", "1", "--duration", "3", plot=True)
    assert out.returncode == 0, out.stderr
    s = json.loads(out.stdout)
    assert s["processes_started"] == 31 + 2  # robots, world, logger
    assert s["processes_left"] == 0 and s["alive"] == 31
    assert not pids_with(run_id)
    assert "robots join with" not in out.stderr  # it starts them itself
    run_dir = tmp_path / run_id
    for name in ("summary.json", "run.rrd", "trajectories.png"):
        assert (run_dir / name).stat().st_size > 0


def _start_turn(vform, env, tmp_path, prefix: str, *args: str) -> tuple[subprocess.Popen, str]:
    port = free_port()
    run_id = f"{prefix}{port}"
    p = subprocess.Popen([*vform, "run", "turn", "--listen", f"tcp/127.0.0.1:{port}", "--run-id", run_id,
                          "--runs-dir", str(tmp_path), "--json", "--no-plot", *args], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, env=env)
    return p, run_id


def test_sigint_mid_run_leaves_nothing_behind(vform, env, tmp_path):
    p, run_id = _start_turn(vform, env, tmp_path, "int", "--csv")
    # wait until the swarm is ticking: its world's status file says so (33 processes up was not enough: on a
    # busy machine the robots were still coming alive 3 s later, and an interrupted start has no summary)
    assert wait_until(lambda: sim_status(tmp_path / run_id / "status.json")[0] >= 1.0, 90), "swarm did not start"
    assert len(pids_with(run_id)) >= 33
    p.send_signal(signal.SIGINT)
    stdout, stderr = p.communicate(timeout=60)
    assert p.returncode == 130, stderr
    s = json.loads(stdout)
    assert s["interrupted"] and s["processes_left"] == 0 and s["sim_time_s"] > 0
    assert (tmp_path / run_id / "world-summary.json").exists(), (  # once, on CI it was not
        s, stderr, (tmp_path / run_id / "processes.log").read_text()[-4000:])
    assert wait_until(lambda: not pids_with(run_id), 5)
    # the summary is of the last tick the world served: its recording and CSV end there (the world used to move the
    # swarm on once more before it stopped, and every interrupted run warned that its recording lacked that tick)
    assert s["recording_missing"] == [] and "lacks ticks" not in stderr, stderr
    last = (tmp_path / run_id / "trajectory.csv").read_text().splitlines()[-31:]
    assert {int(r.split(",")[0]) for r in last} == {s["ticks"]}
    assert [[int(c[2]), *map(float, c[4:7])] for c in (r.split(",") for r in last)] == s["final_poses"]


@pytest.mark.parametrize("who", ["robot-2", "logger"])
def test_a_robot_or_logger_dead_before_tick_0_ends_the_run_at_once(vform, env, tmp_path, who):
    """The world waits 60 s for every robot and the logger before tick 0; one whose process had exited kept the
    run waiting that long, saying "waiting for robots: 3/3 alive" for a dead logger, then "missing ids logger"."""
    from tests.test_scenarios import STRAIGHT

    scen = tmp_path / "straight.toml"
    scen.write_text(STRAIGHT)
    run_id = "gone-before-tick-0"  # found by pids_with, so in no other test's command lines (nor tmp_path's name)
    pids = tmp_path / run_id / "pids.json"
    run = subprocess.Popen([*vform, "run", str(scen), "--listen", f"tcp/127.0.0.1:{free_port()}", "--run-id", run_id,
                            "--runs-dir", str(tmp_path), "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           text=True, env=env)
    try:
        # killed as it appears, still importing: long before its token is up, and so before tick 0
        # by its name among the pids: the file's text names its scenario too, here in a folder named for the test
        assert wait_until(lambda: pids.exists() and who in json.loads(pids.read_text())["pids"], 60, step_s=0.005), \
            "it did not start"
        os.kill(json.loads(pids.read_text())["pids"][who], signal.SIGKILL)
        t0 = time.monotonic()
        out, err = run.communicate(timeout=60)
    finally:
        if run.poll() is None:
            run.kill()
            run.communicate()
    who_said = "robot 2" if who == "robot-2" else "the logger"
    assert run.returncode == 4 and time.monotonic() - t0 < 15, err
    assert f"vform: {who_said} was killed by SIGKILL before the run started" in err
    s = json.loads(out)
    assert s["error"] == f"{who_said} was killed by SIGKILL before tick 0" and s["processes_left"] == 0
    assert not pids_with(run_id)


def test_sigint_during_start_up_still_gives_one_json_summary(vform, env, tmp_path):
    p, run_id = _start_turn(vform, env, tmp_path, "up")
    # the world is up and a few of the 31 robots are starting: none has reached tick 0 with all 31 yet
    # (the launcher's own command line names the run too: only its children count)
    assert wait_until(lambda: len(set(pids_with(run_id)) - {p.pid}) >= 4, 60), "the swarm did not start"
    p.send_signal(signal.SIGINT)
    stdout, stderr = p.communicate(timeout=60)
    assert p.returncode == 130, stderr
    s = json.loads(stdout)
    assert s["interrupted"] and s["error"] == "interrupted before tick 0" and s["sim_time_s"] == 0.0
    assert s["processes_left"] == 0 and s["processes_started"] >= 4
    assert "interrupted before tick 0" in stderr
    assert json.loads((tmp_path / run_id / "summary.json").read_text()) == s
    assert wait_until(lambda: not pids_with(run_id), 5)


def test_a_world_that_dies_mid_run_ends_the_run_with_its_sim_time_and_nothing_left(vform, env, tmp_path):
    p, run_id = _start_turn(vform, env, tmp_path, "wk")
    status = tmp_path / run_id / "status.json"
    assert wait_until(lambda: sim_status(status)[0] >= 2.0, 90), "swarm did not start"
    world_pid = json.loads((tmp_path / run_id / "pids.json").read_text())["pids"]["world"]
    os.kill(world_pid, signal.SIGKILL)
    stdout, stderr = p.communicate(timeout=60)
    assert p.returncode == 3, stderr
    s = json.loads(stdout)
    last_s = sim_status(status)[0]  # the world's last word: it rewrites the file every tick
    assert s["sim_time_s"] == last_s >= 2.0 and f"it stopped at t = {last_s:.1f} s" in s["error"]
    assert not s["success"] and not s["interrupted"] and s["processes_left"] == 0
    assert "the world process failed" in stderr
    assert wait_until(lambda: not pids_with(run_id), 5)


def test_a_world_alone_says_how_its_robots_join_and_which_did_not_come(env):
    run_id, ep = _endpoint("alone")
    w = _world(env, ep, run_id, "obstacles", "--wait-robots", "1", stderr=subprocess.PIPE)
    err = w.communicate(timeout=60)[1]
    assert w.returncode == 3, err
    lines = err.splitlines()
    assert lines[0] == f"world: robots join with: vform robots 0-6 -- --connect {ep} --run-id {run_id}", err
    assert lines[-1] == "world: error: robots did not come up within 1 s: missing ids 0, 1, 2, 3, 4, 5, 6", err


def test_robot_without_world_exits_with_a_clear_message(env):
    port = free_port()
    t0 = time.monotonic()
    out = subprocess.run([sys.executable, "-m", "agent", "--id", "0", "--connect", f"tcp/127.0.0.1:{port}",
                          "--wait-world", "1"], capture_output=True, text=True, env=env, timeout=30)
    assert out.returncode == 3
    assert "no world" in out.stderr and f"127.0.0.1:{port}" in out.stderr
    # not the sign-in hint, which sent a user whose world was simply not running looking for a --secret-file
    assert "nothing listens there" in out.stderr and "secret-file" not in out.stderr, out.stderr
    assert time.monotonic() - t0 < 15


def test_a_run_folder_that_cannot_be_made_is_a_clear_error(vform, env, tmp_path):
    (tmp_path / "file").write_text("")
    out = subprocess.run([*vform, "run", "obstacles", "--runs-dir", str(tmp_path / "file"), "--run-id", "r",
                          "--listen", f"tcp/127.0.0.1:{free_port()}"], capture_output=True, text=True, env=env,
                         timeout=60)
    assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
    assert f"cannot make the run folder {tmp_path / 'file' / 'r'}" in out.stderr


def test_a_run_id_still_going_is_refused_and_one_that_ended_is_taken_again(vform, env, tmp_path):
    """A second vform run given the run id of one still going, on another port, wrote its files over the first's
    (pids.json, status.json, summary.json) mid-run: vform kill then signalled the second run's robots."""
    from tests.test_scenarios import STRAIGHT

    scen = tmp_path / "straight.toml"
    scen.write_text(STRAIGHT)

    def run(*args):
        return [*vform, "run", str(scen), "--run-id", "same", "--runs-dir", str(tmp_path), "--no-record",
                "--no-plot", "--listen", f"tcp/127.0.0.1:{free_port()}", *args]

    first = subprocess.Popen(run("--mode", "realtime", "--duration", "30"), stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE, text=True, env=env)
    try:
        assert wait_until(lambda: sim_status(tmp_path / "same" / "status.json")[0] >= 0.5, 60), "it did not start"
        pids = (tmp_path / "same" / "pids.json").read_text()
        out = subprocess.run(run(), capture_output=True, text=True, env=env, timeout=60)
        assert out.returncode == 2, out.stderr
        assert (f"--run-id same: that run is still going in {tmp_path / 'same'} (its launcher is pid {first.pid})"
                in out.stderr), out.stderr
        assert (tmp_path / "same" / "pids.json").read_text() == pids and first.poll() is None
        first.send_signal(signal.SIGINT)
        assert first.wait(timeout=60) == 130, first.stderr.read()
    finally:
        if first.poll() is None:
            first.kill()
        first.communicate()
    out = subprocess.run(run("--duration", "1", "--json"), capture_output=True, text=True, env=env, timeout=60)
    assert out.returncode == 0 and json.loads(out.stdout)["sim_time_s"] == 1.0, out.stderr  # ended: taken again


def test_a_world_that_does_not_end_on_a_stop_is_killed_by_a_second_ctrl_c(vform, env, tmp_path):
    """The launcher passed a Ctrl-C to the world and waited for it without end: a world that did not end (here
    stopped, SIGSTOP) held the run, and every Ctrl-C after the first was passed to it again, to no effect."""
    from tests.test_scenarios import STRAIGHT

    scen = tmp_path / "straight.toml"
    scen.write_text(STRAIGHT)
    p = subprocess.Popen([*vform, "run", str(scen), "--run-id", "held", "--runs-dir", str(tmp_path), "--no-record",
                          "--no-plot", "--json", "--listen", f"tcp/127.0.0.1:{free_port()}", "--duration", "200",
                          "--csv"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    rows = tmp_path / "held" / "trajectory.csv"
    try:
        assert wait_until(lambda: rows.exists() and rows.stat().st_size > 20_000, 60), "it did not start"
        pids = json.loads((tmp_path / "held" / "pids.json").read_text())["pids"]
        os.kill(pids["world"], signal.SIGSTOP)
        p.send_signal(signal.SIGINT)
        time.sleep(2.0)
        assert p.poll() is None  # the first waits for the world's summary
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=10)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    assert p.returncode == 130, err
    assert "vform: stopping: the world writes its summary (Ctrl-C again to stop at once)" in err, err
    s = json.loads(out)
    assert s["interrupted"] and s["processes_left"] == 0, s
    assert s["error"].startswith("the world wrote no summary (it stopped at t = "), s
    assert s["error"].endswith(" s; the world was killed by SIGKILL)"), s  # by the launcher, at the second
    assert not [pid for pid in pids.values() if pid_alive(pid)]
    # its CSV, its writer SIGKILLed, ends wherever its last write did: read up to its last whole tick
    c = compare(str(rows), str(rows))
    assert c["identical"] and c["common_ticks"] >= 20_000 // (3 * 150), c  # rows of up to 150 bytes


def test_a_world_given_a_second_signal_ends_at_once(vform, env, tmp_path):
    """A world told to stop waits up to 5 s for a logger not done (here stopped, SIGSTOP), and a Zenoh close can
    hang: a second SIGTERM or Ctrl-C to the world itself (vform world on a host of its own) did nothing more."""
    p = subprocess.Popen([*vform, "run", "obstacles", "--run-id", "twice", "--runs-dir", str(tmp_path), "--no-plot",
                          "--listen", f"tcp/127.0.0.1:{free_port()}", "--duration", "200"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
    try:
        assert wait_until(lambda: sim_status(tmp_path / "twice" / "status.json")[0] >= 0.5, 60), "it did not start"
        pids = json.loads((tmp_path / "twice" / "pids.json").read_text())["pids"]
        os.kill(pids["logger"], signal.SIGSTOP)
        os.kill(pids["world"], signal.SIGTERM)
        assert wait_until(lambda: (tmp_path / "twice" / "world-summary.json").exists(), 10)
        time.sleep(1.0)
        assert pid_alive(pids["world"])  # waiting for the logger
        os.kill(pids["world"], signal.SIGINT)
        assert wait_until(lambda: not pid_alive(pids["world"]), 2.5)  # not the 4 s left of its wait
        for _ in range(2):  # the launcher at once too, not waiting for the stopped logger (two apart: not merged)
            p.send_signal(signal.SIGINT)
            time.sleep(0.3)
        err = p.communicate(timeout=10)[1]
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    assert "world: a second signal: ended at once, waiting for nothing and closing nothing" in err, err
    assert p.returncode == 130 and not [pid for pid in pids.values() if pid_alive(pid)], err


def _joined_to_a_router(vform, env, *argv: str, stopped: bool = True,
                        cwd=None) -> tuple[subprocess.Popen, subprocess.Popen]:
    """A vform process (argv) connected to a router, and that router then stopped (SIGSTOP, as a host suspended):
    the process's Zenoh close now waits for a reconnection that cannot come. Not stopped, with stopped False. cwd: a
    world alone's runs/ goes there (one ended at once leaves its folder)."""
    at = f"tcp/127.0.0.1:{free_port()}"
    router = subprocess.Popen([*vform, "router", "--listen", at], stderr=subprocess.DEVNULL, env=env)
    proc = subprocess.Popen([*vform, *argv, "--connect", at], stderr=subprocess.PIPE, text=True, env=env, cwd=cwd)
    # connected: its handlers are set once its session is open
    if wait_until(lambda: handles(proc.pid, signal.SIGTERM), 30) and stopped:
        time.sleep(0.5)
        os.kill(router.pid, signal.SIGSTOP)
    return router, proc


# a stopped router is noticed once its lease (LEASE_MS, 2 s) runs out, and only then does a close wait for the
# reconnection: signalled 2 s after the stop, a linked router closed at once in 2 runs of 43
PAST_THE_LEASE_S = 3.5


ASKING_ROBOT = ("agent", "--", "--id", "0", "--run-id", "twice", "--wait-world", "60")  # for a world never there


def _waiting(who: str, tmp_path) -> tuple[str, ...]:
    """A robot, a world or a logger (its --connect to come) that waits where it joins: for a world, or robots,
    that never come."""
    return {"robot": ASKING_ROBOT, "world": ("world", "--", "obstacles", "--run-id", "waiting", "--wait-robots", "60"),
            "logger": ("viz", "--", "--run-id", "waiting", "--save", str(tmp_path / "l.rrd"), "--wait", "60",
                       "--account", str(tmp_path / "l.json"))}[who]


def _linked_router() -> tuple[str, ...]:
    """A vform router of its own, to be linked (--connect) to the one that is stopped."""
    return ("router", "--listen", f"tcp/127.0.0.1:{free_port()}")


def _end(router: subprocess.Popen, proc: subprocess.Popen) -> None:
    os.kill(router.pid, signal.SIGCONT)
    _reap((proc, router))


@pytest.mark.parametrize("who", ["robot 0", "world", "logger", "vform router"])
def test_a_process_told_to_stop_waits_for_its_zenoh_close_at_most_close_wait_s(vform, env, tmp_path, who):
    """With its router stopped 2 s before, a robot's close returned about 10 s after the stop (upstream Zenoh
    issue #2675): it ended 10.0 s after its SIGTERM, and 5.3 s after saying "world gone: exiting" when it was its
    world that had stopped. A world that had joined the router as a client (vform world -- --connect), waiting for
    its robots, ended 9.9 s after its SIGTERM; a logger, its recording and account written, 9.9 s too, and a router
    linked to the stopped one (vform router --connect) as well. Everything each sent is out by then; it ends
    without the close."""
    from agent.transport import CLOSE_WAIT_S

    argv = _linked_router() if who == "vform router" else _waiting(who.split()[0], tmp_path)
    code = 130 if who == "world" else 0  # the world interrupted; the others stopped as they were told
    router, proc = _joined_to_a_router(vform, env, *argv, cwd=tmp_path)
    try:
        assert handles(proc.pid, signal.SIGTERM), "it did not connect"
        time.sleep(PAST_THE_LEASE_S)
        proc.send_signal(signal.SIGTERM)
        t0 = time.monotonic()
        err = proc.communicate(timeout=CLOSE_WAIT_S + 2.5)[1]  # not the 10 s of the close
        took_s = time.monotonic() - t0
    finally:
        _end(router, proc)
    assert proc.returncode == code, err
    assert took_s > CLOSE_WAIT_S - 0.5, err  # it did wait for the close
    unreachable = "a router it links to" if who == "vform router" else "its router"
    assert (f"{who}: its Zenoh close did not return within {CLOSE_WAIT_S:g} s ({unreachable} unreachable): ended "
            "without it") in err, err
    if who == "logger":  # what it had to write, written before the close
        assert (tmp_path / "l.rrd").stat().st_size > 0 and json.loads((tmp_path / "l.json").read_text()) == {
            "ticks": 0, "ranges": [], "live_left": None}


@pytest.mark.parametrize("who", ["robot", "world", "logger"])
def test_a_swarm_process_asked_writes_where_its_threads_are_and_goes_on(vform, env, tmp_path, who):
    """kill -USR2 PID: every thread's stack on stderr, for a process that seems stuck; the process goes on (the
    signal's default ended it)."""
    from agent.startup import STACKS_SIGNAL

    router, proc = _joined_to_a_router(vform, env, *_waiting(who, tmp_path), stopped=False, cwd=tmp_path)
    try:
        proc.send_signal(STACKS_SIGNAL)
        time.sleep(0.5)
        assert proc.poll() is None  # going on
        proc.send_signal(signal.SIGTERM)
        err = proc.communicate(timeout=10)[1]
    finally:
        _end(router, proc)
    assert main_thread_stacks(err), err  # where the main thread was, whichever thread the signal reached


OWN_CODE = {"robot": ROOT / "agent" / "process.py", "world": ROOT / "world" / "process.py",
            "logger": ROOT / "viz" / "logger.py"}


@pytest.mark.parametrize("who", ["robot", "world", "logger"])
def test_a_swarm_process_asked_in_its_zenoh_open_writes_where_it_is_and_goes_on(vform, env, tmp_path, who):
    """One joining a router that is not up waits in its Zenoh open, up to its --wait (60 s for a robot vform run
    starts). Its handler for SIGUSR2 was set only once its session was open, and there the signal's default ended
    it: the one place a process that will not start could not say where it was."""
    from agent.startup import STACKS_SIGNAL

    err = tmp_path / "err.txt"
    with open(err, "w") as f:
        proc = subprocess.Popen([*vform, *_waiting(who, tmp_path), "--connect", f"tcp/127.0.0.1:{free_port()}"],
                                stderr=f, env=env, cwd=tmp_path)

    def in_its_own_code() -> bool:  # asked again until it is past its imports (it says where it is each time)
        if handles(proc.pid, STACKS_SIGNAL):
            proc.send_signal(STACKS_SIGNAL)
            time.sleep(0.1)
        return any(stack[0].startswith(f'  File "{OWN_CODE[who]}"') for stack in main_thread_stacks(err.read_text()))

    try:
        assert wait_until(in_its_own_code, 30, step_s=0.4), err.read_text()
        time.sleep(0.3)
        assert proc.poll() is None, err.read_text()  # going on
        assert not handles(proc.pid, signal.SIGTERM)  # still in its open: its handlers come once it is open
    finally:
        _reap((proc,))


CLOSE_CUT = """
import threading
import agent.transport as t
t.CLOSE_WAIT_S = 0.3
class Session:  # as a client's whose router is unreachable, or one that closes at once
    def close(self):
        {close}
print("the summary")  # held: stdout is a pipe, and PYTHONUNBUFFERED is unset
{end}
print("went on")
"""


@pytest.mark.parametrize("close, end, code, out, said", [
    ("threading.Event().wait()", "t.close_or_end(Session(), 'world', 130)", 130, "the summary\n", "world: its"),
    ("threading.Event().wait()", "try:\n    raise OSError('boom')\nfinally:\n    t.close_or_end(Session(), 'w', 0)",
     1, "the summary\n", "OSError: boom"),  # the traceback it was ending with, and never exit code 0 with it
    ("pass", "t.close_or_end(Session(), 'world', 130)", 0, "the summary\nwent on\n", ""),  # closed: it goes on
], ids=["cut", "cut-raising", "closed"])
def test_close_or_end_ends_with_what_was_held_written(env, close, end, code, out, said):
    """close_or_end ends the process with os._exit, which writes out nothing Python holds: a world's --json
    summary printed to a pipe just before its close would have been lost."""
    env = {k: v for k, v in env.items() if k != "PYTHONUNBUFFERED"}
    run = subprocess.run([sys.executable, "-c", CLOSE_CUT.format(close=close, end=end)], capture_output=True,
                         text=True, env=env, timeout=30)
    assert (run.returncode, run.stdout) == (code, out), run.stderr
    assert said in run.stderr and ("did not return within 0.3 s" in run.stderr) == (code != 0), run.stderr


@pytest.mark.parametrize("who", ["robot 0", "vform router"])
def test_a_process_given_a_second_signal_ends_at_once_inside_its_zenoh_close(vform, env, who):
    """Told to stop, a robot closes its Zenoh session, and with its router stopped (SIGSTOP, as a host suspended)
    2 s before, the close waited about 10 s in native code, where a Python handler does not run: a second signal
    did nothing more (9.9-10.0 s to end, exit code 0). A router linked to that one (vform router --connect) the
    same, and it had no second-signal end at all."""
    argv = ASKING_ROBOT if who == "robot 0" else _linked_router()
    router, proc = _joined_to_a_router(vform, env, *argv)
    try:
        assert handles(proc.pid, signal.SIGTERM), "it did not connect"
        time.sleep(PAST_THE_LEASE_S)
        proc.send_signal(signal.SIGTERM)
        time.sleep(1.0)
        assert proc.poll() is None  # closing
        proc.send_signal(signal.SIGINT)
        err = proc.communicate(timeout=1.5)[1]  # not the rest of CLOSE_WAIT_S
    finally:
        _end(router, proc)
    assert proc.returncode == 130, err
    assert f"{who}: a second signal: ended at once, closing nothing" in err, err


def _stopped_then_ctrl_c(monkeypatch, tmp_path, who: str, run_id: str, record: bool) -> tuple[int, dict]:
    """A 7-robot obstacles run launched from here whose process `who` is stopped (SIGSTOP) at t = 0.5 s, then
    given a Ctrl-C, the launcher's wait for its world cut to 1 s (WORLD_STOP_S), and for a logger that does not
    finish to 1 s (LOGGER_FINISH_S, 15 s: a stopped logger took 14 s of the test): its exit code and summary."""
    import threading

    import deploy.launcher as dl

    monkeypatch.setattr(dl, "WORLD_STOP_S", 1.0)
    monkeypatch.setattr(dl, "LOGGER_FINISH_S", 1.0)

    def stop_then_ctrl_c(swarm):
        def later():
            if wait_until(lambda: sim_status(tmp_path / run_id / "status.json")[0] >= 0.5, 60):
                os.kill(swarm.procs[who].pid, signal.SIGSTOP)
            os.kill(os.getpid(), signal.SIGINT)

        threading.Thread(target=later, daemon=True).start()

    return dl.launch("obstacles", 7, 0, "lockstep", f"tcp/127.0.0.1:{free_port()}", run_id, None, 200.0,
                     record=record, runs_dir=str(tmp_path), on_started=stop_then_ctrl_c)


def test_a_world_that_does_not_end_within_its_time_after_a_stop_is_killed(monkeypatch, tmp_path, capfd):
    """As above, with one Ctrl-C: the launcher waits WORLD_STOP_S for the world, then kills it and says so."""
    t0 = time.monotonic()
    code, summary = _stopped_then_ctrl_c(monkeypatch, tmp_path, "world", "slow", record=False)
    assert code == EXIT_INTERRUPTED and summary["processes_left"] == 0, summary
    assert summary["error"].startswith("the world wrote no summary (it stopped at t = "), summary
    assert summary["error"].endswith(" s; the world was killed by SIGKILL)"), summary
    assert summary["ended"] == "interrupted"  # the launcher's word, the world's summary lost
    assert "vform: the world did not end within 1 s of the stop: killed" in capfd.readouterr().err
    assert time.monotonic() - t0 < 60  # 200 s of sim time: stopped, not run out


def test_a_world_that_does_not_end_after_a_stop_says_where_it_was_before_it_is_killed(monkeypatch, tmp_path,
                                                                                     capfd):
    """CI once had a Ctrl-C'd run whose world wrote no summary, and a suite run of the fortieth session one whose
    world did not end: neither said where the world was. Asked (SIGUSR2) before it is killed, a world writes every
    thread's stack. Here it waits for its logger, stopped (SIGSTOP), and the launcher's wait is cut to 1 s."""
    code, summary = _stopped_then_ctrl_c(monkeypatch, tmp_path, "logger", "stuck", record=True)
    err = capfd.readouterr().err
    assert code == EXIT_INTERRUPTED and summary["processes_left"] == 0, summary
    said = "vform: the world did not end within 1 s of the stop: killed; where it was, its threads' stacks:"
    assert said in err, err
    stacks = err[err.index(said):]
    assert "most recent call first" in stacks and f'File "{ROOT / "world" / "process.py"}"' in stacks, err


def test_a_run_folder_is_held_for_a_whole_launch_and_let_go_whatever_its_children_do(tmp_path):
    """The check by pids.json missed a launch() from Python past its world (its command line names no run) and
    two launches at once (neither had written pids.json yet); a lock held for the launch has neither gap."""
    from deploy.kill import holding_run

    def refused() -> str:
        with pytest.raises(ScenarioError) as exc:
            with holding_run(tmp_path, "r"):
                pass
        return str(exc.value)

    with holding_run(tmp_path, "r"):
        assert refused() == f"--run-id r: that run is still going in {tmp_path}: give another --run-id, or another " \
                            "--runs-dir"  # starting: no pids.json yet
        (tmp_path / "pids.json").write_text(json.dumps({"launcher": os.getpid(), "pids": {}}))
        assert f"still going in {tmp_path} (its launcher is pid {os.getpid()}): give" in refused()
        child = subprocess.Popen(["sleep", "30"])  # as a robot is started, while the folder is held
    try:
        with holding_run(tmp_path, "r"):  # let go, though the child runs on
            assert child.poll() is None
    finally:
        child.kill()
        child.wait()
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "launcher.lock").mkdir()
    with pytest.raises(ScenarioError, match="cannot write .*launcher.lock: Is a directory"):
        with holding_run(tmp_path / "other", "r"):
            pass


def test_a_ctrl_c_while_the_launcher_plots_is_noted_and_the_run_ends_as_its_world_said(monkeypatch, tmp_path):
    """The launcher gave the signal handlers back before it wrote the summary and drew the plot: a Ctrl-C then raised
    KeyboardInterrupt out of them (no plot, no summary on stdout). And one noted after the world had run to its end
    made the exit code 130 while the summary said it was not interrupted."""
    import deploy.launcher as dl

    caller_got = []
    before = signal.signal(signal.SIGINT, lambda signum, frame: caller_got.append(signum))
    real_plot = dl._plot

    def plot_under_ctrl_c(*args):
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.1)  # the handler runs on the main thread between steps: it has run by now
        real_plot(*args)

    monkeypatch.setattr(dl, "_plot", plot_under_ctrl_c)
    try:
        code, summary = dl.launch("obstacles", 7, 0, "lockstep", f"tcp/127.0.0.1:{free_port()}", "plotted", None, 1.0,
                                  record=False, runs_dir=str(tmp_path))
    finally:
        signal.signal(signal.SIGINT, before)
    assert caller_got == []  # the launcher's handler took it
    assert code == 0 and summary["interrupted"] is False and summary["sim_time_s"] == 1.0
    assert (tmp_path / "plotted" / "trajectories.png").stat().st_size > 0
    assert json.loads((tmp_path / "plotted" / "summary.json").read_text()) == summary
    assert [dl.run_code(rc, True) for rc in (0, 130, -15, 3)] == [0, 130, 130, 130]
    assert [dl.run_code(rc, False) for rc in (0, 130, -15, 3)] == [0, 130, 3, 3]


def test_a_ctrl_c_before_the_world_starts_ends_the_world_too(monkeypatch, tmp_path):
    """The launcher's handler passes a signal on to the world; one that came before the world was started (0.28 s
    into vform run, a Ctrl-C to the whole group that the world was too late to get) was passed to nobody, and the
    world waited its whole wait for robots that were never started."""
    import deploy.launcher as dl

    monkeypatch.setattr(dl, "compile_bytecode", lambda: os.kill(os.getpid(), signal.SIGINT))  # just before the world
    started = []
    before = signal.getsignal(signal.SIGINT)
    code, summary = dl.launch("obstacles", 7, 0, "lockstep", f"tcp/127.0.0.1:{free_port()}", "early", None, 1.0,
                              record=False, runs_dir=str(tmp_path), on_started=started.append,
                              extra_world_args=["--wait-robots", "20"])
    assert signal.getsignal(signal.SIGINT) is before
    assert code == dl.EXIT_INTERRUPTED and summary["error"] == "interrupted before tick 0", summary
    assert summary["processes_started"] == 1 and summary["processes_left"] == 0  # the world alone
    assert started[0].procs["world"].returncode == -signal.SIGTERM  # not 3: robots did not come up within 20 s


def test_a_full_disk_ends_the_run_in_a_line_and_its_summary_is_still_given(monkeypatch, tmp_path, capfd):
    """The world's summary written to /dev/full (ENOSPC, as a disk that a long run's recording filled), then the
    launcher's own summary.json: each was a traceback, and the launcher's lost the summary."""
    import errno
    from pathlib import Path

    import deploy.launcher as dl

    write_text = Path.write_text

    def full_for_the_summary(self, *args, **kwargs):
        if self.name == "summary.json":
            raise OSError(errno.ENOSPC, "No space left on device")  # as a failed write: no file name
        return write_text(self, *args, **kwargs)

    monkeypatch.setattr(Path, "write_text", full_for_the_summary)
    code, summary = dl.launch("obstacles", 7, 0, "lockstep", f"tcp/127.0.0.1:{free_port()}", "full", None, 1.0,
                              record=False, runs_dir=str(tmp_path), extra_world_args=["--summary-out", "/dev/full"])
    err = capfd.readouterr().err
    assert "world: error: cannot write /dev/full: No space left on device; the run stops here" in err, err
    assert "Traceback" not in err, err
    assert code == dl.EXIT_WORLD_FAILED and summary["processes_left"] == 0
    said = f"cannot write {tmp_path / 'full' / 'summary.json'}: No space left on device"
    assert summary["error"] == said and f"vform: error: {said}" in err


def test_port_in_use_is_a_clear_error(vform, env, tmp_path):
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        sock.listen()
        port = sock.getsockname()[1]
        out = subprocess.run([*vform, "run", "obstacles", "--listen", f"tcp/127.0.0.1:{port}",
                              "--runs-dir", str(tmp_path)], capture_output=True, text=True, env=env, timeout=30)
    assert out.returncode == 2 and "cannot listen" in out.stderr and str(port) in out.stderr


def _garbage(rng: random.Random) -> bytes:
    choices = [
        lambda: rng.randbytes(rng.randint(0, 40)),
        lambda: msgpack.packb({"tick": 5, "v_mps": 1.0})[: rng.randint(1, 10)],  # truncated
        lambda: msgpack.packb([1, 2, 3]),
        lambda: msgpack.packb({"tick": "x", "v_mps": "fast", "omega_radps": None, "instance": 1}),
        lambda: msgpack.packb({"tick": 3, "v_mps": float("nan"), "omega_radps": float("inf"), "instance": 7}),
        lambda: msgpack.packb({"tick": 10**9, "v_mps": 99.0, "omega_radps": -99.0, "instance": 7}),
        lambda: msgpack.packb({"tick": 0, "sender_id": 999, "heading_rad": 0.0, "role": 9, "instance": 7}),
        lambda: msgpack.packb({"tick": 1, "seen": [[1], [2.0]], "inbox": {}, "rangers_m": "no"}),
        lambda: msgpack.packb({"tick": 1, "time_s": 0.1, "heading_rad": float("nan"), "seen": [[], [], []],
                               "inbox": {}, "rangers_m": []}),
    ]
    return rng.choice(choices)()


def _forged_frame(tick: int):
    """A well-formed sensor frame of 40 members all round (the warm-up's), not from the world."""
    from agent.warmup import _frame

    return _frame(tick, 0, load_scenario("obstacles").params)


def test_fuzz_every_key_while_a_run_goes_on(env, tmp_path):
    """Thousands of malformed messages on every key: the run completes exactly as a clean one,
    and the garbage is counted per kind."""
    run_id, ep = _endpoint("fz")
    summary_path = tmp_path / "summary.json"
    procs = [_world(env, ep, run_id, "obstacles", "--seed", "3", "--duration", "40", "--summary-out", str(summary_path),
                    "--quiet", "--status-out", str(tmp_path / "status.json"), stderr=subprocess.PIPE)]
    procs += _robots(env, ep, run_id, 7, stderr=subprocess.DEVNULL)
    rng = random.Random(1)
    sent = 0
    root = f"vform/{run_id}"
    keys = [f"{root}/agent/{i}/{k}" for i in (*range(7), 999) for k in ("cmd", "bcast", "sense")]
    keys += [f"{root}/agent/x/cmd", f"{root}/world/state", f"{root}/agent/3", f"{root}/world/end",
             f"{root}/world/hold", f"{root}/world/history", f"{root}/logger/done"]
    try:
        with zenoh.open(client_config([ep], timeout_ms=20_000)) as z:
            # garbage while the run goes on (on a busy machine the robots took over 1 s to come up)
            assert wait_until(lambda: sim_status(tmp_path / "status.json")[0] > 0, 90), "the run did not start"
            tok = z.liveliness().declare_token(f"{root}/alive/abc")
            deadline = time.monotonic() + 120
            while procs[0].poll() is None and time.monotonic() < deadline:
                for _ in range(200):
                    z.put(rng.choice(keys), _garbage(rng))
                    sent += 1
                # well-formed sensor frames not from the world: a far-future tick (one froze its robot, every
                # frame of the world after it older), and one addressed to a made-up process
                forged = rng.randrange(7)
                z.put(f"{root}/agent/{forged}/sense", pack_observation(_forged_frame(10**9)))
                z.put(f"{root}/agent/{forged}/sense", pack_observation(_forged_frame(10**9), to=rng.getrandbits(62)))
                sent += 2
                # a second process claiming live robot 2, with well-formed messages
                z.put(f"{root}/agent/2/cmd", msgpack.packb({"tick": 0, "v_mps": 1.0, "omega_radps": 0.0,
                                                           "instance": 12345}))
                sent += 1
            tok.undeclare()
        assert procs[0].wait(timeout=60) == 0, procs[0].stderr.read()
    finally:
        _reap(procs)
    assert sent > 2000
    s = json.loads(summary_path.read_text())
    ref, _ = run_inproc(load_scenario("obstacles"), 3, duration_s=40.0)
    assert s["missed_ticks"] == 0 and s["final_poses"] == ref["final_poses"]  # the garbage changed nothing
    bad = s["bad_messages"]
    for kind in ("malformed_cmd", "malformed_bcast", "unknown_id", "duplicate_id"):
        assert bad.get(kind, 0) > 0, bad
    assert sum(bad.values()) > 1000
    assert not pids_with(run_id)


def test_a_world_stalled_past_the_robots_watchdog_still_runs_the_in_process_run(env, tmp_path):
    """A lockstep world that stalls (here SIGSTOPped; on a loaded machine, starved) while holding a tick's
    answers: the robots' watchdogs stop their wheels, and that stop must not replace the answers it holds.
    (It did: the CI's fuzz run, on a slow machine, ended one tick behind.)"""
    run_id, ep = _endpoint("ws")
    summary_path, status = tmp_path / "summary.json", tmp_path / "status.json"
    world = _world(env, ep, run_id, "obstacles", "--seed", "3", "--duration", "12", "--summary-out", str(summary_path),
                   "--quiet", "--status-out", str(status), stderr=subprocess.PIPE)
    robots = _robots(env, ep, run_id, 7, "--watchdog", "0.2")
    try:
        for stall_at_s in (3.0, 6.0, 9.0):
            assert wait_until(lambda t=stall_at_s: sim_status(status)[0] >= t, 90), "the run did not get there"
            world.send_signal(signal.SIGSTOP)
            time.sleep(0.8)  # past the 0.2 s watchdog, inside the 2 s lease
            world.send_signal(signal.SIGCONT)
        assert world.wait(timeout=90) == 0, world.stderr.read()
        logs = [r.communicate(timeout=30)[1] for r in robots]
    finally:
        _reap((world, *robots))
    assert sum("wheels stopped" in log for log in logs) >= 1, logs  # the case happened
    s = json.loads(summary_path.read_text())
    ref, _ = run_inproc(load_scenario("obstacles"), 3, duration_s=12.0)
    assert s["final_poses"] == ref["final_poses"] and s["missed_ticks"] == 0


def test_a_robot_that_misses_the_tick_timeout_is_held_still_and_the_world_says_so(env, tmp_path):
    run_id, ep = _endpoint("mt")
    summary_path, status = tmp_path / "summary.json", tmp_path / "status.json"
    world = _world(env, ep, run_id, "obstacles", "--duration", "6", "--tick-timeout", "0.4", "--summary-out",
                   str(summary_path), "--status-out", str(status), stderr=subprocess.PIPE)
    robots = _robots(env, ep, run_id, 7, stderr=subprocess.DEVNULL)
    try:
        assert wait_until(lambda: sim_status(status)[0] >= 2.0, 90), "the run did not start"
        robots[4].send_signal(signal.SIGSTOP)
        time.sleep(1.0)  # inside its 2 s lease: alive, but silent
        robots[4].send_signal(signal.SIGCONT)
        _, err = world.communicate(timeout=90)
    finally:
        _reap((world, *robots))
    assert world.returncode == 0, err
    s = json.loads(summary_path.read_text())
    assert s["missed_ticks"] >= 1 and s["alive"] == 7
    assert "sent no command within 0.4 s and are held still" in err, err  # once, naming the first ones


def test_robots_wait_for_a_world_that_waits_longer_than_their_world_timeout(env):
    """The world holds a tick for a robot that is up but silent (here a bare token for robot 6) longer than
    the robots' 5 s world timeout: the world is alive, so they wait and the run goes on without robot 6."""
    run_id, ep = _endpoint("wl")
    k = keys(run_id)
    world = _world(env, ep, run_id, "obstacles", "--duration", "3", "--tick-timeout", "30", "--quiet", "--json",
                   stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    robots = _robots(env, ep, run_id, 6)
    try:
        with zenoh.open(client_config([ep], timeout_ms=20_000)) as z:
            silent = z.liveliness().declare_token(k["alive"].format(id=6, instance=777))
            assert wait_until(lambda: _robot_tokens(z, run_id) >= 6, 90), "the robots did not come up"
            time.sleep(8.0)  # tick 0 goes out once robots 0-5 are up too, and is held past their 5 s world timeout
            silent.undeclare()  # robot 6 is gone: the world stops waiting (a 30 s timeout would be a missed tick)
        out, err = world.communicate(timeout=90)
        logs = [r.communicate(timeout=30)[1] for r in robots]
    finally:
        _reap((world, *robots))
    assert world.returncode == 0, err
    s = json.loads(out)
    assert s["alive"] == 6 and s["sim_time_s"] == 3.0 and s["missed_ticks"] == 0, s
    assert not any("world gone (" in log for log in logs), logs  # only the end of the run: "world gone:"
    assert all(r.returncode == 4 for r in robots), logs  # each left when the world ended the run


def test_a_second_process_declaring_a_live_ids_token_does_not_keep_the_robot_alive_once_killed(vform, env, tmp_path):
    """Zenoh reports a token key gone only when its last token is: a second process declaring robot 3's token
    (and sending for it) hid robot 3's death, and the lockstep world waited for it every tick. The id belongs
    to the process whose token came first, and goes with that token."""
    port = free_port()
    run_id = f"im{port}"
    ep = f"tcp/127.0.0.1:{port}"
    p = subprocess.Popen([*vform, "run", "turn", "--listen", ep, "--run-id", run_id, "--runs-dir", str(tmp_path),
                          "--json", "--no-record", "--no-plot", "--keep-going", "--duration", "25"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        status = tmp_path / run_id / "status.json"
        assert wait_until(lambda: sim_status(status)[0] >= 2.0, 90), "swarm did not start"
        k = keys(run_id)
        with zenoh.open(client_config([ep])) as z:
            tok = z.liveliness().declare_token(k["alive"].format(id=3, instance=12345))
            for tick in range(20):
                z.put(k["cmd"].format(id=3), pack_command(Command(tick, 2.0, 0.0), 12345))
            time.sleep(1.0)
            robot3 = json.loads((tmp_path / run_id / "pids.json").read_text())["pids"]["robot-3"]
            os.kill(robot3, signal.SIGKILL)
            stdout, stderr = p.communicate(timeout=150)
            tok.undeclare()
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    assert p.returncode == 0, stderr
    s = json.loads(stdout)
    texts = [text for _, _, text in s["events"]]
    assert texts.count("robot 3 died (liveliness token gone)") == 1 and "robot 3 rejoined" not in texts
    assert s["alive"] == 30
    assert s["bad_messages"]["duplicate_id"] >= 21  # its token and its commands
    assert s["missed_ticks"] <= 5 and s["processes_left"] == 0
    assert wait_until(lambda: not pids_with(run_id), 5)


def test_a_robot_or_logger_refuses_a_world_of_another_message_layout_or_an_id_it_has_not(env, tmp_path):
    """Another vformation version on one machine of a run (a broadcast field more or less): the robot says so and
    exits 2 at setup, rather than run with every broadcast it sends refused; so does a logger. An id past the run's
    robots: exit 2."""
    from agent.transport import router_config
    from world.process import scenario_reply

    run_id, ep = _endpoint("wv")
    k = keys(run_id)
    good = json.loads(scenario_reply(load_scenario("obstacles"), 0, run_id))
    old = json.dumps({**good, "wire": good["wire"].replace(",route_leg", "")}).encode()
    router = zenoh.open(router_config([ep]))
    robot = logger = None
    try:
        served = router.declare_queryable(k["scenario"], lambda q: q.reply(q.key_expr, old))
        robot = _robots(env, ep, run_id, 1)[0]
        assert robot.wait(timeout=60) == 2
        err = robot.stderr.read()
        assert "the world's messages are laid out otherwise" in err and "run one vformation version" in err, err
        served.undeclare()
        served = router.declare_queryable(k["scenario"], lambda q: q.reply(q.key_expr, json.dumps(good).encode()))
        robot = subprocess.Popen([sys.executable, "-m", "agent", "--id", "7", "--connect", ep, "--run-id", run_id],
                                 env=env, stderr=subprocess.PIPE, text=True)
        assert robot.wait(timeout=60) == 2
        assert "id out of range: this run has robots 0..6" in robot.stderr.read()
        served.undeclare()
        # a logger of another version: its token and done notice would not be the world's (it would be cut short)
        served = router.declare_queryable(k["scenario"], lambda q: q.reply(q.key_expr, old))
        logger = subprocess.Popen([sys.executable, "-m", "viz", "--connect", ep, "--run-id", run_id, "--save",
                                   str(tmp_path / "other.rrd")], env=env, stderr=subprocess.PIPE, text=True)
        assert logger.wait(timeout=60) == 2
        assert "logger: the world's messages are laid out otherwise" in logger.communicate(timeout=10)[1]
        assert not (tmp_path / "other.rrd").exists()  # no empty recording left behind
        served.undeclare()
    finally:
        router.close()
        _reap([p for p in (robot, logger) if p is not None])


def test_a_robot_whose_world_died_right_after_answering_its_setup_leaves(env):
    """A world that answers a robot's setup query and is gone before the robot looks for its liveliness token
    (here a bare router serving world/scenario, with no token, then closed): no token's end and no frame
    will ever come, and the robot still leaves once its router is gone (it waited for ever before)."""
    from agent.transport import router_config
    from world.process import scenario_reply

    run_id, ep = _endpoint("wr")
    k = keys(run_id)
    reply = scenario_reply(load_scenario("obstacles"), 0, run_id)
    router = zenoh.open(router_config([ep]))
    try:
        served = router.declare_queryable(k["scenario"], lambda q: q.reply(q.key_expr, reply))
        robot = _robots(env, ep, run_id, 1, "--world-timeout", "2")[0]
        assert wait_until(lambda: _robot_tokens(router, run_id) == 1, 60), "the robot did not come up"
        served.undeclare()
    finally:
        router.close()
    try:
        assert robot.wait(timeout=30) == 4, robot.stderr.read()
        assert "world gone (no sensor frame for 2 s, no router)" in robot.stderr.read()
    finally:
        _reap([robot])


def test_world_killed_robots_stop_and_exit(env, tmp_path):
    run_id, ep = _endpoint("wd")
    status = tmp_path / "status.json"
    world = _world(env, ep, run_id, "turn", "--quiet", "--status-out", str(status), stderr=subprocess.DEVNULL)
    robots = _robots(env, ep, run_id, 31)
    try:
        assert wait_until(lambda: sim_status(status)[0] >= 2.0, 90), "the run did not start"  # all 31 running
        os.kill(world.pid, signal.SIGKILL)
        world.wait(timeout=10)
        t0 = time.monotonic()
        for r in robots:
            r.wait(timeout=20)
        assert time.monotonic() - t0 < 10  # watchdog 1 s, world timeout 5 s
        assert all(r.returncode == 4 for r in robots), [r.returncode for r in robots]
        assert "world gone" in robots[0].stderr.read()
    finally:
        _reap((world, *robots))


def test_robots_of_a_world_restarted_under_their_run_id_exit_saying_so(env, tmp_path):
    """The world killed and started again at once, same run id and endpoint: the robots reconnect within their
    world timeout, and the new world serves tick 0 on. Robots on ticks past that took every frame for a duplicate,
    never answered, and the new world waited its tick timeout for them each tick; now each exits, saying why."""
    run_id, ep = _endpoint("wr")
    status = tmp_path / "status.json"
    world = _world(env, ep, run_id, "obstacles", "--quiet", "--status-out", str(status), stderr=subprocess.DEVNULL)
    robots = _robots(env, ep, run_id, 7)
    again = None
    try:
        assert wait_until(lambda: sim_status(status)[0] >= 2.0, 90), "the run did not start"
        os.kill(world.pid, signal.SIGKILL)
        world.wait(timeout=10)
        again = _world(env, ep, run_id, "obstacles", "--quiet", "--wait-robots", "20", stderr=subprocess.DEVNULL)
        for r in robots:
            r.wait(timeout=30)
        errs = [r.communicate(timeout=10)[1] for r in robots]
        assert all(r.returncode == 4 for r in robots), [r.returncode for r in robots]
        assert all("the world restarted its clock" in e for e in errs), errs
    finally:
        _reap([p for p in (world, again, *robots) if p is not None])


def test_a_port_held_only_by_the_last_runs_closed_connections_is_free():
    """Right after a run, its connections linger in TIME_WAIT on the router's port: the router can bind
    again (SO_REUSEADDR), so the launcher's check must not refuse it. A live listener is refused."""
    import socket

    from deploy.launcher import check_port_free
    from world.scenario import ScenarioError

    port = free_port()
    srv = socket.socket()
    srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    srv.bind(("127.0.0.1", port))
    srv.listen()
    cli = socket.create_connection(("127.0.0.1", port))
    conn, _ = srv.accept()
    with pytest.raises(ScenarioError, match="cannot listen"):
        check_port_free(f"tcp/127.0.0.1:{port}")
    conn.close()  # the server side closes first: its end of the connection waits in TIME_WAIT
    time.sleep(0.1)
    cli.close()
    srv.close()
    check_port_free(f"tcp/127.0.0.1:{port}")
    for bad in (99999, 0):  # 99999 was an OverflowError's traceback
        with pytest.raises(ScenarioError, match=f"the port must be 1..65535 \\(got {bad}\\)"):
            check_port_free(f"tcp/127.0.0.1:{bad}")
    # a host that is none of this machine's is said to be so, not taken for a port in use
    for host, why in (("nosuchhost.invalid", "no such host"), ("192.0.2.1", "not an address of this machine")):
        with pytest.raises(ScenarioError, match=f"cannot listen on tcp/{host}:{port}: .*\\({why}"):
            check_port_free(f"tcp/{host}:{port}")


def test_a_free_port_is_one_no_outgoing_connection_can_take(monkeypatch):
    """A port bound to 0 is one of the ephemeral range, from which outgoing connections take their local ports: a
    robot of the suite's other worker, connecting, took a test world's port in the moment before it listened
    ("Address already in use"). free_port picks one outside the range, and not one someone listens on."""
    import socket

    import deploy.launcher as dl

    low, high = dl.ephemeral_ports()
    ports = [free_port() for _ in range(50)]
    assert all(20000 <= p < low for p in ports) and len(set(ports)) > 40, ports
    taken = socket.socket()
    taken.bind(("127.0.0.1", ports[0]))
    taken.listen()
    try:
        monkeypatch.setattr(dl.random.SystemRandom, "randrange", lambda self, a, b: ports[0])
        assert not (20000 <= free_port() < low)  # the one taken, every pick: the kernel's choice at last
    finally:
        taken.close()
    monkeypatch.undo()
    monkeypatch.setattr(dl, "ephemeral_ports", lambda: (21000, 60999))  # a range from 21000: above it instead
    assert all(61000 <= free_port() <= 65535 for _ in range(20))


def test_the_launcher_leaves_fresh_bytecode_for_the_processes_it_starts(tmp_path):
    """Robot processes read bytecode and, with PYTHONDONTWRITEBYTECODE, never write it: the launcher writes it
    for the packages they import, and writes it again for a source edited since."""
    import importlib.util
    from pathlib import Path

    import agent.controller
    from deploy.launcher import compile_bytecode

    def compiled_mtime(src: Path) -> int | None:  # the source mtime a .pyc was compiled from (PEP 552 header)
        pyc = Path(importlib.util.cache_from_source(str(src)))
        return int.from_bytes(pyc.read_bytes()[8:12], "little") if pyc.exists() else None

    mod = tmp_path / "pkg" / "mod.py"
    mod.parent.mkdir()
    mod.write_text("X = 1\n")
    os.utime(mod, (1_000_000_000, 1_000_000_000))
    compile_bytecode([str(mod.parent)])
    assert compiled_mtime(mod) == 1_000_000_000
    mod.write_text("X = 2\n")
    os.utime(mod, (1_000_000_100, 1_000_000_100))
    compile_bytecode([str(mod.parent)])
    assert compiled_mtime(mod) == 1_000_000_100
    compile_bytecode()
    src = Path(agent.controller.__file__)
    assert compiled_mtime(src) == int(src.stat().st_mtime)


def test_a_robot_session_receiving_large_frames_starts_no_shared_memory_watchdogs():
    """Zenoh (shared memory on by default) moves payloads over 3 KB (R = 100 m sensor frames are ~10 KB)
    through shared memory, and that starts two watchdog threads in the receiving process, which kept 201 idle
    robots busy for half a core. A fresh process links the world's and a robot's session configs, sends the
    robot 10 KB frames, and lists its threads."""
    port = free_port()
    code = f"""
import os, time, zenoh
from agent.transport import client_config, router_config
world = zenoh.open(router_config(["tcp/127.0.0.1:{port}"]))
robot = zenoh.open(client_config(["tcp/127.0.0.1:{port}"]))
got = []
sub = robot.declare_subscriber("t/sense", lambda s: got.append(1))
pub = world.declare_publisher("t/sense")
deadline = time.monotonic() + 20
while len(got) < 5 and time.monotonic() < deadline:
    pub.put(bytes(10_000))
    time.sleep(0.05)
time.sleep(1.0)  # the watchdogs start a moment after the first frame
print(len(got) >= 5, sorted(open(f"/proc/self/task/{{t}}/comm").read().strip() for t in os.listdir("/proc/self/task")))
robot.close()
world.close()
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    delivered, threads = out.stdout.split(" ", 1)
    assert delivered == "True", out.stdout
    assert "rx-0" in threads  # the listing is of Zenoh's threads
    assert "Watchdog" not in threads, threads


def test_a_robot_waits_for_its_next_frame_until_the_watchdog_falls_due():
    from agent.process import _wait_s

    # before the first frame, and with the wheels already stopped: a fifth of the 5 s world timeout
    assert _wait_s(100.0, None, False, 1.0, 5.0) == 1.0
    assert _wait_s(100.0, 99.0, True, 1.0, 5.0) == 1.0
    # 0.3 s after a frame, watchdog 1 s: just past the 0.7 s left
    assert _wait_s(100.3, 100.0, False, 1.0, 5.0) == pytest.approx(0.701)
    # a long watchdog: the world timeout's fifth paces it; past due: at once (a millisecond)
    assert _wait_s(100.0, 99.0, False, 60.0, 5.0) == 1.0
    assert _wait_s(102.0, 100.0, False, 1.0, 5.0) == 0.001


def test_the_worlds_token_gone_without_its_end_notice_is_a_lost_link():
    from agent.world_link import WorldLink, end_notice, hold_notice

    link = WorldLink()
    link.token(True, 10.0)
    link.token(False, 11.0)  # the link dropped
    assert link.lost_for(13.5) == 2.5 and not link.ended
    link.token(False, 12.0)  # told again: still lost since 11
    assert link.lost_for(13.5) == 2.5
    assert not link.untold_return()  # not back yet
    link.token(True, 14.0)  # Zenoh reconnected
    assert link.lost_for(20.0) == 0.0 and link.drops == 1  # one drop, told twice, and back: said once
    assert link.untold_return() and not link.untold_return()
    link.token(False, 21.0)  # the world's own end: its token can come a moment before its notice
    link.end(end_notice(417))
    assert link.ended and link.last_tick == 417 and link.lost_for(30.0) == 0.0
    link.token(False, 31.0)
    assert link.lost_for(40.0) == 0.0 and link.drops == 1  # neither the token gone at 21 nor after the end a drop
    assert not link.untold_return()
    garbled = WorldLink()
    for junk in (b"\xff", b"{}", b'{"last_tick": "x"}', b"[1]"):
        garbled.end(junk)
        garbled.hold(junk)
    assert not garbled.ended and garbled.last_tick is None and not garbled.holds_after(-1)
    link.hold(hold_notice(41))  # the world holds its clock with tick 41's frames out
    assert link.holds_after(41) and not link.holds_after(42)


def test_a_return_and_the_worlds_end_seen_only_together_still_tell_the_return():
    """A robot let go after a hang past its lease: its link drops, comes back, and the run ends, all before its loop
    looks again. The return is told before the end; the world's own token going just before its end notice is none."""
    from agent.world_link import WorldLink, end_notice

    link = WorldLink()
    link.token(True, 1.0)
    link.token(False, 5.0)  # the link dropped
    link.token(True, 5.01)  # and is back
    link.token(False, 5.4)  # the world ends: its token goes a moment before its notice
    link.end(end_notice(150))
    assert link.ended and link.untold_return() and not link.untold_return()


def test_a_robot_blocked_on_its_next_frame_answers_sigterm_at_once(env):
    """With a 60 s world timeout a waiting robot wakes by itself every 12 s; SIGTERM still ends it at once
    (the handler wakes its frame queue). Here the world waits for the other six robots of obstacles."""
    run_id, ep = _endpoint("ws")
    world = _world(env, ep, run_id, "obstacles", "--quiet", stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    robot = _robots(env, ep, run_id, 1, "--world-timeout", "60")[0]
    try:
        with zenoh.open(client_config([ep], timeout_ms=20_000)) as z:
            assert wait_until(lambda: _robot_tokens(z, run_id) == 1, 60), "the robot did not come up"
        time.sleep(1.0)  # in its wait for a frame
        t0 = time.monotonic()
        robot.send_signal(signal.SIGTERM)
        code = robot.wait(timeout=30)
        took_s = time.monotonic() - t0
    finally:
        _reap([world, robot])
    assert code == 0, robot.stderr.read()
    assert took_s < 6.0, f"{took_s:.1f} s to answer SIGTERM"


def test_a_second_process_for_a_live_id_exits_naming_the_holder_and_one_for_a_free_id_starts(env):
    """A robot id given twice: the second process waits out the lease (the first might be a robot just killed
    while cut off) and exits, naming the token that holds the id. Before, the world left it unanswered and it ran
    to the run's end. Once the first goes, its id can be taken at once; a holder that hangs, once its lease is
    out."""
    from agent.process import id_holder

    run_id, ep = _endpoint("dup")
    # it waits for the six robots never started longer than the test can take on a busy machine (with the default
    # 60 s it once ended first, and the fourth robot 3 heard that instead)
    world = _world(env, ep, run_id, "obstacles", "--quiet", "--wait-robots", "600", stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL)
    first = _robot(env, ep, run_id, 3)
    second = third = fourth = None
    try:
        with zenoh.open(client_config([ep], timeout_ms=20_000)) as z:
            assert wait_until(lambda: _robot_tokens(z, run_id) == 1, 60), "the first robot 3 did not come up"
            t0 = time.monotonic()
            second = _robot(env, ep, run_id, 3)
            code, err = second.wait(timeout=60), second.communicate(timeout=10)[1]
            took_s = time.monotonic() - t0
            assert code == 2 and "robot 3 is running in another process (token alive/3/" in err, err
            assert "waiting up to 4 s for it to go" in err and took_s > 4.0, (took_s, err)
            k = keys(run_id)
            first_holds = id_holder(z, k, 3)
            assert first.poll() is None and _robot_tokens(z, run_id) == 1  # the first runs on
            first.kill()  # SIGKILL: its connection closes, and its token goes with it
            first.wait(timeout=10)
            third = _robot(env, ep, run_id, 3)
            # the third's own token: on a busy machine the router can still show the first's (CI once counted that
            # one, started the fourth while the third was warming up, before its token, and both took the id)
            assert wait_until(lambda: id_holder(z, k, 3) not in (None, first_holds), 60), \
                "robot 3 could not be started again"
            assert third.poll() is None and _robot_tokens(z, run_id) == 1
            # a holder that hangs keeps its token for the 2 s lease (nothing closes its connection): a robot
            # waiting for the id takes it once the token goes
            held_by = id_holder(z, k, 3)
            fourth = _robot(env, ep, run_id, 3)
            assert select.select([fourth.stderr], [], [], 60)[0], \
                f"the fourth robot 3 said nothing ({_robot_tokens(z, run_id)} robot tokens, the third {third.poll()})"
            said = fourth.stderr.readline()
            assert "another process holds this id" in said, said
            third.send_signal(signal.SIGSTOP)
            t0 = time.monotonic()
            assert wait_until(lambda: id_holder(z, k, 3) not in (None, held_by), 10), "the fourth did not take it"
            took_s = time.monotonic() - t0
            assert fourth.poll() is None and took_s < 4.0, took_s  # the lease ran out (1.9-2.1 s here) in its wait
    finally:
        _reap([p for p in (world, first, second, third, fourth) if p is not None])
    assert "another process holds this id" not in third.communicate(timeout=10)[1]


def test_a_robot_replaced_while_it_was_hung_exits_once_let_go_and_its_successor_runs_on(env, tmp_path):
    """Realtime. Robot 3 hung past its lease is dead to the world; a new robot 3 started meanwhile takes the id.
    The first, let go, reconnects, but the world sends id 3's frames to its successor: it exits saying so (before,
    it ran unanswered to the end), and the run ends with the successor in the swarm."""
    run_id, ep = _endpoint("rp")
    summary_path, status = tmp_path / "summary.json", tmp_path / "status.json"
    world = _world(env, ep, run_id, "obstacles", "--mode", "realtime", "--duration", "16", "--summary-out",
                   str(summary_path), "--quiet", "--status-out", str(status), stderr=subprocess.PIPE)
    robots = _robots(env, ep, run_id, 7)
    successor = None
    try:
        with zenoh.open(client_config([ep], timeout_ms=20_000)) as z:
            assert wait_until(lambda: sim_status(status)[0] >= 2.0, 90), "the run did not start"
            robots[3].send_signal(signal.SIGSTOP)
            assert wait_until(lambda: _robot_tokens(z, run_id) == 6, 10), "the hung robot's lease did not run out"
            successor = _robot(env, ep, run_id, 3, "--rejoin")
            assert wait_until(lambda: _robot_tokens(z, run_id) == 7, 30), "the successor did not come up"
            robots[3].send_signal(signal.SIGCONT)
            code, err = robots[3].wait(timeout=30), robots[3].communicate(timeout=10)[1]
            assert code == 2 and "the world sends this id's frames to another process" in err, (code, err)
            assert successor.poll() is None
        assert world.wait(timeout=60) == 0, world.stderr.read()
    finally:
        _reap([world, *robots, *([successor] if successor else [])])
    s = json.loads(summary_path.read_text())
    assert [d["kind"] for d in s["disturbances"]] == ["died", "rejoined"] and s["alive"] == 7, s["disturbances"]
    assert s["bad_messages"].get("duplicate_id", 0) >= 1, s["bad_messages"]  # the first one's token, back


def _policies(pid: int) -> set[int]:
    return {os.sched_getscheduler(int(tid)) for tid in os.listdir(f"/proc/{pid}/task")}


def test_robots_run_below_the_world_in_the_launchers_session(tmp_path):
    """Robots at nice 10 (and in realtime SCHED_IDLE once the run is under way, every thread: the world's clock
    held 10 Hz only so; a robot respawned later once its session is up, for started idle beside a busy core it would
    never come up), each in a process group of its own (Ctrl-C at a terminal reaches the launcher alone) but
    in the launcher's session: a session of its own is an autogroup of its own, where nice does nothing against
    the world."""
    from deploy.launcher import Swarm
    from tests.procs import wait_until

    sleeper = ["-c", "import threading, time; threading.Thread(target=time.sleep, args=(60,)).start(); "
               "time.sleep(60)"]
    for idle in (False, True):
        swarm = Swarm(tmp_path, robots_idle=idle)
        try:
            world, robot = swarm.spawn("world", sleeper), swarm.spawn_robot("robot-0", sleeper)
            assert wait_until(lambda pid=robot.pid: len(os.listdir(f"/proc/{pid}/task")) == 2, 10)  # its thread is up
            assert os.getpriority(os.PRIO_PROCESS, world.pid) == 0
            assert _policies(robot.pid) == {os.SCHED_OTHER}  # starting up: a robot idle from the start never did
            if idle:  # under way: idle, every thread; a robot started from now on (a respawn) once it is up
                swarm.idle_robots()
                # as a robot: its second thread only once its imports are done (1 s here)
                later = swarm.spawn_robot("robot-1", ["-c", "import time; time.sleep(1); " + sleeper[1]])
                swarm.idle_started()  # starting up: as the first ones did
                assert _policies(robot.pid) == {os.SCHED_IDLE} and _policies(later.pid) == {os.SCHED_OTHER}
                assert wait_until(lambda pid=later.pid: len(os.listdir(f"/proc/{pid}/task")) == 2, 10)
                swarm.idle_started()
                assert _policies(later.pid) == {os.SCHED_IDLE} and not swarm.to_idle
                assert _policies(world.pid) == {os.SCHED_OTHER}
                swarm.unidle_robots()  # the run's end (root here: allowed)
                assert _policies(robot.pid) == _policies(later.pid) == {os.SCHED_OTHER}
            assert os.getpriority(os.PRIO_PROCESS, robot.pid) == 10
            for p in (world, robot):
                assert os.getpgid(p.pid) == p.pid and os.getsid(p.pid) == os.getsid(0)
        finally:
            swarm.stop_all()
            swarm.close()


def test_a_realtime_run_starts_and_runs_beside_processes_that_keep_every_core_busy(vform, env, tmp_path):
    """Robots started SCHED_IDLE got no CPU at all beside a busy process of normal priority per core (a sweep,
    say): none came up, and the world gave up on them after 60 s. They start at nice 10 and go idle, every
    thread, once the run is under way, and back to normal at its end."""
    from tests.test_scenarios import STRAIGHT

    scen = tmp_path / "straight.toml"
    scen.write_text(STRAIGHT)
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(os.cpu_count() or 2)]
    port = free_port()
    run_dir = tmp_path / "busy"
    run = subprocess.Popen([*vform, "run", str(scen), "--mode", "realtime", "--duration", "4", "--no-record",
                            "--listen", f"tcp/127.0.0.1:{port}", "--run-id", "busy", "--runs-dir", str(tmp_path),
                            "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        assert wait_until(lambda: sim_status(run_dir / "status.json")[0] >= 1.0, 50), "the run did not start"
        pids = json.loads((run_dir / "pids.json").read_text())["pids"]
        robots = [pid for name, pid in pids.items() if name.startswith("robot-")]
        assert len(robots) == 3 and all(_policies(pid) == {os.SCHED_IDLE} for pid in robots)
        assert _policies(pids["world"]) == {os.SCHED_OTHER}
        out, err = run.communicate(timeout=60)
    finally:
        for h in hogs:
            h.kill()
            h.wait()
        if run.poll() is None:
            run.kill()
            run.communicate()
    assert run.returncode == 0, err
    s = json.loads(out)
    assert s["ticks"] == 40 and s["alive"] == 3 and s["processes_left"] == 0
    # at the end too: put back to the normal policy, they end on their own (they got no CPU to end by, and were
    # SIGKILLed 5 s on)
    assert s["robot_exit_codes"] == {}, s["robot_exit_codes"]


@pytest.mark.parametrize("how", ["python -m agent", "vform agent"])
def test_a_robot_process_imports_neither_world_viz_nor_rerun(env, vform, how):
    """Python lists every import on stderr under PYTHONPROFILEIMPORTTIME; a robot with no world to reach has
    made them all by the time it gives up. `vform agent` imported world/ through the command line's module."""
    start = [sys.executable, "-m", "agent"] if how == "python -m agent" else [*vform, "agent", "--"]
    out = subprocess.run([*start, "--id", "0", "--connect", f"tcp/127.0.0.1:{free_port()}", "--wait-world", "1"],
                         env={**env, "PYTHONPROFILEIMPORTTIME": "1"}, capture_output=True, text=True, timeout=60)
    mods = [ln.rsplit("|", 1)[1].strip() for ln in out.stderr.splitlines() if ln.startswith("import time:")]
    assert "agent.process" in mods and "zenoh" in mods, out.stderr[-2000:]
    assert not [m for m in mods if m.split(".")[0] in ("world", "viz", "rerun", "matplotlib")]
    assert out.returncode == 3 and "no world reachable" in out.stderr
    assert ".rs:" not in out.stderr  # Zenoh's words, not the Rust source line it names


def test_a_world_that_cannot_listen_says_why_in_zenohs_words(env):
    """A port out of range is refused before Zenoh (Access.check_endpoints); a host that is not there, by Zenoh."""
    out = subprocess.run([sys.executable, "-m", "world", "obstacles", "--listen", "tcp/nonexistent.invalid:7447"],
                         capture_output=True, text=True, env=env, timeout=60)
    assert out.returncode == 2, out.stderr
    # Zenoh's words, then the resolver's: "Name or service not known", or with no DNS server "Temporary failure..."
    assert ("world: error: cannot listen on tcp/nonexistent.invalid:7447: failed to lookup address information: "
            in out.stderr.strip().splitlines()[-1])


@pytest.mark.parametrize("how", ["python -m agent", "vform agent"])
def test_a_robot_process_runs_one_zenoh_worker_and_no_blas_worker(env, vform, how):
    """numpy's OpenBLAS starts a worker thread per extra core as it loads (a third of a robot's start-up CPU);
    a robot keeps it to the main thread. Zenoh's runtimes are handed over to one (app-0: rx, tx, acc and net
    threads are not started). Threads of a robot waiting for a world that is not there: Zenoh's have names of
    their own, OpenBLAS's has the main thread's."""
    env = {k: v for k, v in env.items() if k not in ("OPENBLAS_NUM_THREADS", "ZENOH_RUNTIME")}
    start = [sys.executable, "-m", "agent"] if how == "python -m agent" else [*vform, "agent", "--"]
    robot = subprocess.Popen([*start, "--id", "0", "--connect", f"tcp/127.0.0.1:{free_port()}", "--wait-world",
                              "20"], env=env, stderr=subprocess.DEVNULL)
    try:
        def names():
            try:
                return [open(f"/proc/{robot.pid}/task/{t}/comm").read().strip()
                        for t in os.listdir(f"/proc/{robot.pid}/task")]
            except OSError:
                return []
        assert wait_until(lambda: "app-0" in names(), 15), "its Zenoh session never started"
        time.sleep(1.0)  # it keeps trying to connect: any other runtime would have started by now
        main = open(f"/proc/{robot.pid}/comm").read().strip()  # 'python', or 'vform'
        assert names().count(main) == 1, names()
        assert not [t for t in names() if t.split("-")[0] in ("rx", "tx", "acc", "net")], names()
    finally:
        _reap([robot])


def test_a_stop_while_the_swarm_moves_on_still_ends_on_a_served_tick(monkeypatch):
    """A SIGTERM landing between a tick's end and the next one's start (during advance) ended the loop at its top:
    the summary was of a tick never served, and the run's recording lacked it (test_sigint_mid_run... now and then)."""
    import world.process as wp

    world = wp.World(load_scenario("obstacles"), 0, "stoprace", [f"tcp/127.0.0.1:{free_port()}"], "realtime", 1.0,
                     quiet=True)
    moved = []

    def advance_then_stop(*args):
        moved.append(1)
        if len(moved) == 2:
            world.stop.set()  # as the SIGTERM handler does
        return real_advance(*args)

    real_advance = wp.advance
    monkeypatch.setattr(wp, "advance", advance_then_stop)
    try:
        world.open()
        summary = world.run(None)
    finally:
        world.close()
    assert summary["interrupted"] and summary["ticks"] == world.last_tick == 2, (summary["ticks"], world.last_tick)
    assert world.history[-1][0] == 2 and msgpack.unpackb(world.history[-1][1])["tick"] == 2
    # no robot answered: no latency (it was NaN, which json.dumps writes but no strict reader takes)
    assert summary["latency_p50_ms"] is None and summary["latency_p99_ms"] is None
    assert "no command came" in format_summary(summary)


def test_a_realtime_world_is_not_woken_by_each_robot_message():
    """Realtime takes the answers at the deadline: the messages arriving meanwhile must not wake the world's thread
    (each did, 402 times a tick with 201 robots, taking the GIL from the Zenoh thread stamping their arrival)."""
    import threading
    from types import SimpleNamespace

    import numpy as np

    import world.process as wp

    class CountingEvent(threading.Event):
        sets = 0

        def set(self):
            self.sets += 1
            super().set()

    world = wp.World(load_scenario("obstacles"), 0, "nowake", [f"tcp/127.0.0.1:{free_port()}"], "realtime", 1.0,
                     quiet=True)
    try:
        world.wake = CountingEvent()
        on_cmd = world._on_msg("cmd")
        sample = SimpleNamespace(key_expr="vform/nowake/agent/3/cmd", payload=SimpleNamespace(to_bytes=lambda: b"x"))
        now = time.perf_counter()
        collect = threading.Thread(target=world._collect_realtime, args=(0, np.ones(7, bool), now + 0.3))
        collect.start()
        time.sleep(0.05)
        for _ in range(50):
            on_cmd(sample)
        collect.join()
        assert world.wake.sets == 0 and world.wake_at == 1
        assert world.inbox.bad  # taken at the deadline all the same (and counted: they are garbage)
        on_cmd(sample)  # between ticks, and in lockstep, a message wakes it as before
        assert world.wake.sets == 1
    finally:
        world.close()


def test_a_world_with_a_secret_file_takes_only_processes_that_sign_in(env, tmp_path):
    """--secret-file: Zenoh's user:password sign-in. The world's router refuses a client without a line of its file
    or with another password; a robot so refused says what may be wrong; the robots signing in run as usual."""
    import secrets

    from agent.access import Access
    from tests.test_scenarios import STRAIGHT

    secret, wrong = tmp_path / "secret", tmp_path / "wrong"
    password = secrets.token_urlsafe(16)
    secret.write_text(f"swarm:{password}\n")
    secret.chmod(0o600)
    wrong.write_text(f"swarm:{password}x\n")
    scen = tmp_path / "straight.toml"
    scen.write_text(STRAIGHT)
    run_id, ep = _endpoint("sec")
    summary = tmp_path / "summary.json"
    world = _world(env, ep, run_id, str(scen), "--secret-file", str(secret), "--summary-out", str(summary),
                   "--wait-robots", "60", stderr=subprocess.PIPE)
    robots = []
    try:
        with zenoh.open(client_config([ep], timeout_ms=20_000, access=Access(str(secret)))) as z:  # the router is up
            assert _robot_tokens(z, run_id) == 0
        for stranger in (None, str(wrong)):
            with pytest.raises(zenoh.ZError):
                zenoh.open(client_config([ep], timeout_ms=1500, access=Access(stranger)))
        out = subprocess.run([sys.executable, "-m", "agent", "--id", "1", "--connect", ep, "--run-id", run_id,
                              "--wait-world", "1.5"], capture_output=True, text=True, env=env, timeout=30)
        assert out.returncode == 3 and "started with a --secret-file?" in out.stderr, out.stderr
        assert "nothing listens" not in out.stderr  # the router is there: it just takes no stranger
        robots = _robots(env, ep, run_id, 3, "--secret-file", str(secret))
        assert world.wait(timeout=120) == 0
        assert all(r.wait(timeout=30) in (0, 4) for r in robots)
    finally:
        _reap((world, *robots))
    s = json.loads(summary.read_text())
    assert s["success"] and s["alive"] == 3 and not s["bad_messages"]
    assert "can be read by others" not in world.stderr.read()


def test_vform_run_hands_its_secret_file_and_tls_folder_to_every_process(vform, env, tmp_path):
    """The launcher hands --secret-file and --tls to the world, the logger and each robot: the run and its recording
    are whole (the router would refuse any of them without either). Robots 0 and 1 and the logger have certificates
    of their own (vform certs --robots --logger), robot 0 and the logger sign-in lines of their own too, and the
    router's access control lets each do its part; robot 2 shows the world's certificate and signs in as the world."""
    from deploy.certs import make_certs
    from tests.test_scenarios import STRAIGHT

    secret = tmp_path / "secret"
    secret.write_text("swarm:correct-horse\nrobot-0:battery-staple\nlogger:tr0ub4dor\n")
    secret.chmod(0o644)
    make_certs(str(tmp_path / "tls"), [], days=1, robots=[0, 1], logger=True)
    scen = tmp_path / "straight.toml"
    scen.write_text(STRAIGHT)
    out, run_id = _run(vform, env, tmp_path, str(scen), "--secret-file", str(secret), "--tls", str(tmp_path / "tls"),
                       scheme="tls")
    assert out.returncode == 0, out.stderr
    assert "world: robots 0-1 and a logger have identities of their own" in out.stderr
    s = json.loads(out.stdout)
    assert s["success"] and s["recorded_ticks"] == s["ticks"] + 1 and s["processes_left"] == 0
    assert f"{secret} can be read by others than its owner" in out.stderr  # 0644: said once, by the world
    assert out.stderr.count("can be read by others") == 1  # key.pem is the owner's only


def test_vform_run_refuses_a_secret_file_without_a_sign_in_for_each_robot_before_starting_any(vform, env, tmp_path):
    from tests.test_scenarios import STRAIGHT

    secret = tmp_path / "secret"
    secret.write_text("robot-0:p0\nrobot-2:p2\n")  # robot 1 has no line of its own, and there is none of the world's
    scen = tmp_path / "straight.toml"
    scen.write_text(STRAIGHT)
    out = subprocess.run([*vform, "run", str(scen), "--secret-file", str(secret), "--runs-dir", str(tmp_path / "runs"),
                          "--listen", f"tcp/127.0.0.1:{free_port()}"], capture_output=True, text=True, env=env,
                         timeout=60)
    assert out.returncode == 2 and f"{secret}: no robot-1 line and no line of the world's" in out.stderr, out.stderr
    assert not (tmp_path / "runs").exists()


def test_a_world_over_tls_takes_only_processes_with_a_certificate_of_its_authority(env, tmp_path):
    """--tls DIR: every link is TLS and both ends show a certificate of the folder's authority. Refused: a plain TCP
    client, a client with another authority's folder, and one reaching the router by a name its certificate does not
    give; a robot so refused says what may be wrong; the robots with the folder run as usual."""
    from agent.access import Access
    from deploy.certs import make_certs
    from tests.test_scenarios import STRAIGHT

    ours, theirs = str(tmp_path / "ours"), str(tmp_path / "theirs")
    make_certs(ours, [], days=1)
    make_certs(theirs, [], days=1)
    scen = tmp_path / "straight.toml"
    scen.write_text(STRAIGHT)
    port = free_port()
    run_id, ep = f"tls{port}", f"tls/127.0.0.1:{port}"
    unnamed = f"tls/127.0.0.2:{port}"  # loopback too, but not among the names the certificate gives
    summary = tmp_path / "summary.json"
    world = _world(env, ep, run_id, str(scen), "--tls", ours, "--listen", unnamed, "--summary-out", str(summary),
                   "--wait-robots", "60")
    robots = []
    try:
        with zenoh.open(client_config([ep], timeout_ms=20_000, access=Access(tls_dir=ours))) as z:  # the router is up
            assert _robot_tokens(z, run_id) == 0
        for endpoint, access in ((f"tcp/127.0.0.1:{port}", Access()), (ep, Access(tls_dir=theirs)),
                                 (unnamed, Access(tls_dir=ours))):
            with pytest.raises(zenoh.ZError):
                zenoh.open(client_config([endpoint], timeout_ms=1500, access=access))
        out = subprocess.run([sys.executable, "-m", "agent", "--id", "1", "--connect", ep, "--run-id", run_id,
                              "--wait-world", "1.5", "--tls", theirs], capture_output=True, text=True, env=env,
                             timeout=30)
        assert out.returncode == 3 and "from the same vform certs" in out.stderr, out.stderr
        robots = _robots(env, ep, run_id, 3, "--tls", ours)
        assert world.wait(timeout=120) == 0
        assert all(r.wait(timeout=30) in (0, 4) for r in robots)
    finally:
        _reap((world, *robots))
    s = json.loads(summary.read_text())
    assert s["success"] and s["alive"] == 3 and not s["bad_messages"]


@pytest.mark.parametrize("how", ["tls", "tls-grown", "secret"])
def test_a_robots_or_loggers_own_identity_lets_it_do_only_its_part(tmp_path, how):
    """Identities of their own: certificates (vform certs --robots --logger, a router with identities.json in its
    folder) or sign-in lines named robot-N and logger (a router's --secret-file, over plain TCP). Robot 3's reaches
    robot 3's keys and the world's word to all, and nothing else: not robot 4's commands, frames or token, not the
    world's state or its end as a publisher, not the kept history. The logger's hears the world's state and end,
    asks for the history and says it is done, and neither steers nor hears a robot. A certificate of the authority
    that identities.json does not name is refused everything; the world's own is let at everything. tls-grown: robot
    3's certificate was made again (as for one stolen), a logger's by name (observer) added later, and the world's
    again naming one host more (vform certs --add): robot 3's old certificate is refused everything."""
    import json as json_

    from agent.access import Access
    from agent.transport import router_config
    from deploy.certs import add_certs, make_certs

    port = free_port()
    if how.startswith("tls"):
        tls = tmp_path / "tls"
        if how == "tls":
            make_certs(str(tls), [], days=1, robots=[3, 4, 5], logger=True)
        else:
            import shutil

            make_certs(str(tls), [], days=1, robots=[3, 4, 5], authority_key=str(tmp_path / "ca.key"))
            shutil.copytree(tls / "robot-3", tmp_path / "stolen" / "robot-3")
            add_certs(str(tls), str(tmp_path / "ca.key"), days=1, hosts=["world.lab"], robots=[3], force=True,
                      loggers=["observer"])
        names = json_.loads((tls / "identities.json").read_text())
        del names["robots"]["5"]  # as if robot 5's certificate were not the world's to know
        (tls / "identities.json").write_text(json_.dumps(names))
        ep, world = f"tls/127.0.0.1:{port}", Access(tls_dir=str(tls))
    else:
        secret = tmp_path / "secret"
        secret.write_text("robot-3:p3\nswarm:pw\nrobot-4:p4\nlogger:pl\n")
        ep, world = f"tcp/127.0.0.1:{port}", Access(secret_file=str(secret))
    k = keys("r1")
    heard: dict[str, list[str]] = {"router": [], "trusted": [], "3": [], "5": [], "logger": [], "stolen": []}

    def note(who):  # what came from elsewhere: a session hears its own puts without the router
        return lambda sample: heard[who].append(str(sample.key_expr)) if sample.payload.to_bytes() != who.encode() \
            else None

    router = zenoh.open(router_config([ep], access=world))
    sessions = []
    try:
        for key in (k["cmd_all"], k["state"], k["end"], k["logger_done"]):
            router.declare_subscriber(key, note("router"))
        router.declare_queryable(k["scenario"], lambda q: q.reply(k["scenario"], b"{}"))
        router.declare_queryable(k["history"], lambda q: q.reply(k["history"], b"{}"))
        # robot 5 only with certificates: a sign-in line robot-5 would be robot 5's identity
        parts = (world, world.for_robot(3), world.for_robot(5) if how != "secret" else None,
                 world.for_logger("observer" if how == "tls-grown" else ""))
        trusted, three, five, logger = (a and zenoh.open(client_config([ep], access=a)) for a in parts)
        sessions = [z for z in (trusted, three, five, logger) if z]
        trusted.declare_subscriber("vform/r1/**", note("trusted"))
        for key in (k["sense"].format(id=3), k["sense"].format(id=4), k["end"], k["state"]):
            three.declare_subscriber(key, note("3"))
            logger.declare_subscriber(key, note("logger"))
        tokens = [three.liveliness().declare_token(k["alive"].format(id=i, instance=1)) for i in (3, 4)]
        if five:
            five.declare_subscriber(k["sense"].format(id=5), note("5"))
            tokens.append(five.liveliness().declare_token(k["alive"].format(id=5, instance=1)))
            five.put(k["cmd"].format(id=5), b"5")
        if how == "tls-grown":  # robot 3's certificate before it was made again
            stolen = zenoh.open(client_config([ep], access=Access(tls_dir=str(tmp_path / "stolen")).for_robot(3)))
            sessions.append(stolen)
            stolen.declare_subscriber(k["sense"].format(id=3), note("stolen"))
            tokens.append(stolen.liveliness().declare_token(k["alive"].format(id=3, instance=2)))
            stolen.put(k["cmd"].format(id=3), b"stolen")
        tokens.append(logger.liveliness().declare_token(k["logger_alive"].format(instance=1)))
        tokens.append(logger.liveliness().declare_token(k["alive"].format(id=6, instance=1)))
        time.sleep(0.5)  # the declarations reach the router
        for key in (k["cmd"].format(id=3), k["cmd"].format(id=4), k["bcast"].format(id=4), k["state"], k["end"]):
            three.put(key, b"3")
        for key in (k["cmd"].format(id=6), k["state"], k["logger_done"]):
            logger.put(key, b"logger")
        for key in (*(k["sense"].format(id=i) for i in (3, 4, 5)), k["end"], k["state"]):
            router.put(key, b"router")
        asked = {(who, key): len(list(z.get(key, timeout=1.0))) for who, z in (("3", three), ("logger", logger))
                 for key in (k["scenario"], k["history"])}
        assert wait_until(lambda: len(heard["trusted"]) >= 7, 5)
        time.sleep(0.3)  # anything let through late
        held = sorted(str(r.ok.key_expr) for r in trusted.liveliness().get(k["alive_all"], timeout=1.0) if r.ok)
        for t in tokens:
            t.undeclare()
    finally:
        for z in (*sessions, router):
            z.close()
    assert sorted(heard["router"]) == sorted([k["cmd"].format(id=3), k["logger_done"]])
    assert sorted(heard["3"]) == sorted([k["sense"].format(id=3), k["end"]])
    assert sorted(heard["logger"]) == sorted([k["end"], k["state"]])
    assert heard["5"] == [] == heard["stolen"]
    assert held == sorted([k["alive"].format(id=3, instance=1), k["logger_alive"].format(instance=1)])
    assert asked == {("3", k["scenario"]): 1, ("3", k["history"]): 0, ("logger", k["scenario"]): 1,
                     ("logger", k["history"]): 1}
    assert sorted(heard["trusted"]) == sorted([*(k["sense"].format(id=i) for i in (3, 4, 5)), k["end"], k["state"],
                                               k["cmd"].format(id=3), k["logger_done"]])


def test_a_robot_whose_agent_code_is_not_the_worlds_is_refused_unless_told(env, tmp_path):
    """A robot on another machine with other agent code (here: a copy of the package with one comment more, as
    after an edit on that host) would run another controller than the run says: it exits with code 2 naming both
    codes. With --other-code it runs, says so, and the world's summary names it."""
    import shutil
    import site

    from agent.code_id import agent_code_id
    from tests.test_scenarios import STRAIGHT

    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    other = tmp_path / "other"
    shutil.copytree(os.path.join(here, "agent"), other / "agent", ignore=shutil.ignore_patterns("__pycache__"))
    with open(other / "agent" / "controller.py", "a") as f:
        f.write("# edited on another host\n")
    # without site (-S), whose editable-install finder would take `agent` from this tree whatever the path says,
    # and away from this tree (cwd: the first place Python looks)
    other_env = dict(env, PYTHONPATH=os.pathsep.join([str(other), *site.getsitepackages()]))
    python = [sys.executable, "-S"]
    theirs = subprocess.run([*python, "-c", "from agent.code_id import agent_code_id; print(agent_code_id())"],
                            capture_output=True, text=True, env=other_env, check=True, cwd=tmp_path).stdout.strip()
    assert theirs != agent_code_id()
    scen = tmp_path / "straight.toml"
    scen.write_text(STRAIGHT)
    run_id, ep = _endpoint("code")
    summary = tmp_path / "summary.json"
    world = _world(env, ep, run_id, str(scen), "--summary-out", str(summary), "--wait-robots", "60")
    robots = []
    try:
        with zenoh.open(client_config([ep], timeout_ms=20_000)) as z:  # garbage the summary must not take
            assert wait_until(lambda: list(z.get(keys(run_id)["scenario"], timeout=1.0)), 20)  # the world answers
            for params in ("id=x;other_code=abcdefabcdef", "id=0;other_code=ZZ", "id=3;other_code=abcdefabcdef",
                           "other_code=abcdefabcdef", "id=1"):
                assert len(list(z.get(f"{keys(run_id)['scenario']}?{params}", timeout=5.0))) == 1
        refused = subprocess.run([*python, "-m", "agent", "--id", "2", "--connect", ep, "--run-id", run_id,
                                  "--wait-world", "20"], capture_output=True, text=True, env=other_env, timeout=60,
                                 cwd=tmp_path)
        assert refused.returncode == 2, refused.stderr
        assert f"agent code ({theirs}) is not the world's ({agent_code_id()})" in refused.stderr
        edited = subprocess.Popen([*python, "-m", "agent", "--id", "1", "--connect", ep, "--run-id", run_id,
                                   "--other-code"], env=other_env, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
        robots = [_robot(env, ep, run_id, 0), edited, _robot(env, ep, run_id, 2)]
        assert world.wait(timeout=120) == 0
        assert "--other-code: running anyway" in robots[1].communicate(timeout=30)[1]
    finally:
        _reap((world, *robots))
    s = json.loads(summary.read_text())
    assert s["success"] and s["other_code_robots"] == {"1": theirs}  # the one run with it, not the one refused


def test_a_run_started_from_a_folder_holding_its_own_agent_and_world_imports_ours(vform, env, tmp_path):
    """The processes a run starts put no current folder first on their path (-P): started from a project folder
    with packages of its own named agent/ and world/, the world and the robots imported those (and failed)."""
    from tests.test_scenarios import STRAIGHT

    for pkg in ("agent", "world"):
        (tmp_path / pkg).mkdir()
        (tmp_path / pkg / "__init__.py").write_text("raise SystemExit('not vformation')\n")
    (tmp_path / "straight.toml").write_text(STRAIGHT)
    port = free_port()
    out = subprocess.run([*vform, "run", "straight.toml", "--listen", f"tcp/127.0.0.1:{port}", "--run-id", "here",
                          "--json", "--no-record"], capture_output=True, text=True, env=env, timeout=120,
                         cwd=tmp_path)
    assert out.returncode == 0 and json.loads(out.stdout)["success"], out.stderr
    assert "not vformation" not in out.stderr

"""Fault injection with real signals to real robot processes."""

import json
import math
import re
import subprocess
import textwrap
import time
from pathlib import Path

import pytest

from deploy.launcher import free_port
from tests.conftest import ROOT
from tests.procs import pids_with, wait_until
from tests.test_scenarios import turn_west
from world.faults import AT_FORMATION, Fault, due_faults, faults_from_json, faults_to_json, parse_faults
from world.scenario import ScenarioError

FIVE = textwrap.dedent("""
    [scenario]
    name = "five"
    robots = 5
    time_limit_s = 200.0
    [leader]
    x_m = 0.0
    y_m = 0.0
    heading_deg = 90.0
    [spawn]
    x_m = [-30.0, 30.0]
    y_m = [-30.0, 0.0]
    poses = [[-5.0, -4.0, 95.0], [5.0, -4.0, 85.0], [-10.0, -8.0, 90.0], [10.0, -8.0, 90.0]]
""")


def _run(vform, env, tmp_path, scenario, *args, timeout=240, stderr: list | None = None):
    port = free_port()
    run_id = f"f{port}"
    out = subprocess.run([*vform, "run", scenario, "--listen", f"tcp/127.0.0.1:{port}", "--run-id", run_id,
                          "--runs-dir", str(tmp_path), "--no-record", "--no-plot", "--json", *args],
                         capture_output=True, text=True, env=env, timeout=timeout)
    assert out.returncode == 0, out.stderr
    assert not pids_with(run_id)
    if stderr is not None:
        stderr.append(out.stderr)
    return json.loads(out.stdout)


def test_killed_robots_are_noticed_and_the_rest_re_form(vform, env, tmp_path):
    scen = tmp_path / "five.toml"
    scen.write_text(FIVE)
    s = _run(vform, env, tmp_path, str(scen), "--kill", "3@40", "--duration", "120")
    assert s["faults"] == [{"kind": "kill", "robot": 3, "time_s": 40.0}]
    died = [d for d in s["disturbances"] if d["kind"] == "died"]
    assert len(died) == 1 and died[0]["time_s"] == 40.0  # lockstep: at the tick it was due
    assert s["alive"] == 4 and s["processes_left"] == 0
    assert died[0]["reformed_at_s"] is not None  # the survivors hold a V again
    assert s["robot_exit_codes"] == {"robot-3": -9}


def test_kill_random_and_respawn_in_lockstep_equal_the_in_process_run(vform, env, tmp_path):
    """The world holds its clock at each fault until the robots' liveliness shows it done: three random
    followers die at 5 s and robot 4 is restarted at 10 s at those very ticks, as in-process, so the run
    ends with exactly run_inproc's poses (before, the clock ran on while a respawned process started)."""
    from world.engine import run_inproc
    from world.scenario import load_scenario

    s = _run(vform, env, tmp_path, "turn", "--kill-random", "3@5", "--respawn", "4@10", "--duration", "30")
    ref, _ = run_inproc(load_scenario("turn"), 0, duration_s=30,
                        faults=tuple(parse_faults(kill_random=["3@5"], respawn=["4@10"])))
    assert s["faults"] == ref["faults"] and len([f for f in s["faults"] if f["kind"] == "kill"]) == 3
    assert s["final_poses"] == ref["final_poses"] and s["alive"] == ref["alive"]
    assert s["missed_ticks"] == 0 and s["bad_messages"] == {}


def test_a_restarted_leader_rejoins_as_a_follower_as_in_process(vform, env, tmp_path):
    """The leader killed at 30 s, robot 1 succeeds it; robot 0 restarted at 60 s joins as a follower (the
    launcher passes --rejoin), and the run equals the in-process one, where a respawn starts afresh."""
    from world.engine import run_inproc
    from world.scenario import load_scenario

    scen = tmp_path / "five.toml"
    scen.write_text(FIVE)
    s = _run(vform, env, tmp_path, str(scen), "--kill-leader", "30", "--respawn", "0@60", "--duration", "120")
    ref, _ = run_inproc(load_scenario(str(scen)), 0, duration_s=120,
                        faults=tuple(parse_faults(kill_leader=30, respawn=["0@60"])))
    assert [d["kind"] for d in s["disturbances"]] == ["died", "leader", "rejoined"]
    assert s["final_poses"] == ref["final_poses"] and s["alive"] == 5


def test_a_sigstopped_robot_in_lockstep_is_dead_from_the_tick_it_was_due(vform, env, tmp_path):
    """The clock holds until the hung robot's lease runs out, then goes on without it, as in-process."""
    from world.engine import run_inproc
    from world.scenario import load_scenario

    s = _run(vform, env, tmp_path, "obstacles", "--stop", "2@3", "--duration", "10")
    ref, _ = run_inproc(load_scenario("obstacles"), 0, duration_s=10, faults=tuple(parse_faults(stop=["2@3"])))
    assert s["final_poses"] == ref["final_poses"] and s["alive"] == 6 and s["disturbances"][0]["time_s"] == 3.0


def test_a_hung_robot_let_go_rejoins_with_its_memory_as_in_process(vform, env, tmp_path):
    """Robot 2 SIGSTOPped at 3 s and SIGCONTed at 8 s, past the 2 s lease: its link dropped, and on waking it took
    the world's token going with it for the world's end and exited. Zenoh brings the link back; the robot goes
    on with the memory it had, and the run is the in-process one, where a continued robot does the same."""
    from world.engine import run_inproc
    from world.scenario import load_scenario

    s = _run(vform, env, tmp_path, "obstacles", "--stop", "2@3", "--cont", "2@8", "--duration", "15")
    ref, _ = run_inproc(load_scenario("obstacles"), 0, duration_s=15,
                        faults=tuple(parse_faults(stop=["2@3"], cont=["2@8"])))
    assert [(d["kind"], d["time_s"]) for d in s["disturbances"]] == [("died", 3.0), ("rejoined", 8.0)]
    assert s["final_poses"] == ref["final_poses"] and s["alive"] == ref["alive"] == 7
    assert s["missed_ticks"] == 0 and s["robot_exit_codes"] == {}
    log = (tmp_path / s["run_dir"].split("/")[-1] / "processes.log").read_text()
    assert "and is back: rejoining" in log
    # let go, it says it was held, and for how long: past its lease (the world's clock held until its token went,
    # 2 s, then ran on to 8 s), less the part of its main loop's sleep it had asked for (up to 1 s)
    held = [float(x) for x in re.findall(r"robot (?:\d+): this process was held at least ([\d.]+) s", log)]
    assert len(held) == 1 and 1.0 <= held[0] < 15.0 and "robot 2: this process was held" in log, log
    # the clock held about 2 s for the stop, said on world/hold: the others' watchdog stopped their wheels unsaid.
    # Robot 2 itself, let go, finds its link dropped, and no frame comes until Zenoh has it back: on a busy machine
    # that took longer than its watchdog's second look, and it said so, truly ("no sensor frame for 1 s")
    assert not re.search(r"robot [013-6]: no sensor frame", log), log


def test_sigstopped_robot_is_noticed_within_the_lease(vform, env, tmp_path):
    """Realtime: the leader hung at 3 s (--hang-leader 3:4) is dead to the world within the 2 s lease, and alive
    again once let go 4 s after: the launcher schedules the SIGCONT when the SIGSTOP goes."""
    err: list[str] = []
    s = _run(vform, env, tmp_path, "obstacles", "--mode", "realtime", "--hang-leader", "3:4", "--duration", "10",
             stderr=err)
    assert "missed their tick" not in err[0]  # one hung robot of seven is no overloaded machine
    died = [d for d in s["disturbances"] if d["kind"] == "died"]
    assert len(died) == 1 and "robot 0" in died[0]["text"]
    assert 3.0 <= died[0]["time_s"] <= 6.5  # realtime: sim time is wall time; lease 2 s
    (stop, cont) = s["faults"]
    assert (stop["kind"], cont["kind"]) == ("stop", "cont") and 4.0 <= cont["time_s"] - stop["time_s"] <= 4.5
    assert [d["kind"] for d in s["disturbances"] if d["kind"] != "leader"] == ["died", "rejoined"]
    assert s["alive"] == 7 and s["sim_time_s"] >= 9.9
    log = (tmp_path / s["run_dir"].split("/")[-1] / "processes.log").read_text()
    held = [float(x) for x in re.findall(r"robot 0: this process was held at least ([\d.]+) s", log)]
    # 4 to 4.5 s, less the part of its sleep (up to 1 s) that had gone; a busy machine wakes it late
    assert len(held) == 1 and 2.5 <= held[0] <= 5.5, log


def test_a_robot_hung_within_its_lease_skips_the_frames_that_waited_past_their_deadlines(vform, env, tmp_path):
    """Realtime: the leader hung for 1 s (--hang-leader 3:1, within the 2 s lease) finds ten frames queued when let
    go. Each came past its tick's deadline: it skips them, rather than answering them one by one, each late."""
    s = _run(vform, env, tmp_path, "obstacles", "--mode", "realtime", "--hang-leader", "3:1", "--duration", "7")
    assert [d for d in s["disturbances"] if d["kind"] == "died"] == []  # the world never lost it
    log = (tmp_path / s["run_dir"].split("/")[-1] / "processes.log").read_text()
    skipped = {int(r): int(n) for r, n in
               re.findall(r"robot (\d+): skipped (\d+) sensor frames that came after their tick's deadline", log)}
    assert 5 <= skipped.get(0, 0) <= 30, log  # about 1 s of frames at 10 Hz (a slow machine: a few more)
    # the world counts every frame skipped as never answered: on a quiet machine the leader's alone (9 and 9 in two
    # runs). On a busy one (a swarm of the suite's other worker beside it) the others fell behind and skipped some too,
    # and an answer that came too late is unanswered as well (74 against the leader's 16 and the others' skips)
    unanswered = round(s["unanswered_frame_fraction"] * 7 * (s["ticks"] + 1))
    if set(skipped) == {0}:
        assert skipped[0] <= unanswered <= skipped[0] + 3, (unanswered, skipped)
        # let go, it found its watchdog past due before the queued frames were in: its second look sees them (it said
        # "no sensor frame for 1 s" in 1-2 runs of 3-4 before). Not on a busy machine: there every robot fell behind
        # (21 frames skipped each, once), its Zenoh thread as starved as the rest, and the leader's silence was real
        assert "robot 0: no sensor frame" not in log, log
    else:
        assert sum(skipped.values()) <= unanswered, (unanswered, skipped)


def test_a_leader_hung_past_an_heirs_wait_in_lockstep_is_the_in_process_run(vform, env, tmp_path):
    """--hang-leader 3:6 over real signals: the world schedules the SIGCONT 6 s after the SIGSTOP's tick and holds
    its clock for both; the leader, out of action past the 5 s an heir waits, steps down on its return."""
    from world.engine import run_inproc
    from world.scenario import load_scenario

    s = _run(vform, env, tmp_path, "obstacles", "--hang-leader", "3:6", "--duration", "12")
    ref, _ = run_inproc(load_scenario("obstacles"), 0, duration_s=12, faults=tuple(parse_faults(hang_leader="3:6")))
    assert [(f["kind"], f["time_s"]) for f in s["faults"]] == [("stop", 3.0), ("cont", 9.0)]
    assert s["final_poses"] == ref["final_poses"] and s["disturbances"] == ref["disturbances"]
    assert s["alive"] == 7 and s["missed_ticks"] == 0


def test_while_none_leads_after_an_heir_died_the_events_keep_the_heir_not_the_dead_first_leader():
    """The monitor took the scenario's leader, robot 0, for the leader while no live robot said it led: the events
    of a run whose heir died said "robot 0 leads now (was 6)" of robot 0, dead for 30 s, and formation was sampled
    against its body."""
    from world.engine import run_inproc
    from world.scenario import load_scenario

    faults = (Fault("kill", 60.0, 0), Fault("kill", 90.0, 6))  # robot 6: seed 0's heir
    s, _ = run_inproc(load_scenario("obstacles"), 0, duration_s=100, faults=faults)
    assert [text for _, kind, text in s["events"] if kind == "leader"] == [
        "robot 6 leads now (was 0)", "robot 2 leads now (was 6)"], s["events"]
    assert s["leader"] == 2 and s["leaders"] == 1


def test_fault_specs_are_checked(vform, env, tmp_path):
    assert [f.kind for f in parse_faults(kill=["2@5"], kill_leader=7, stop=["1@1"])] == ["stop", "kill", "kill"]
    assert [f.kind for f in parse_faults(stop=["1@1", "1@9"], cont=["1@4", "1@12"])] == ["stop", "cont"] * 2
    for bad in ({"cont": ["1@4"]}, {"stop": ["1@5"], "cont": ["1@4"]}, {"stop": ["1@1"], "kill": ["1@2"],
                                                                      "cont": ["1@4"]}):
        with pytest.raises(ScenarioError, match="--cont 1@4: robot 1 is not stopped then"):
            parse_faults(**bad)
    for bad in ("3@nan", "3@inf", "3@-1", "-3@4", "3"):  # nan never fired; inf fired at the formation
        with pytest.raises(ScenarioError, match=f"--kill '{bad}': expected N@SECONDS or N@formed"):
            parse_faults(kill=[bad])
    assert parse_faults(kill_leader="formed") == [Fault("kill", AT_FORMATION, 0)]
    with pytest.raises(ScenarioError, match="--kill-leader 'soon': expected SECONDS or 'formed'"):
        parse_faults(kill_leader="soon")
    assert parse_faults(hang_leader="formed:30") == [Fault("stop", AT_FORMATION, 0, hold_s=30.0)]
    for bad in ("30", "30:0", "30:-2", "x:5", "30:nan"):
        with pytest.raises(ScenarioError, match=f"--hang-leader '{bad}': expected T:SECONDS"):
            parse_faults(hang_leader=bad)
    with pytest.raises(ScenarioError, match="the leader .robot 0. can have no other fault"):
        parse_faults(kill_leader=40, hang_leader="30:5")
    out = subprocess.run([*vform, "run", "obstacles", "--kill", "3at5"], capture_output=True, text=True, env=env,
                         timeout=60)
    assert out.returncode == 2 and "--kill '3at5'" in out.stderr
    for cmd in ("run", "sim"):
        out = subprocess.run([*vform, cmd, "obstacles", "--kill", "9@5"], capture_output=True, text=True, env=env,
                             timeout=60)
        assert out.returncode == 2 and "robots 0..6" in out.stderr, cmd
        # robot 0 killed at 10 s: --kill-leader 50 killed it again, silently, where the heir was meant
        out = subprocess.run([*vform, cmd, "obstacles", "--kill", "0@10", "--kill-leader", "50"], capture_output=True,
                             text=True, env=env, timeout=60)
        assert out.returncode == 2, (cmd, out.stderr)
        assert "robot 0 would be killed at 50 s, but it is dead from 10 s" in out.stderr, cmd
        assert "not an heir that took over" in out.stderr, cmd
    for cmd in (("run", "obstacles"), ("sim", "obstacles"), ("stats", "obstacles", "turn", "--seeds", "1")):
        out = subprocess.run([*vform, *cmd, "--kill-random", "7@formed"], capture_output=True, text=True, env=env,
                             timeout=60, cwd=tmp_path)  # it killed all six followers of obstacles, unsaid
        assert out.returncode == 2 and "--kill-random 7@formed: obstacles has 6 followers" in out.stderr, cmd



def test_a_fault_of_a_robot_already_dead_is_refused_unless_it_was_respawned():
    """A robot killed, then stopped, continued or killed again: the later fault did nothing, and nothing said so."""
    from deploy.cli import _check_the_dead

    for bad, said in ((dict(kill=["3@10"], stop=["3@20"]), "robot 3 would be stopped at 20 s, but it is dead from"),
                      (dict(kill=["3@10", "3@10"]), "robot 3 would be killed at 10 s, but it is dead from 10 s"),
                      (dict(kill=["3@10", "3@30"], respawn=["3@40"]), "robot 3 would be killed at 30 s")):
        with pytest.raises(ScenarioError, match=said):
            _check_the_dead(parse_faults(**bad), None)
    for good in (dict(kill=["3@10", "3@30"], respawn=["3@20"]), dict(stop=["3@10"], kill=["3@20"]),
                 dict(kill=["3@formed", "3@20"]), dict(kill=["3@10", "4@10"]), dict(kill_leader="50")):
        _check_the_dead(parse_faults(**good), None)


def test_a_fault_that_did_not_happen_is_said(vform, env, tmp_path):
    """Scheduled past the run's end, or at a formation that never came: the run had no such fault, and its summary
    simply lacked it. Said on stderr, and kept in the summary (vform run's summary.json too, read later)."""
    from deploy.summary import unfired_faults

    faults = parse_faults(kill=["3@50", "2@10"], kill_random=["2@formed"], hang_leader="20:30")
    assert unfired_faults(faults, {"sim_time_s": 30.0, "first_formed_at_s": None}) == [
        "the hang of robot 0 for 30 s from 20 s had not ended when the run did (30 s)",
        "the kill of robot 3 at 50 s did not happen: the run ended at 30 s",
        "the kill of 2 random followers at the formation did not happen: the swarm never formed"]
    assert unfired_faults(faults, {"sim_time_s": 60.0, "first_formed_at_s": 25.0}) == []
    assert unfired_faults(faults, {"sim_time_s": None}) == []  # ended before its first tick
    scen = tmp_path / "five.toml"
    scen.write_text(FIVE)
    out = subprocess.run([*vform, "sim", str(scen), "--kill", "3@50", "--duration", "20", "--json"],
                         capture_output=True, text=True, env=env, timeout=60)
    said = "the kill of robot 3 at 50 s did not happen: the run ended at 20 s"
    assert out.returncode == 0 and f"vform: warning: {said}" in out.stderr.splitlines()
    s = json.loads(out.stdout)
    assert s["faults"] == [] and s["faults_unfired"] == [said]
    assert (s["ended"], s["time_limit_s"]) == ("duration", 200.0)
    err: list[str] = []
    # ended by --time-limit: the world process's, not the scenario's 200 s
    s = _run(vform, env, tmp_path, str(scen), "--kill", "3@50", "--kill", "2@2", "--time-limit", "4", stderr=err)
    said = "the kill of robot 3 at 50 s did not happen: the run ended at 4 s"
    assert s["faults"] == [{"kind": "kill", "robot": 2, "time_s": 2.0}] and s["faults_unfired"] == [said]
    assert s["sim_time_s"] == 4.0 and (s["ended"], s["time_limit_s"]) == ("time limit", 4.0)
    written = json.loads((Path(s["run_dir"]) / "summary.json").read_text())
    assert written["faults_unfired"] == [said] and written["ended"] == "time limit"
    assert f"vform: warning: {said}" in err[0].splitlines()


def test_vform_sim_takes_the_fault_options_and_runs_them_in_process(vform, env, tmp_path):
    """vform sim --kill-leader / --hang-leader / --stop / --cont: the engine's faults, the summary vform run gives
    (the faults fired, the disturbances), and the plot of the run."""
    from world.engine import run_inproc
    from world.scenario import load_scenario

    scen = tmp_path / "five-turn.toml"
    scen.write_text(FIVE_TURN)
    plot = tmp_path / "kill.png"
    out = subprocess.run([*vform, "sim", str(scen), "--kill-leader", "40", "--stop", "3@50", "--cont", "3@55",
                          "--duration", "120", "--json", "--plot", str(plot)],
                         capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    s = json.loads(out.stdout)
    assert [(f["kind"], f["robot"], f["time_s"]) for f in s["faults"]] == [("kill", 0, 40.0), ("stop", 3, 50.0),
                                                                          ("cont", 3, 55.0)]
    assert [d["kind"] for d in s["disturbances"]] == ["died", "leader", "died", "rejoined"]
    ref, _ = run_inproc(load_scenario(str(scen)), 0, duration_s=120,
                        faults=tuple(parse_faults(kill_leader=40, stop=["3@50"], cont=["3@55"])))
    assert s["final_poses"] == ref["final_poses"] and plot.stat().st_size > 10_000


FIVE_TURN = FIVE.replace("time_limit_s = 200.0", "time_limit_s = 250.0") + turn_west(90.0)  # FIVE, a turn after 90 m


def test_leader_killed_exactly_one_successor_carries_the_route_on_and_the_v_re_forms(vform, env, tmp_path):
    """Killed at 40 m, before the turn: the heir takes its route on from its reckoning of the leader's odometry, and
    the swarm turns west near the 90 m mark (an heir that started the route afresh never turned). Over Zenoh the
    route travels in the leader's broadcast: the run is the in-process one."""
    from world.engine import run_inproc
    from world.scenario import load_scenario

    scen = tmp_path / "five-turn.toml"
    scen.write_text(FIVE_TURN)
    s = _run(vform, env, tmp_path, str(scen), "--kill-leader", "40", "--duration", "250")
    assert s["faults"] == [{"kind": "kill", "robot": 0, "time_s": 40.0}]
    assert s["leaders"] == 1 and s["leader"] != 0  # exactly one new leader, not the dead one
    changes = [d for d in s["disturbances"] if d["kind"] == "leader"]
    assert len(changes) == 1 and 40.0 < changes[0]["time_s"] < 50.0
    died = [d for d in s["disturbances"] if d["kind"] == "died"][0]
    assert died["reformed_at_s"] is not None and died["time_to_reform_s"] < 60.0
    assert s["in_slot"] == 3  # in a V again after the turn
    poses = {p[0]: p[1:] for p in s["final_poses"]}
    x, y, heading = poses[s["leader"]]
    assert abs(heading - math.pi) < 0.05  # heading west
    assert 85.0 < y < 105.0  # it turned near the 90 m mark (its slot was 4 m behind the leader)
    ref, _ = run_inproc(load_scenario(str(scen)), 0, duration_s=250, faults=tuple(parse_faults(kill_leader=40)))
    assert s["final_poses"] == ref["final_poses"] and s["formed_at_s"] == ref["formed_at_s"]


def test_inprocess_faults_match_the_process_runs_behaviour():
    """The engine applies the same fault specs (used by vform stats for the fault tables)."""
    from world.engine import run_inproc
    from world.scenario import parse_scenario

    s = parse_scenario(FIVE, "five.toml")
    r, _ = run_inproc(s, 0, duration_s=150, faults=tuple(parse_faults(kill_leader=40)))
    assert r["leaders"] == 1 and r["leader"] == 1 and r["in_slot"] == 3
    died = r["disturbances"][0]
    assert died["kind"] == "died" and died["time_to_reform_s"] is not None
    r, _ = run_inproc(s, 0, duration_s=60, faults=tuple(parse_faults(kill_random=["2@formed"])))
    assert len(r["faults"]) == 2 and r["alive"] == 3 and 0 not in [f["robot"] for f in r["faults"]]
    # a respawned robot starts afresh (search, role, target) and takes a slot again
    r, _ = run_inproc(s, 0, duration_s=200, faults=tuple(parse_faults(kill=["3@40"], respawn=["3@60"])))
    rejoined = [d for d in r["disturbances"] if d["kind"] == "rejoined"]
    assert r["alive"] == 5 and r["in_slot"] == 4 and rejoined[0]["time_to_reform_s"] is not None
    # the leader hung for 30 s, robot 1 leading from 34.9 s: let go, it follows (leading on, it split the swarm:
    # two leaders, none in slot)
    r, _ = run_inproc(s, 0, duration_s=200, faults=tuple(parse_faults(stop=["0@30"], cont=["0@60"])))
    rejoined = [d for d in r["disturbances"] if d["kind"] == "rejoined"]
    assert r["leaders"] == 1 and r["leader"] == 1 and r["in_slot"] == 4 and rejoined[0]["time_to_reform_s"]
    hung, _ = run_inproc(s, 0, duration_s=200, faults=tuple(parse_faults(hang_leader="30:30")))  # the same hang
    assert hung["final_poses"] == r["final_poses"] and hung["disturbances"] == r["disturbances"]


def test_a_hang_is_let_go_its_hold_after_it_fired():
    """--hang-leader T:S is a stop whose cont is scheduled S after the stop fires: at T, or at the formation. A fault
    'at formed' fires at the formation even with a timed fault still to come (it waited for all of them: it sorts
    after every time)."""
    pending = parse_faults(kill=["3@50"], hang_leader="formed:30")
    assert due_faults(pending, 41.2, False, [True] * 5, None) == []
    assert due_faults(pending, 41.3, True, [True] * 5, None) == [("stop", [0])]
    assert pending == [Fault("kill", 50.0, 3), Fault("cont", 71.3, 0)]
    assert faults_from_json(faults_to_json(parse_faults(hang_leader="10:2.5")))[0].hold_s == 2.5


def _five_going(vform, env, tmp_path, duration_s: int, *args: str) -> tuple[subprocess.Popen, str]:
    """A run of FIVE past its formation to duration_s (--keep-going), for vform kill to signal; and its run id."""
    scen = tmp_path / "five.toml"
    scen.write_text(FIVE)
    port = free_port()
    run_id = f"k{port}"
    run = subprocess.Popen([*vform, "run", str(scen), "--listen", f"tcp/127.0.0.1:{port}", "--run-id", run_id,
                            "--runs-dir", str(tmp_path), "--no-plot", "--json", "--keep-going", "--duration",
                            str(duration_s), *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    return run, run_id


def test_vform_kill_signals_a_robot_of_the_running_swarm(vform, env, tmp_path):
    """vform kill, with no --run, finds the run still going and SIGKILLs robot 3; the world notices. Robot 2, asked
    with USR2, writes its threads' stacks to the run's processes.log and goes on."""
    run, run_id = _five_going(vform, env, tmp_path, 60, "--no-record")
    try:
        status = tmp_path / run_id / "status.json"
        assert wait_until(lambda: status.exists() and json.loads(status.read_text())["time_s"] >= 10.0, 120)
        kill = subprocess.run([*vform, "kill", "3", "--runs-dir", str(tmp_path)], capture_output=True, text=True,
                              env=env, timeout=30)
        assert kill.returncode == 0 and "robot 3 (pid" in kill.stdout and run_id in kill.stdout, kill.stderr
        log = tmp_path / run_id / "processes.log"
        asked = subprocess.run([*vform, "kill", "2", "--signal", "USR2", "--runs-dir", str(tmp_path)],
                               capture_output=True, text=True, env=env, timeout=30)
        assert asked.returncode == 0 and f"its threads' stacks go to {log}" in asked.stdout, asked
        assert wait_until(lambda: "(most recent call first)" in log.read_text(), 5)
        again = subprocess.run([*vform, "kill", "3", "9", "--run", run_id, "--runs-dir", str(tmp_path)],
                               capture_output=True, text=True, env=env, timeout=30)
        assert again.returncode == 1 and "robot 9" in again.stderr
        out, err = run.communicate(timeout=240)
    finally:
        run.kill()
    assert run.returncode == 0, err
    s = json.loads(out)
    died = [d for d in s["disturbances"] if d["kind"] == "died"]
    assert len(died) == 1 and "robot 3" in died[0]["text"] and died[0]["time_s"] >= 10.0
    assert s["robot_exit_codes"] == {"robot-3": -9} and s["processes_left"] == 0 and s["sim_time_s"] >= 59.9
    assert not pids_with(run_id)
    missing = subprocess.run([*vform, "kill", "3", "--runs-dir", str(tmp_path / "none")], capture_output=True,
                             text=True, env=env, timeout=30)
    assert missing.returncode == 2 and "no run is going" in missing.stderr


def test_vform_kill_leader_signals_the_robot_leading_now_the_heir_once_the_first_leader_died(vform, env, tmp_path):
    """vform kill leader: the robot the world's status says leads. Robot 0 first; once it is dead and an heir leads,
    the heir, not robot 0 again. vform ps names the leader too."""
    run, run_id = _five_going(vform, env, tmp_path, 80, "--no-record")

    def vform_out(*argv: str) -> subprocess.CompletedProcess:
        return subprocess.run([*vform, *argv, "--runs-dir", str(tmp_path)], capture_output=True, text=True, env=env,
                              timeout=30)

    status = tmp_path / run_id / "status.json"

    def now() -> dict:
        return json.loads(status.read_text())

    try:
        assert wait_until(lambda: status.exists() and now()["time_s"] >= 10.0, 120)
        first = vform_out("kill", "leader")
        assert first.returncode == 0 and "SIGKILL to robot 0 (the leader) (pid" in first.stdout, first
        # none leads until an heir says it does (some 5 s): robot 0, dead, is not named the leader meanwhile
        assert wait_until(lambda: now()["leader"] not in (0, None), 60), now()
        heir = now()["leader"]
        [row] = json.loads(vform_out("ps", "--json").stdout)
        assert row["leader"] == heir and row["robots_up"] == 4, row
        second = vform_out("kill", "leader")
        assert second.returncode == 0 and f"SIGKILL to robot {heir} (the leader) (pid" in second.stdout, second
        out, err = run.communicate(timeout=240)
    finally:
        run.kill()
    assert run.returncode == 0, err
    s = json.loads(out)
    assert s["robot_exit_codes"] == {"robot-0": -9, f"robot-{heir}": -9} and s["processes_left"] == 0, s
    died = [d["text"] for d in s["disturbances"] if d["kind"] == "died"]
    assert len(died) == 2 and "robot 0" in died[0] and f"robot {heir}" in died[1], died
    # whether a second heir leads the rest depends on when the first died: for one dead 6.3 to 9.3 s after it took
    # over, its heirs took other targets before the dead leader's relayed heading aged out, and none takes over,
    # in-process too (docs/findings.md, "A second succession")
    assert s["alive"] == 3, s
    assert not pids_with(run_id)


def test_vform_kill_takes_robot_ids_leader_world_and_logger_and_refuses_the_rest(capsys):
    """What vform kill signals, checked as its arguments are parsed: -1 was taken for a robot id (and then said
    not to be running)."""
    from deploy.cli import build_parser

    ap = build_parser()
    assert ap.parse_args(["kill", "0", "world", "12", "logger", "leader"]).targets == [0, "world", 12, "logger",
                                                                                     "leader"]
    for bad in ("-1", "wrld", "3.5"):
        with pytest.raises(SystemExit) as out:
            ap.parse_args(["kill", bad])
        assert out.value.code == 2
        assert (f"argument ID: a robot id (0 is the first leader), leader, world or logger (got '{bad}')"
                in capsys.readouterr().err)


def test_vform_kill_asks_and_kills_the_world_and_the_logger_and_vform_ps_lists_the_run(vform, env, tmp_path):
    """vform kill world, vform kill logger: a vform run's other processes, by name. Asked with USR2, each writes
    its threads' stacks (the world's on the vform run's stderr, which it shares, the logger's in processes.log)
    and goes on; the world killed is a world that failed: the run ends with exit code 3, its summary says how the
    world ended, and nothing is left. vform ps lists the run while it goes, with its processes up, and none after."""
    from deploy.launcher import EXIT_WORLD_FAILED

    # its whole time limit: at about 14x real time, 200 s of it leave some 10 s of wall time for the asks
    run, run_id = _five_going(vform, env, tmp_path, 200)

    def kill(*argv: str) -> subprocess.CompletedProcess:
        return subprocess.run([*vform, "kill", *argv, "--runs-dir", str(tmp_path)], capture_output=True, text=True,
                              env=env, timeout=30)

    log = tmp_path / run_id / "processes.log"
    try:
        status = tmp_path / run_id / "status.json"
        assert wait_until(lambda: status.exists() and json.loads(status.read_text())["time_s"] >= 5.0, 120)
        asked = kill("world", "logger", "--signal", "USR2")
        assert asked.returncode == 0, asked
        pids = json.loads((tmp_path / run_id / "pids.json").read_text())["pids"]
        assert (f"SIGUSR2 to the world (pid {pids['world']}) of run {run_id} at t = ") in asked.stdout, asked
        assert f"its threads' stacks go to the stderr of its vform run (pid {run.pid})" in asked.stdout, asked
        assert f"SIGUSR2 to the logger (pid {pids['logger']})" in asked.stdout, asked
        assert f"its threads' stacks go to {log}" in asked.stdout, asked
        assert wait_until(lambda: f'File "{ROOT / "viz"}' in log.read_text(), 5), log.read_text()
        time.sleep(0.5)
        listed = subprocess.run([*vform, "ps", "--runs-dir", str(tmp_path), "--json"], capture_output=True,
                                text=True, env=env, timeout=30)
        [row] = json.loads(listed.stdout)  # the run going on, both asked and still up
        assert (row["run_id"], row["started_by"], row["launcher_pid"]) == (run_id, "vform run", run.pid), row
        assert (row["scenario"], row["seed"], row["mode"]) == (str(tmp_path / "five.toml"), 0, "lockstep"), row
        assert (row["robots_up"], row["robots_started"], row["world"], row["logger"]) == (5, 5, True, True), row
        assert row["time_s"] >= 5.0 and row["folder"] == str(tmp_path / run_id), row
        killed = kill("world")
        assert killed.returncode == 0 and f"SIGKILL to the world (pid {pids['world']})" in killed.stdout, killed
        out, err = run.communicate(timeout=120)
    finally:
        run.kill()
    assert run.returncode == EXIT_WORLD_FAILED, err
    assert f'File "{ROOT / "world" / "process.py"}"' in err, err  # the world's stacks, before it was killed
    s = json.loads(out)
    assert "the world wrote no summary" in s["error"] and "killed by SIGKILL" in s["error"], s
    assert s["processes_left"] == 0 and not pids_with(run_id)
    gone = kill("world", "--run", run_id)
    assert gone.returncode == 1 and f"the world of run {run_id} is not running" in gone.stderr, gone
    listed = subprocess.run([*vform, "ps", "--runs-dir", str(tmp_path)], capture_output=True, text=True, env=env,
                            timeout=30)
    assert listed.returncode == 0 and listed.stdout == f"no run is going under {tmp_path}/\n", listed


def test_a_run_id_given_again_writes_over_its_last_run_and_nothing_of_that_run_stands_for_this_one(vform, env,
                                                                                                     tmp_path):
    """The second run of a run id, its world killed (it writes no summary), says so. It gave the first run's summary
    as its own (success, formed), with a plot drawn from that run's trail; nor is the first run's CSV, recording or
    plot left beside its summary."""
    from deploy.launcher import EXIT_WORLD_FAILED, RUN_OUTPUTS

    scen = tmp_path / "five.toml"
    scen.write_text(FIVE)
    port = free_port()
    run_id = f"again{port}"
    folder = tmp_path / run_id
    argv = [*vform, "run", str(scen), "--listen", f"tcp/127.0.0.1:{port}", "--run-id", run_id, "--runs-dir",
            str(tmp_path), "--json"]
    first = subprocess.run([*argv, "--csv"], capture_output=True, text=True, env=env, timeout=240)
    assert first.returncode == 0 and json.loads(first.stdout)["success"], first.stderr
    assert all((folder / name).exists() for name in RUN_OUTPUTS), sorted(p.name for p in folder.iterdir())
    run = subprocess.Popen([*argv, "--no-record", "--no-plot", "--keep-going"], stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True, env=env)
    try:
        def world_at(t_s: float) -> bool:  # of this run: its pids.json written once the last run's files are gone
            try:
                d = json.loads((folder / "pids.json").read_text())
                return d["launcher"] == run.pid and "world" in d["pids"] and json.loads(
                    (folder / "status.json").read_text())["time_s"] >= t_s
            except (OSError, ValueError, KeyError):
                return False

        assert wait_until(lambda: world_at(1.0), 120)
        world = json.loads((folder / "pids.json").read_text())["pids"]["world"]
        killed = subprocess.run([*vform, "kill", "world", "--runs-dir", str(tmp_path)], capture_output=True,
                                text=True, env=env, timeout=30)
        assert killed.returncode == 0 and f"SIGKILL to the world (pid {world})" in killed.stdout, killed
        out, err = run.communicate(timeout=120)
    finally:
        run.kill()
    assert run.returncode == EXIT_WORLD_FAILED, err
    s = json.loads(out)
    assert not s["success"] and "the world wrote no summary" in s["error"] and s["formed_at_s"] is None, s
    assert json.loads((folder / "summary.json").read_text()) == s
    left = sorted(name for name in RUN_OUTPUTS if (folder / name).exists())
    assert left == ["status.json", "summary.json"], left  # this run's: no recording, CSV or plot asked for
    assert not pids_with(run_id)


def test_a_realtime_fault_at_formed_fires_at_the_formation_and_says_when(vform, env, tmp_path):
    """Realtime, three robots that form at 2.7 s, a formation counted once it held 1 s: --kill 2@formed is carried
    out when the world's status says formed, and the summary gives the sim time it was (it gave inf, the spec's
    own time)."""
    from tests.test_scenarios import STRAIGHT

    scen = tmp_path / "straight.toml"
    scen.write_text(STRAIGHT.replace("[scenario]\n", "[scenario]\nformed_hold_s = 1.0\n"))
    s = _run(vform, env, tmp_path, str(scen), "--mode", "realtime", "--kill", "2@formed", "--duration", "7")
    (kill,) = s["faults"]
    # at the soonest, the tick the formation is confirmed: 2.4000000000000004 + 1.0 is past that tick's 3.4 (it failed)
    formed_s = s["first_formed_at_s"]
    assert kill["kind"] == "kill" and formed_s + 1.0 - 1e-9 <= kill["time_s"] < formed_s + 2.0, (kill, formed_s)
    died = [d for d in s["disturbances"] if d["kind"] == "died"]
    assert len(died) == 1 and "robot 2" in died[0]["text"] and s["alive"] == 2


def test_a_lockstep_fault_at_formed_is_the_in_process_one_to_the_digit(vform, env, tmp_path):
    """Lockstep, --kill 2@formed: carried out at the tick the formation is confirmed, and said with the in-process
    time (the world's tick times are k * T: the summary said 3.8000000000000003, in-process 3.8)."""
    from tests.test_scenarios import STRAIGHT
    from world.engine import run_inproc
    from world.scenario import load_scenario

    scen = tmp_path / "straight.toml"
    scen.write_text(STRAIGHT.replace("[scenario]\n", "[scenario]\nformed_hold_s = 1.0\n"))
    s = _run(vform, env, tmp_path, str(scen), "--kill", "2@formed", "--duration", "7")
    ref, _ = run_inproc(load_scenario(str(scen)), 0, duration_s=7, faults=tuple(parse_faults(kill=["2@formed"])))
    assert s["faults"] == ref["faults"] and len(s["faults"]) == 1, (s["faults"], ref["faults"])
    assert s["final_poses"] == ref["final_poses"] and s["alive"] == 2

"""vform robots: several robot processes on one host for a world elsewhere (deploy/robots.py)."""

import argparse
import json
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from deploy.launcher import free_port
from deploy.robots import parse_ids
from tests.conftest import ROOT
from tests.procs import killed_if_left, pids_with, wait_until
from world.engine import run_inproc
from world.scenario import load_scenario


def test_ids_read_as_ranges_and_lists():
    assert parse_ids("0-3,7") == [0, 1, 2, 3, 7]
    assert parse_ids("5, 2-3,3") == [5, 2, 3]  # each once, in the order given
    assert len(parse_ids("0-99999,50000-149999")) == 150000  # a list's `in` took about 100 s (quadratic)
    for bad, says in (("a", "expected an id or a range"), ("3-1", "A <= B"), ("-1", "expected"), ("1,,2", "''")):
        with pytest.raises(argparse.ArgumentTypeError, match=says):
            parse_ids(bad)


def test_robots_of_one_host_run_with_a_world_of_another_process_and_say_how_they_ended(vform, env, tmp_path):
    from tests.test_scenarios import STRAIGHT

    scen = tmp_path / "straight.toml"
    scen.write_text(STRAIGHT)
    port = free_port()
    run_id, ep = f"rb{port}", f"tcp/127.0.0.1:{port}"
    summary = tmp_path / "summary.json"
    world = subprocess.Popen([sys.executable, "-m", "world", str(scen), "--listen", ep, "--run-id", run_id, "--quiet",
                              "--summary-out", str(summary)], env=env)
    try:
        out = subprocess.run([*vform, "robots", "0-2", "--runs-dir", str(tmp_path), "--", "--connect", ep,
                              "--run-id", run_id], capture_output=True, text=True, env=env, timeout=120)
        assert world.wait(timeout=60) == 0
    finally:
        if world.poll() is None:
            world.kill()
            world.wait()
    assert out.returncode == 0, out.stderr
    assert "3 robots: 3 ended with their world (exit 4)" in out.stderr
    s = json.loads(summary.read_text())
    assert s["success"] and s["alive"] == 3
    assert not list(tmp_path.glob("*-robots-*"))  # nothing said on stdout: the pids' folder went with them
    assert not pids_with(run_id)


def test_ctrl_c_stops_every_robot_and_a_vform_kill_finds_them(vform, env, tmp_path):
    """No world: the robots wait for one. vform kill on this host signals one of them by id; Ctrl-C then stops
    the rest, and none is left."""
    run_id = f"rbc{free_port()}"
    p = subprocess.Popen([*vform, "robots", "0-3", "--runs-dir", str(tmp_path), "--", "--connect",
                          f"tcp/127.0.0.1:{free_port()}", "--run-id", run_id, "--wait-world", "60"],
                         stderr=subprocess.PIPE, text=True, env=env)
    try:
        ours = f"--run-id {run_id}"  # in the four robots' command lines and in vform robots' own
        assert wait_until(lambda: len(pids_with(ours)) == 5, 30), pids_with(ours)
        killed = subprocess.run([*vform, "kill", "2", "--runs-dir", str(tmp_path)], capture_output=True, text=True,
                                env=env, timeout=30)
        assert killed.returncode == 0 and "SIGKILL to robot 2" in killed.stdout, killed.stderr
        assert wait_until(lambda: len(pids_with(ours)) == 4, 10)
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 130, err
    # still connecting, the three are ended by their SIGTERM at once; robot 2 by vform kill's SIGKILL
    assert "4 robots: 3 killed by SIGTERM (exit -15), 1 killed by SIGKILL (exit -9) (interrupted)" in err
    assert not pids_with(run_id)


def test_robots_given_no_run_id_are_found_as_run_default(vform, env, tmp_path):
    """A robot given no --run-id runs as run 'default', as its parser has it, and vform robots writes that run id in
    its folder; vform ps counted such robots as not up, and vform kill said they were not running."""
    at = f"tcp/127.0.0.1:{free_port()}"  # no world there: the robots wait for one, their command lines ours alone
    p = subprocess.Popen([*vform, "robots", "0-1", "--runs-dir", str(tmp_path), "--", "--connect", at,
                          "--wait-world", "60"], stderr=subprocess.PIPE, text=True, env=env)
    robots = f"--connect {at} --wait-world 60 --leads-file"  # in the robots' command lines, not in vform robots'
    with killed_if_left(p):
        assert wait_until(lambda: len(pids_with(robots)) == 2, 30), pids_with(at)
        [row] = json.loads(subprocess.run([*vform, "ps", "--json", "--runs-dir", str(tmp_path)], capture_output=True,
                                          text=True, env=env, timeout=30).stdout)
        assert row["run_id"] == "default" and row["robots_up"] == 2, row
        killed = subprocess.run([*vform, "kill", "1", "--runs-dir", str(tmp_path)], capture_output=True, text=True,
                                env=env, timeout=30)
        assert killed.returncode == 0 and "SIGKILL to robot 1 (pid" in killed.stdout, killed.stderr
        assert wait_until(lambda: len(pids_with(robots)) == 1, 10)
        p.send_signal(signal.SIGINT)
        p.communicate(timeout=30)
    assert not pids_with(at)


def test_the_run_id_vform_kill_reads_from_a_command_line_is_the_one_its_parsers_take():
    from agent.process import build_parser as agent_parser
    from deploy.kill import DEFAULT_RUN_ID, _run_id_of
    from viz.logger import build_parser as viz_parser
    from world.process import build_parser as world_parser

    assert {parser().get_default("run_id") for parser in (agent_parser, world_parser, viz_parser)} == {DEFAULT_RUN_ID}
    assert _run_id_of(["python", "-m", "agent", "--id", "3"]) == DEFAULT_RUN_ID
    assert _run_id_of(["python", "-m", "agent", "--run-id", "a", "--id", "3", "--run-id=b"]) == "b"  # the last
    assert _run_id_of(["python", "-m", "agent", "--run-id"]) == DEFAULT_RUN_ID  # no value: its parser refuses it


def test_a_second_ctrl_c_kills_at_once_the_robots_that_did_not_end_at_the_first(vform, env, tmp_path):
    """A robot that does not end at its SIGTERM (here stopped, SIGSTOP) was given its 5 s grace whatever came."""
    run_id = f"rb2{free_port()}"
    p = subprocess.Popen([*vform, "robots", "0-1", "--runs-dir", str(tmp_path), "--", "--connect",
                          f"tcp/127.0.0.1:{free_port()}", "--run-id", run_id, "--wait-world", "60"],
                         stderr=subprocess.PIPE, text=True, env=env)
    try:
        assert wait_until(lambda: len(pids_with(f"--run-id {run_id}")) == 3, 30)
        stopped = subprocess.run([*vform, "kill", "0", "--signal", "STOP", "--runs-dir", str(tmp_path)],
                                 capture_output=True, text=True, env=env, timeout=30)
        assert stopped.returncode == 0, stopped.stderr
        p.send_signal(signal.SIGINT)
        time.sleep(1.0)
        assert p.poll() is None  # robot 0's grace
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=3)  # not the 4 s of grace left
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 130, err
    assert "2 robots: 1 killed by SIGTERM (exit -15), 1 killed by SIGKILL (exit -9) (interrupted)" in err, err
    assert not pids_with(run_id)


def test_vform_kill_usr2_has_a_robot_write_where_its_threads_are_even_while_it_connects_and_ps_lists_it(
        vform, env, tmp_path):
    """vform kill --signal USR2: the robot writes its threads' stacks on its stderr (vform robots passes its robots'
    on as its own) and goes on. Asked while in its Zenoh open with no router to reach (it waits up to --wait-world
    there), it answers too: there the signal's default ended it before, and vform kill refused to send it.
    vform ps lists the group, its two robots up; vform kill world says a group has no world."""
    source = ROOT / "agent" / "process.py"
    line = next(n for n, text in enumerate(source.read_text().splitlines(), 1) if "session = zenoh.open(" in text)
    in_its_open = f'File "{source}", line {line} in run'
    at, run_id = f"tcp/127.0.0.1:{free_port()}", f"rbs{free_port()}"
    err = tmp_path / "robots.err"
    with open(err, "w") as f:
        p = subprocess.Popen([*vform, "robots", "0-1", "--runs-dir", str(tmp_path / "runs"), "--", "--connect", at,
                              "--run-id", run_id, "--wait-world", "60"], stderr=f, env=env)
    asked = []

    def answered_in_its_open() -> bool:  # asked again until it is past its imports (it writes where it is each time)
        asked.append(subprocess.run([*vform, "kill", "0", "--signal", "USR2", "--runs-dir", str(tmp_path / "runs")],
                                    capture_output=True, text=True, env=env, timeout=30))
        return in_its_open in err.read_text()

    with killed_if_left(p):
        ours = f"--run-id {run_id}"
        assert wait_until(lambda: len(pids_with(ours)) == 3 and list(tmp_path.glob("runs/*/pids.json")), 30)
        folder = next(tmp_path.glob("runs/*/pids.json")).parent
        pid = json.loads((folder / "pids.json").read_text())["pids"]["robot-0"]
        assert wait_until(answered_in_its_open, 30, step_s=0.5), (asked[-1:], err.read_text())
        assert (f"SIGUSR2 to robot 0 (pid {pid}) of run {run_id} ({folder}): its threads' stacks go to the stderr "
                f"of its vform robots (pid {p.pid})") in asked[-1].stdout, asked[-1]
        time.sleep(0.3)
        assert len(pids_with(ours)) == 3  # both robots (and vform robots) go on
        listed = subprocess.run([*vform, "ps", "--runs-dir", str(tmp_path / "runs")], capture_output=True,
                                text=True, env=env, timeout=30)
        header, row = listed.stdout.splitlines()  # a vform robots' folder: no scenario, world or logger
        assert header.split()[:3] == ["RUN", "STARTED", "BY"], listed.stdout
        assert row.split() == [run_id, "vform", "robots", str(p.pid), *"------", "2", "of", "2", "-", "-",
                               str(folder)], listed.stdout
        nothing = subprocess.run([*vform, "kill", "world", "--runs-dir", str(tmp_path / "runs")],
                                 capture_output=True, text=True, env=env, timeout=30)
        assert nothing.returncode == 1 and (f"run {run_id} ({folder}) has no world started on this host: vform "
                                            "robots starts robots only") in nothing.stderr, nothing
        who = subprocess.run([*vform, "kill", "leader", "--runs-dir", str(tmp_path / "runs")],
                             capture_output=True, text=True, env=env, timeout=30)
        assert who.returncode == 1 and (f"no robot of run {run_id} that vform robots started on this host says it "
                                        "leads") in who.stderr, who  # robot 0 says so once it has its world
        p.send_signal(signal.SIGINT)
        p.communicate(timeout=30)
    assert not pids_with(run_id)


def test_vform_kill_does_not_send_usr2_to_a_robot_whose_start_has_not_set_its_handler(vform, env, tmp_path):
    """Python's start and the first import come before a robot's handler for SIGUSR2, and the signal's default
    would end it there: vform kill does not send it, and says so. The robot here is a process with its command
    line and no handler, listed as a run's robot 0."""
    run_id = f"rbs{free_port()}"
    bare = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)", "--id", "0", "--run-id", run_id])
    folder = tmp_path / "runs" / run_id
    folder.mkdir(parents=True)
    (folder / "pids.json").write_text(json.dumps({"launcher": os.getpid(), "run_id": run_id,
                                                  "pids": {"robot-0": bare.pid}}))
    try:
        asked = subprocess.run([*vform, "kill", "0", "--signal", "USR2", "--runs-dir", str(tmp_path / "runs")],
                               capture_output=True, text=True, env=env, timeout=30)
        assert asked.returncode == 1, asked
        assert (f"robot 0 (pid {bare.pid}) of run {run_id} is still starting, with no SIGUSR2 handler yet: not "
                "signalled") in asked.stderr, asked.stderr
        time.sleep(0.3)
        assert bare.poll() is None
    finally:
        bare.kill()
        bare.wait()


def test_vform_kill_finds_a_robot_in_whichever_robots_group_of_its_run_runs_it_and_asks_which_run_when_two_go(
        vform, env, tmp_path):
    """Robots of one run started by two vform robots on this host have a folder each: vform kill looked only in the
    newest, and said a robot of the other "is not running". --run RUN_ID found neither (they are RUN_ID-robots-PID).
    And with two runs going, it picked the newest without a word."""
    run_id, other = f"rbg{free_port()}", f"rbo{free_port()}"

    def robots(ids: str, rid: str) -> subprocess.Popen:
        return subprocess.Popen([*vform, "robots", ids, "--runs-dir", str(tmp_path), "--", "--connect",
                                 f"tcp/127.0.0.1:{free_port()}", "--run-id", rid, "--wait-world", "60"],
                                stderr=subprocess.DEVNULL, env=env)

    def kill(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([*vform, "kill", *args, "--runs-dir", str(tmp_path)], capture_output=True, text=True,
                              env=env, timeout=30)

    groups = [robots("0-2", run_id), robots("3-5", run_id)]
    try:
        ours = f"--run-id {run_id}"
        assert wait_until(lambda: len(pids_with(ours)) == 8 and len(list(tmp_path.glob("*/pids.json"))) == 2, 30)
        first, second = kill("1"), kill("4")
        assert first.returncode == 0 and "SIGKILL to robot 1" in first.stdout, first.stderr
        assert second.returncode == 0 and "SIGKILL to robot 4" in second.stdout, second.stderr
        assert f"of run {run_id} ({tmp_path / run_id}-robots-" in second.stdout  # the run, and the group's folder
        by_id = kill("2", "5", "--run", run_id)
        assert by_id.returncode == 0 and by_id.stdout.count("SIGKILL to robot") == 2, by_id.stderr
        assert wait_until(lambda: len(pids_with(ours)) == 4, 10)
        groups.append(robots("0", other))
        assert wait_until(lambda: len(list(tmp_path.glob("*/pids.json"))) == 3, 30)
        which = kill("0")
        assert which.returncode == 2 and "2 runs are going" in which.stderr and run_id in which.stderr, which.stderr
        assert other in which.stderr and "--run RUN_ID" in which.stderr
        gone = kill("9", "--run", run_id)
        assert gone.returncode == 1 and (f"robot 9 of run {run_id} was not started on this host (vform robots "
                                         "started robots 0-5 here): signal it on the host that runs it") in gone.stderr
        ended = kill("1", "--run", run_id)  # started here, and killed above
        assert ended.returncode == 1 and f"robot 1 of run {run_id} (" in ended.stderr, ended.stderr
        assert "is not running" in ended.stderr
    finally:
        for g in groups:
            g.send_signal(signal.SIGINT)
        for g in groups:
            try:
                g.wait(timeout=30)
            except subprocess.TimeoutExpired:
                g.kill()
                g.wait()
    assert not pids_with(run_id) and not pids_with(other)


def test_vform_kill_leader_on_a_host_of_robots_only_signals_the_robot_of_theirs_that_says_it_leads(
        vform, env, tmp_path):
    """A run over several hosts has no vform run: its world runs alone, and the robots' hosts have no status file.
    There each robot says whether it leads in its group's folder, and vform kill leader signals the one that does:
    robot 0 first, then the heir that took over, in whichever group it runs; vform ps names it in its group's row.
    vform kill leader there said to run it on the world's host, which had no vform run folder either."""
    from tests.test_faults import FIVE

    scen = tmp_path / "five.toml"
    scen.write_text(FIVE)
    port = free_port()
    run_id, ep = f"rbl{port}", f"tcp/127.0.0.1:{port}"
    status, summary, runs = tmp_path / "status.json", tmp_path / "summary.json", tmp_path / "runs"

    def vform_out(*argv: str) -> subprocess.CompletedProcess:
        return subprocess.run([*vform, *argv, "--runs-dir", str(runs)], capture_output=True, text=True, env=env,
                              timeout=30)

    world = subprocess.Popen([sys.executable, "-m", "world", str(scen), "--listen", ep, "--run-id", run_id, "--quiet",
                              "--run-past-formation", "--duration", "190", "--status-out", str(status),
                              "--summary-out", str(summary)], env=env)
    groups = [subprocess.Popen([*vform, "robots", ids, "--runs-dir", str(runs), "--", "--connect", ep, "--run-id",
                                run_id], stderr=subprocess.DEVNULL, env=env) for ids in ("0-2", "3-4")]
    try:
        assert wait_until(lambda: status.exists() and json.loads(status.read_text())["time_s"] >= 10.0, 120)
        first = vform_out("kill", "leader")
        assert first.returncode == 0 and "SIGKILL to robot 0 (the leader) (pid" in first.stdout, first

        def heir() -> int | None:
            return next((r["leader"] for r in json.loads(vform_out("ps", "--json").stdout) if r["leader"] is not None),
                        None)

        assert wait_until(lambda: heir() is not None, 60, step_s=0.2)
        second = vform_out("kill", "leader")  # the heir vform ps named, or a lower id also saying it leads just now
        took_over = re.search(r"SIGKILL to robot (\d) \(the leader\) \(pid", second.stdout)
        assert second.returncode == 0 and took_over and took_over[1] != "0", second
        took_over = int(took_over[1])
        assert world.wait(timeout=240) == 0
        for g in groups:
            g.wait(timeout=60)
    finally:
        for p in (world, *groups):
            if p.poll() is None:
                p.kill()
                p.wait()
    died = [d["text"] for d in json.loads(summary.read_text())["disturbances"] if d["kind"] == "died"]
    assert len(died) == 2 and "robot 0" in died[0] and f"robot {took_over}" in died[1], died
    assert not pids_with(run_id)


def test_a_world_alone_is_listed_by_vform_ps_on_its_host_and_vform_kill_finds_it_there(vform, env, tmp_path):
    """vform world on a host of its own writes its pid and status into runs/RUN_ID-world-PID/: vform ps lists the run
    (its sim time, who leads, the robots alive), vform kill asks the world there, and vform kill leader names the
    robot leading and says it runs on another host. The folder goes with the world. Before, a world alone was
    "no run going" to both."""
    from tests.test_faults import FIVE

    scen = tmp_path / "five.toml"
    scen.write_text(FIVE)
    port = free_port()
    run_id, ep = f"rbw{port}", f"tcp/127.0.0.1:{port}"

    def vform_out(*argv: str) -> subprocess.CompletedProcess:
        return subprocess.run([*vform, *argv, "--runs-dir", str(tmp_path / "runs")], capture_output=True, text=True,
                              env=env, timeout=30)

    err, out = tmp_path / "world.err", tmp_path / "world.out"
    with open(err, "w") as f, open(out, "w") as o:  # in tmp_path: its runs/ there
        world = subprocess.Popen([*vform, "world", "--", str(scen), "--listen", ep, "--run-id", run_id,
                                  "--run-past-formation", "--duration", "190", "--quiet"], stdout=o, stderr=f,
                                 env=env, cwd=tmp_path)
    # the robots on "another host": their folder is elsewhere
    robots = subprocess.Popen([*vform, "robots", "0-4", "--runs-dir", str(tmp_path / "elsewhere"), "--", "--connect",
                               ep, "--run-id", run_id], stderr=subprocess.DEVNULL, env=env)
    folder = tmp_path / "runs" / f"{run_id}-world-{world.pid}"
    try:
        assert wait_until(lambda: (folder / "status.json").exists(), 60), err.read_text()
        [row] = json.loads(vform_out("ps", "--json").stdout)
        assert row["started_by"] == "vform world" and row["world"] and row["folder"] == str(folder), row
        assert row["scenario"] == str(scen) and row["leader"] == 0 and row["robots_up"] == 5, row
        asked = vform_out("kill", "world", "--signal", "USR2")
        assert asked.returncode == 0 and (f"SIGUSR2 to the world (pid {world.pid}) of run {run_id} ({folder}) at t = "
                                          in asked.stdout), asked
        assert f"its threads' stacks go to the stderr of its vform world (pid {world.pid})" in asked.stdout
        assert wait_until(lambda: "(most recent call first)" in err.read_text(), 5)
        leader = vform_out("kill", "leader")
        assert leader.returncode == 1 and (f"robot 0 (the leader) of run {run_id} was not started on this host (no "
                                           "robot of it runs here): signal it on the host that runs it"
                                           in leader.stderr), leader
        assert world.wait(timeout=240) == 0 and robots.wait(timeout=60) == 0
    finally:
        for p in (world, robots):
            if p.poll() is None:
                p.kill()
                p.wait()
    assert not folder.exists()  # gone with the world
    assert not pids_with(run_id)
    # its summary, as vform run prints its own (it printed none without --json)
    said = out.read_text()
    assert said.startswith(f"scenario {scen.stem}  seed 0  robots 5  mode lockstep") and (
        "\n  simulated      190.0 s (to --duration) in " in said) and "\n  code           " in said, said


def test_a_world_alone_prints_the_summary_it_wrote_and_not_one_left_from_before(tmp_path, capsys):
    """vform world prints its summary at its end, from its --summary-out when given: a file there from an earlier
    run, which this world did not write (no robots came), is not printed as this run's."""
    from deploy.world_alone import summed_up

    with summed_up(["obstacles", "--json"]) as rest:
        assert rest == ["obstacles", "--json"]  # the world prints its JSON itself
    with summed_up(["obstacles"]) as rest:
        assert rest[:2] == ["obstacles", "--summary-out"]  # a file of its own, in a folder gone after
        summary, _ = run_inproc(load_scenario("obstacles"), 0, duration_s=2.0)
        Path(rest[2]).write_text(json.dumps(summary))
    assert capsys.readouterr().out.startswith("scenario obstacles  seed 0  robots 7  mode inproc")
    assert not Path(rest[2]).exists()
    old = tmp_path / "s.json"
    old.write_text(json.dumps(summary))
    with summed_up(["obstacles", "--summary-out", str(old)]) as rest:
        assert rest == ["obstacles", "--summary-out", str(old)]  # the world ended before writing it
    assert capsys.readouterr().out == ""
    with summed_up(["obstacles", "--summary-out", str(old)]):
        time.sleep(0.05)  # past a tick of the file system's clock (a world runs for seconds), and then written anew
        old.write_text(json.dumps({**summary, "seed": 5}))
    assert capsys.readouterr().out.startswith("scenario obstacles  seed 5")


def test_a_world_alone_clears_the_temporary_folders_of_worlds_killed_before_it(tmp_path, monkeypatch):
    """A world alone killed (vform kill world: SIGKILL), or ended at once, left its summary's temporary folder: two
    of them in /tmp after each make test. The next world alone removes those whose world is gone."""
    from deploy.world_alone import summed_up

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    ended = subprocess.Popen([sys.executable, "-c", ""])
    ended.wait()
    killed = tmp_path / f"vform-world-{ended.pid}-k1ll3d"
    killed.mkdir()
    (killed / "summary.json").write_text("{}")
    going = tmp_path / f"vform-world-{os.getppid()}-g01ng"  # a world alive
    going.mkdir()
    not_a_world = tmp_path / "vform-world-notes-1"
    not_a_world.mkdir()
    with summed_up(["obstacles"]) as rest:
        own = Path(rest[2]).parent
        assert own.name.startswith(f"vform-world-{os.getpid()}-")
        assert not killed.exists() and going.exists() and not_a_world.exists()
    assert not own.exists()


def test_a_world_alone_given_options_its_parser_refuses_or_a_folder_it_cannot_write_runs_as_it_would(tmp_path,
                                                                                                     capsys):
    from deploy.world_alone import listed

    with listed(["obstacles", "--seed", "x"], str(tmp_path / "runs")) as rest:
        assert rest == ["obstacles", "--seed", "x"]  # the world's own parser says what is wrong
    assert not (tmp_path / "runs").exists()
    status = tmp_path / "mine.json"
    with listed(["obstacles", "--run-id", "r1", "--status-out", str(status)], str(tmp_path / "runs")) as rest:
        [folder] = (tmp_path / "runs").iterdir()
        assert rest == ["obstacles", "--run-id", "r1", "--status-out", str(status)]  # its own, linked in the folder
        assert (folder / "status.json").resolve() == status.resolve() and folder.name.startswith("r1-world-")
    assert not folder.exists()
    (tmp_path / "file").write_text("")
    with listed(["obstacles"], str(tmp_path / "file")) as rest:
        assert rest == ["obstacles"]
    assert "cannot write" in capsys.readouterr().err
    # a world alone ended at once (os._exit skips every finally) left its folder: the next one removes it
    ended = subprocess.Popen(["true"])
    ended.wait()
    for name, by in (("r0-world-1", "vform world"), ("r0-world-2", "vform robots"), ("r0-world-3", "vform world")):
        (tmp_path / "runs" / name).mkdir(parents=True)
        launcher = os.getpid() if name.endswith("3") else ended.pid  # the third still going
        (tmp_path / "runs" / name / "pids.json").write_text(json.dumps({"started_by": by, "launcher": launcher}))
    with listed(["obstacles", "--run-id", "r2"], str(tmp_path / "runs")):
        left = sorted(f.name for f in (tmp_path / "runs").iterdir())
        assert left[:2] == ["r0-world-2", "r0-world-3"] and left[2].startswith("r2-world-") and len(left) == 3


def test_vform_kill_logger_beside_a_world_alone_and_a_robots_group_says_the_world_runs_alone(tmp_path, capsys):
    """With a world alone and a group of robots of one run on a host, a logger asked for is named missing by the world's
    folder, not by whichever folder came first."""
    from deploy.cli import main

    me = os.getpid()
    for name, pids in (("r9-robots-1", {"robot-0": me}), ("r9-world-2", {"world": me})):
        (tmp_path / name).mkdir()
        (tmp_path / name / "pids.json").write_text(json.dumps({"run_id": "r9", "launcher": me, "pids": pids,
                                                               **({"started_by": "vform world"} if "world" in pids
                                                                  else {})}))
    assert main(["kill", "logger", "--runs-dir", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert (f"vform kill: run r9 ({tmp_path / 'r9-world-2'}) has no logger started on this host: vform world starts "
            "the world alone") in err, err


def test_vform_kill_leader_where_no_robot_of_this_host_says_it_leads_signals_nobody_and_says_why(tmp_path, capsys):
    """A vform robots' folder whose robots do not lead (the leader on another host, or none leading yet after a
    death), or whose leader's file outlived its process (killed while it led): nobody is signalled."""
    from deploy.cli import main

    folder = tmp_path / f"r7-robots-{os.getpid()}"
    folder.mkdir()
    (folder / "pids.json").write_text(json.dumps({"run_id": "r7", "launcher": os.getpid(),
                                                  "pids": {"robot-0": os.getpid(), "robot-3": os.getpid()}}))
    (folder / "robot-0.leads").touch()  # this process does not run as robot 0: its file is a dead leader's
    assert main(["kill", "leader", "--runs-dir", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert ("vform kill: no robot of run r7 that vform robots started on this host says it leads: the leader runs on "
            "another host (vform kill leader there), or it died and no heir has said it leads yet") in err, err


def test_robot_options_are_checked_once_before_any_robot_starts(vform, env, tmp_path):
    """Among them, that each robot has a certificate in a --tls folder holding only robots' own (vform certs
    --robots, copied to a robots' host), and that it is its own (a folder renamed: the robot checks only the name)."""
    import shutil

    from deploy.certs import make_certs

    runs, tls = tmp_path / "runs", tmp_path / "tls"
    make_certs(str(tmp_path / "all"), [], days=1, robots=[0, 1])
    shutil.copytree(tmp_path / "all" / "robot-1", tls / "robot-1")
    shutil.copytree(tmp_path / "all" / "robot-1", tmp_path / "renamed" / "robot-0")  # robot 1's, renamed
    tls_only_1 = ["--connect", "tls/127.0.0.1:1", "--tls", str(tls)]
    renamed = ["--connect", "tls/127.0.0.1:1", "--tls", str(tmp_path / "renamed")]
    for args, says in ((["0-1", "--connect", "x"], "the robots' options go after '--'"),
                       (["0-1", "--", "--id", "3"], "give the ids before '--'"),
                       (["0-1", "--", "--leads-file", "x"], "give no --leads-file: vform robots gives each robot"),
                       (["0-1", "--", "--wait-world", "-1"], "argument --wait-world: must be > 0 seconds"),
                       (["0-1", "--", "--connect", "tcp/h"], "--connect tcp/h: expected PROTOCOL/HOST:PORT"),
                       (["0-1", "--", *tls_only_1], f"--tls {tls}: no robot-0/ (it holds the certificates of robots 1"),
                       (["0", "--", *renamed], "robot-0: holds the certificate of 'vformation robot 1', not "
                        "'vformation robot 0'"),
                       # 0-99999 for 0-99 started 4,300 robots in ten minutes before this check
                       (["0-9999999", "--", "--connect", "tcp/127.0.0.1:1"],
                        "IDS: 10000000 robot processes need about 195312.5 GiB of memory (20 MiB each)")):
        out = subprocess.run([*vform, "robots", *args, "--runs-dir", str(runs)] if "--" not in args else
                             [*vform, "robots", "--runs-dir", str(runs), *args], capture_output=True, text=True,
                             env=env, timeout=30)
        assert out.returncode == 2 and says in out.stderr, out.stderr
        assert "robot processes of run" not in out.stderr and not runs.exists()


def test_a_signal_while_the_robots_start_stops_the_start(tmp_path, monkeypatch):
    """A SIGTERM as the third robot starts: no more start, and the three are stopped. Before, every robot given was
    started first (with 0-99999 for 0-99: for minutes, while SIGTERMs were noted and nothing more)."""
    import os

    from deploy.launcher import Swarm
    from deploy.robots import run_robots

    spawn, said = Swarm.spawn, []

    def spawn_then_signal(self, name, argv, **kw):
        p = spawn(self, name, argv, **kw)
        if len(self.procs) == 3:
            os.kill(os.getpid(), signal.SIGTERM)
        return p

    monkeypatch.setattr(Swarm, "spawn", spawn_then_signal)
    run_id = f"rbs{free_port()}"
    rc = run_robots(list(range(50)), ["--", "--connect", f"tcp/127.0.0.1:{free_port()}", "--run-id", run_id,
                                      "--wait-world", "60"], str(tmp_path), log=said.append)
    assert rc == 130, said
    assert said[0].startswith("vform robots: 3 robot processes of run"), said
    assert said[1].startswith("vform robots: 3 robots: ") and said[1].endswith("(interrupted)"), said
    assert not pids_with(run_id)


def test_a_world_says_how_robots_join_it():
    import socket

    from agent.access import Access
    from world.process import join_hint

    assert join_hint(["tcp/127.0.0.1:7447"], 7, "demo", Access()) == (
        "world: robots join with: vform robots 0-6 -- --connect tcp/127.0.0.1:7447 --run-id demo")
    assert join_hint(["tcp/127.0.0.1:7447", "tcp/0.0.0.0:7448"], 7, "demo", Access()) == (
        f"world: robots join with: vform robots 0-6 -- --connect tcp/{socket.gethostname()}:7448 --run-id demo")
    assert join_hint(["tls/10.0.0.5:7447"], 201, "my run", Access("/s", "/tls")) == (
        "world: robots join with: vform robots 0-200 -- --connect tls/10.0.0.5:7447 --run-id 'my run' "
        "--secret-file /s --tls /tls")


def test_a_child_whose_parent_died_before_it_asked_to_die_with_it_ends_at_once():
    """Linux sends the parent-death signal only if the parent dies after the ask: a robot started by a stats worker
    killed between the fork and the ask stayed, waiting for its world (one full test run's leftover). The ask now
    looks at who its parent is."""
    import os

    from deploy.launcher import die_with_parent

    orphan = subprocess.Popen(["sleep", "30"], preexec_fn=lambda: die_with_parent(-1))  # no process is its parent
    assert orphan.wait(timeout=10) == 1
    parent = os.getpid()
    child = subprocess.Popen(["sleep", "30"], preexec_fn=lambda: die_with_parent(parent))
    try:
        with pytest.raises(subprocess.TimeoutExpired):
            child.wait(timeout=0.5)  # its parent is there: it runs
    finally:
        child.kill()
        child.wait()


@pytest.mark.parametrize("scheme", ["tcp", "tls", "secret"])
def test_a_world_and_its_robots_on_two_routers_of_their_own_equal_the_in_process_run(vform, env, tmp_path, scheme):
    """The world hosts no router (vform world --connect): it joins router A, the robots join router B, linked to A
    (vform router), as on sites with routers of their own. The lockstep run is the in-process one; Ctrl-C ends
    each router. Over TLS the robots hold certificates of their own, which router B checks them against; the link
    between the routers shows the world's. With a secret file (plain TCP) router B signs in to router A."""
    from tests.test_scenarios import STRAIGHT
    from world.engine import run_inproc
    from world.scenario import load_scenario

    scen = tmp_path / "straight.toml"
    scen.write_text(STRAIGHT)
    a, b = (f"{'tls' if scheme == 'tls' else 'tcp'}/127.0.0.1:{free_port()}" for _ in range(2))
    tls = []  # the access options of every process
    if scheme == "tls":
        from deploy.certs import make_certs

        make_certs(str(tmp_path / "tls"), [], days=1, robots=[0, 1, 2])
        tls = ["--tls", str(tmp_path / "tls")]
    elif scheme == "secret":
        (tmp_path / "secret").write_text("swarm:pw\n")
        tls = ["--secret-file", str(tmp_path / "secret")]
    run_id, summary = f"two{free_port()}", tmp_path / "summary.json"
    routers = [subprocess.Popen([*vform, "router", "--listen", a, *tls], stderr=subprocess.PIPE, text=True, env=env)]
    routers.append(subprocess.Popen([*vform, "router", "--listen", b, "--connect", b, "--connect", a, *tls],
                                    stderr=subprocess.PIPE, text=True, env=env))  # the fleet's list, itself in it
    world = None
    try:
        world = subprocess.Popen([sys.executable, "-m", "world", str(scen), "--connect", a, "--run-id", run_id,
                                  "--quiet", "--summary-out", str(summary), *tls], env=env)
        robots = subprocess.run([*vform, "robots", "0-2", "--runs-dir", str(tmp_path), "--", "--connect", b,
                                 "--run-id", run_id, *tls], capture_output=True, text=True, env=env, timeout=120)
        assert robots.returncode == 0, robots.stderr
        assert world.wait(timeout=60) == 0
        for r in routers:
            r.send_signal(signal.SIGINT)
            assert r.wait(timeout=20) == 0 and "vform router: closed" in (said := r.communicate()[1])
            assert ("robots 0-2 have identities of their own" in said) == (scheme == "tls")
        assert f"--connect {b} is this router's own --listen: left out" in said and f"linked to {a} (Ctrl-C" in said
    finally:
        for p in (world, *routers):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
    ref, _ = run_inproc(load_scenario(str(scen)), 0)
    s = json.loads(summary.read_text())
    assert s["success"] and s["final_poses"] == ref["final_poses"] and s["formed_at_s"] == ref["formed_at_s"]


def test_the_robots_exit_codes_are_the_robot_process_s():
    """vform robots names them without importing the robot process (and Zenoh with it) for every vform command."""
    import agent.process as robot
    import deploy.robots as robots

    for name in ("EXIT_OK", "EXIT_FAILED", "EXIT_BAD_SETUP", "EXIT_NO_WORLD", "EXIT_WORLD_GONE", "EXIT_INTERRUPTED"):
        assert getattr(robots, name) == getattr(robot, name), name


def test_a_router_linked_to_its_own_endpoint_is_refused(capsys):
    """vform router --listen X --connect X linked to itself, said "linked to X", and was linked to nothing else."""
    from deploy.cli import main
    from deploy.router import links_to_itself

    assert links_to_itself(["tcp/127.0.0.1:7447"], ["tcp/127.0.0.1:7447"]) == ["tcp/127.0.0.1:7447"]
    assert links_to_itself(["tcp/0.0.0.0:7447"], ["tcp/10.0.0.2:7447", "tcp/localhost:7447"]) == ["tcp/localhost:7447"]
    assert links_to_itself(["tls/[::]:7447"], ["tls/[::1]:7447?a=b#iface=lo"]) == ["tls/[::1]:7447?a=b#iface=lo"]
    assert links_to_itself(["tcp/localhost:7447"], ["tcp/127.0.0.1:7447"]) == ["tcp/127.0.0.1:7447"]  # one address
    assert links_to_itself(["tcp/0.0.0.0:7447"], ["tcp/[::1]:7447"]) == []  # IPv4's wildcard does not answer on IPv6
    for other in ("tcp/127.0.0.1:7448", "tls/127.0.0.1:7447", "tcp/10.0.0.2:7447", "tcp/nosuch.invalid:7447"):
        assert links_to_itself(["tcp/127.0.0.1:7447"], [other]) == []  # another port, scheme, host, no host
    assert main(["router", "--listen", "tcp/0.0.0.0:7447", "--connect", "tcp/127.0.0.1:7447"]) == 2
    assert capsys.readouterr().err == ("vform router: error: --connect tcp/127.0.0.1:7447 is this router's own "
                                       "--listen: give another router's endpoint\n")


def test_a_router_listening_on_all_interfaces_knows_its_host_s_other_addresses():
    """Listening on 0.0.0.0, a router is reached at each of its host's addresses, not at loopback's alone."""
    from deploy.router import links_to_itself

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:  # a UDP connect sends nothing: the route's
        try:                                                            # source address is this host's
            probe.connect(("192.0.2.1", 9))
            lan = probe.getsockname()[0]
        except OSError:
            lan = "127.0.0.1"
    if lan.startswith("127."):
        pytest.skip("this host has no address but loopback")
    assert links_to_itself(["tcp/0.0.0.0:7447"], [f"tcp/{lan}:7447"]) == [f"tcp/{lan}:7447"]
    assert links_to_itself([f"tcp/{lan}:7447"], [f"tcp/{lan}:7447", "tcp/127.0.0.1:7447"]) == [f"tcp/{lan}:7447"]

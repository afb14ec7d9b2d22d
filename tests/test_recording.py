"""Recordings: written, read back with Rerun's own reader, recomputed, cut short."""

import json
import os
import signal
import struct
import subprocess
import sys
import time

import numpy as np
import pytest

from deploy.launcher import free_port, sim_status
from tests.procs import pid_alive, pids_with, wait_until
from tests.test_scenarios import STRAIGHT, STRAIGHT_TURN
from viz.live import live_url, saving_viewer, viewer_missing
from viz.report import (
    _ROBOT_COLUMNS,
    VIEWER_ONLY,
    _cells,
    _column_rows,
    read_recording,
    recorded_trail,
    report,
    whole_messages_bytes,
)
from viz.ticks import ranges_text
from viz.view import rerun_exe
from world.fingerprint import code_fingerprint, scenario_id


def _message_at(data: bytes, offset: int) -> tuple[int, int]:
    """(start, body length) of the message of an .rrd file's bytes that holds offset: a 12-byte file header, then
    messages of a 16-byte header (kind, body length) and a body."""
    start = 12
    while True:
        length = struct.unpack_from("<QQ", data, start)[1]
        if start + 16 + length > offset:
            return start, length
        start += 16 + length


def _entities(chunks):
    out = {}
    for c in chunks:
        out.setdefault(str(c.entity_path), []).append(c)
    return out


def test_inprocess_recording_read_back_entity_by_entity(vform, env, tmp_path):
    rrd = tmp_path / "sim.rrd"
    subprocess.run([*vform, "sim", "obstacles", "--seed", "1", "--duration", "20", "--record", str(rrd)],
                   check=True, capture_output=True, env=env, timeout=180)
    chunks, cut_short, _ = read_recording(str(rrd))
    assert not cut_short
    ents = _entities(chunks)
    for name in ("/world/robots", "/world/headings", "/world/links", "/world/trails", "/world/fov",
                 "/metrics/in_slot", "/metrics/contacts", "/metrics/alive", "/metrics/formed",
                 "/metrics/e_l_over_l_d", "/metrics/fsm/form", "/world/obstacles/rects", "/world/obstacles/circles",
                 "/world/scenario"):
        assert name in ents, name
    assert all(c.is_static for c in ents["/world/obstacles/rects"])
    rows, points = 0, set()
    for c in ents["/world/robots"]:
        rb = c.to_record_batch()
        assert {"tick", "sim_time"} <= set(rb.schema.names)  # both timelines
        rows += rb.num_rows
        points |= {len(p) for p in rb.column("Points2D:positions").to_pylist()}
    assert rows == 201  # ticks 0..200 of a 20 s run at T = 0.1 s
    assert points == {7}  # one batched Points2D of all robots per tick
    circles = ents["/world/obstacles/circles"][0].to_record_batch().column("Points2D:positions").to_pylist()[0]
    rects = ents["/world/obstacles/rects"][0].to_record_batch()
    assert len(circles) == 3 and len(rects.column("Boxes2D:half_sizes").to_pylist()[0]) == 3 + 4  # + 4 walls
    # a report holds no chunk of the viewer's drawings (the trails alone were half of a `large` recording), and reads
    # every cell as the recording has it, as numpy arrays
    kept = _entities(read_recording(str(rrd), skip=VIEWER_ONLY)[0])
    assert set(kept) == set(ents) - set(VIEWER_ONLY)
    for entity, column in (("/world/robots", "Points2D:positions"), ("/world/robots", "Points2D:class_ids"),
                           ("/world/headings", "Arrows2D:vectors"), ("/robot_states", "v_mps")):
        for c in ents[entity]:
            col = c.to_record_batch().column(column)
            for part in (col, col.slice(1, 3)):  # a slice's offsets do not start at its values' start
                cells = _column_rows(part)
                assert all(isinstance(a, np.ndarray) for a in cells)
                assert [a.tolist() for a in cells] == part.to_pylist()
    # an entity's cells are read whole once per recording (a plot and a CSV of one report share them); a read of some
    # ticks is not kept, nor does it stand in for the whole
    kept_chunks = read_recording(str(rrd), skip=VIEWER_ONLY)[0]
    some = _cells(kept_chunks, "/world/robots", _ROBOT_COLUMNS, {3})
    whole = _cells(kept_chunks, "/world/robots", _ROBOT_COLUMNS)
    assert list(some) == [3] and len(whole) == 201
    assert _cells(kept_chunks, "/world/robots", _ROBOT_COLUMNS) is whole
    # a file that ends inside a message (its writer stopped mid-write) is read up to it: inside the log, or inside
    # its end (the footer), when all of the log is there
    full = report(str(rrd))
    cut = tmp_path / "cut.rrd"
    data = rrd.read_bytes()
    for keep in (0.3, 0.995):
        start, length = _message_at(data, int(len(data) * keep))
        cut.write_bytes(data[:start + 16 + length // 2])  # halfway into the message's body
        whole = whole_messages_bytes(str(cut))
        assert whole == start and whole_messages_bytes(str(rrd)) is None
        part = report(str(cut))  # the scenario is written first: a file cut early still has it
        assert part["cut_short"] and 0 < part["ticks"] <= full["ticks"]
        assert (part["ticks"] < full["ticks"]) == (keep < 0.5)
        assert part["notes"][0] == f"ends inside a message: read its first {whole:,} of {cut.stat().st_size:,} bytes"
        assert all("vform-report-" not in n for n in part["notes"])  # the copy read is not named
        # cut inside the message's 16-byte header, rerun's reader takes it as the end of the file (the CI's cut at a
        # fixed fraction once fell there): every whole message is read all the same, without the copy
        cut.write_bytes(data[:start + 7])
        inside_header = report(str(cut))
        assert inside_header["cut_short"] and inside_header["ticks"] == part["ticks"]
        assert not inside_header["notes"][0].startswith("ends inside a message"), inside_header["notes"]


@pytest.mark.parametrize("text", [STRAIGHT, STRAIGHT_TURN], ids=["straight", "with-a-turn"])
def test_report_equals_the_runs_own_summary(vform, env, tmp_path, text):
    """With a turn, the run is settled once the leader heads west (at 56.4 s), not at its 10 m: the report takes
    the world's metrics/settled (by the distance alone it said formed at 10.1 s where the run said 168.9 s)."""
    scen = tmp_path / "straight.toml"
    scen.write_text(text)
    port = free_port()
    out = subprocess.run([*vform, "run", str(scen), "--listen", f"tcp/127.0.0.1:{port}", "--run-id", "rep",
                          "--runs-dir", str(tmp_path), "--json", "--no-plot", "--set", "k_phi_per_s=0.4"],
                         capture_output=True, text=True, env=env, timeout=180)
    assert out.returncode == 0, out.stderr
    summary = json.loads((tmp_path / "rep" / "summary.json").read_text())
    assert summary["success"] and summary["variant"] == "default k_phi_per_s=0.4"  # the recording says what ran
    r = report(str(tmp_path / "rep" / "run.rrd"))
    for key in ("success", "formed_at_s", "first_formed_at_s", "contacts", "alive", "sim_time_s", "variant",
                "sensing_radius_m", "code", "scenario_id", "events", "disturbances"):
        assert r[key] == summary[key], key
    # what made it: this code, the file as it was (its content's hash), the command that ran it
    assert summary["code"] == code_fingerprint(processes=True) and summary["scenario_id"] == scenario_id(str(scen))
    assert summary["scenario_id"] != str(scen)
    assert summary["command"].startswith(f"vform run {scen} --listen")
    assert r["ticks"] == summary["ticks"] + 1 and not r["cut_short"]
    # a recording from before metrics/settled (made so with rerun's own filter) is settled by robot 0's distance
    # travelled: right on the straight, and said to be a guess on a route
    old = tmp_path / "old.rrd"
    subprocess.run([rerun_exe(), "rrd", "filter", "--drop-entity", "/metrics/settled", "-o", str(old),
                    str(tmp_path / "rep" / "run.rrd")], check=True, capture_output=True, timeout=60)
    by_distance = report(str(old))
    guessed = any("no metrics/settled" in n for n in by_distance["notes"])
    assert guessed == (text == STRAIGHT_TURN)
    assert (by_distance["formed_at_s"] == summary["formed_at_s"]) == (text == STRAIGHT)
    # the trajectories drawn from it (vform report --plot) end at the run's final poses (float32 in the file), each
    # follower linked to the leader
    trail, parts, alive, targets = recorded_trail(read_recording(str(tmp_path / "rep" / "run.rrd"))[0])
    assert np.abs(trail[-1] - np.array([p[1:] for p in summary["final_poses"]])).max() < 1e-4
    assert targets.tolist() == [-1, 0, 0] and alive.all() and sorted(parts.tolist()) == [1, 2, 3]
    out = subprocess.run([*vform, "report", str(tmp_path / "rep" / "run.rrd"), "--plot", str(tmp_path / "rep.png")],
                         capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0 and (tmp_path / "rep.png").stat().st_size > 10_000, out.stderr


def _run_doing_to_the_logger(vform, env, tmp_path, run_id: str, at_s: float, act, *args: str):
    """A run of 5 s, realtime (so that the run is still going when the act is done: in lockstep a fast machine ran
    straight past at_s, and a logger stopped at the end had everything already), unless args say otherwise; at
    sim time at_s, act(logger_pid, run_dir) is done to its logger. Returns the run's summary and its stderr."""
    scen = tmp_path / "straight.toml"
    scen.write_text(STRAIGHT)
    run_dir = tmp_path / run_id
    cmd = [*vform, "run", str(scen), "--listen", f"tcp/127.0.0.1:{free_port()}", "--run-id", run_id,
           "--runs-dir", str(tmp_path), "--mode", "realtime", "--duration", "5", "--json", "--no-plot", *args]
    run = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    logger = None
    try:
        assert wait_until(lambda: sim_status(run_dir / "status.json")[0] >= at_s, 120), "the run did not start"
        logger = json.loads((run_dir / "pids.json").read_text())["pids"]["logger"]
        act(logger, run_dir)
        out, err = run.communicate(timeout=120)
    finally:
        if logger is not None:
            try:
                os.kill(logger, signal.SIGCONT)
            except ProcessLookupError:
                pass
        if run.poll() is None:
            run.kill()
            run.wait()
    assert run.returncode == 0, err
    return json.loads(out), err


def _run_with_the_logger_stopped(vform, env, tmp_path, run_id: str, stop_at_s: float, after_end_s: float):
    """The logger SIGSTOPped at sim time stop_at_s and let go after_end_s after the world ended; returns the
    run's summary, its stderr and the recording's report."""
    def stop_then_go(logger, run_dir):
        os.kill(logger, signal.SIGSTOP)
        assert wait_until(lambda: (run_dir / "world-summary.json").exists(), 120), "the world did not end"
        time.sleep(after_end_s)
        os.kill(logger, signal.SIGCONT)

    summary, err = _run_doing_to_the_logger(vform, env, tmp_path, run_id, stop_at_s, stop_then_go)
    return summary, err, report(str(tmp_path / run_id / "run.rrd"))


def test_a_logger_behind_when_the_world_ends_still_records_every_tick(vform, env, tmp_path):
    """The launcher SIGTERMed the logger the moment the world ended, and the logger dropped what it had not
    written yet (a fresh clone's `make test` lost the last ticks this way). Here the logger is stopped for the
    run's last second, so it is behind when the world ends, and let go after (inside the 2 s lease: a logger
    hung longer is the next test): every tick must be there."""
    summary, err, r = _run_with_the_logger_stopped(vform, env, tmp_path, "behind", 4.0, 0.3)
    assert summary["ticks"] == 50
    assert r["ticks"] == summary["ticks"] + 1 == summary["recorded_ticks"], err
    assert summary["recording_missing"] == [] and "lacks ticks" not in err
    assert r["formed_at_s"] == summary["formed_at_s"] and r["sim_time_s"] == summary["sim_time_s"]


def test_a_logger_hung_past_the_lease_at_the_end_fills_in_every_tick(vform, env, tmp_path):
    """A logger hung past the router's lease (2 s) when the world ends: on waking, its session gives up on the
    link and what was queued for it (CI lost ticks 35-127 this way on a loaded machine). The world keeps its
    router up a while for it, and the logger, its link back, fills in what it missed from world/history."""
    summary, err, r = _run_with_the_logger_stopped(vform, env, tmp_path, "hung", 2.0, 2.5)
    assert summary["recorded_ticks"] == r["ticks"] == summary["ticks"] + 1, err
    assert summary["recording_missing"] == [] == r["missing_ticks"] and summary["processes_left"] == 0
    assert r["formed_at_s"] == summary["formed_at_s"] and "lacks ticks" not in err


@pytest.mark.parametrize("hung", ["the runs own", "the other"])
def test_a_logger_done_or_dead_does_not_end_the_wait_for_one_hung(vform, env, tmp_path, hung):
    """Someone records the run too (vform viz on another host, say). Either the other is done the moment the world
    ends while the run's own logger is hung past the lease, or the run's own is killed (the launcher tells the world
    it has exited) while the other is hung past the lease: the world must keep its router up for the one not done
    yet. A hung logger's token is gone as a dead one's is, and the world waited for neither once told of the
    death."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    observer = []

    def watch_then_hang(logger, run_dir):
        observer.append(subprocess.Popen([sys.executable, "-m", "viz", "--connect", ep, "--run-id", "two", "--save",
                                          str(tmp_path / "observer.rrd")], env=env, stderr=subprocess.PIPE, text=True))
        # up (its recording is made, and written to, once it reached the world), and recording
        rrd = tmp_path / "observer.rrd"
        assert wait_until(lambda: rrd.exists() and rrd.stat().st_size > 0, 30), "the second logger did not start"
        time.sleep(1.0)
        if hung == "the other":
            os.kill(logger, signal.SIGKILL)
            logger = observer[0].pid
        os.kill(logger, signal.SIGSTOP)
        assert wait_until(lambda: (run_dir / "world-summary.json").exists(), 120), "the world did not end"
        time.sleep(2.5)
        os.kill(logger, signal.SIGCONT)

    try:
        # 10 s, not 5: on a busy machine the second logger took more than the 4 s left to start, and the run's own had
        # ended and gone before it could be hung
        summary, err = _run_doing_to_the_logger(vform, env, tmp_path, "two", 1.0, watch_then_hang, "--listen", ep,
                                                "--duration", "10")
        assert observer[0].wait(timeout=30) == 0, observer[0].stderr.read()
    finally:
        for p in observer:
            if p.poll() is None:
                p.kill()
            p.communicate(timeout=10)  # reaped, its pipe closed
    seen = report(str(tmp_path / "observer.rrd"))
    assert seen["missing_ticks"] == [] and seen["ticks"] == summary["ticks"] + 1, err
    if hung == "the runs own":
        r = report(str(tmp_path / "two" / "run.rrd"))
        assert summary["recorded_ticks"] == r["ticks"] == summary["ticks"] + 1 and summary["recording_missing"] == []
        assert seen["formed_at_s"] == r["formed_at_s"]  # the other recording is whole too
    else:
        assert summary["recorded_ticks"] is None and "world: the logger's process has exited" in err, err


def test_a_logger_ends_its_recording_at_a_world_started_again_under_the_run_id(env, tmp_path):
    """Realtime, so the first world is at tick 20-odd when it is killed; the second, started at once on the same
    endpoint and run id, serves tick 0 on. A logger took its states for more of the same run: the recording
    went on past the first world's last tick with the second's. World states carry the world's number now."""
    ep, run_id, rrd = f"tcp/127.0.0.1:{free_port()}", "again", tmp_path / "again.rrd"
    status = tmp_path / "status.json"

    def world(*args):
        return subprocess.Popen([sys.executable, "-m", "world", "obstacles", "--listen", ep, "--run-id", run_id,
                                 "--mode", "realtime", "--quiet", *args], env=env, stderr=subprocess.DEVNULL)

    first, again = world("--status-out", str(status)), None
    robots = [subprocess.Popen([sys.executable, "-m", "agent", "--id", str(i), "--connect", ep, "--run-id", run_id],
                               env=env, stderr=subprocess.DEVNULL) for i in range(7)]
    logger = subprocess.Popen([sys.executable, "-m", "viz", "--connect", ep, "--run-id", run_id, "--save", str(rrd)],
                              env=env, stderr=subprocess.PIPE, text=True)
    try:
        assert wait_until(lambda: sim_status(status)[0] >= 2.0, 90), "the run did not start"
        os.kill(first.pid, signal.SIGKILL)
        first.wait(timeout=10)
        again = world("--duration", "8", "--wait-robots", "20")
        assert logger.wait(timeout=60) == 0
        err = logger.communicate(timeout=10)[1]
    finally:
        for p in (first, again, logger, *robots):
            if p is not None and p.poll() is None:
                p.kill()
            if p is not None:
                p.communicate(timeout=10)
    assert "a state of another world under this run id" in err, err
    r = report(str(rrd))
    assert 20 <= r["ticks"] < 60 and r["missing_ticks"] == [], r  # the first world's ticks, not the second's 81


def test_a_recording_that_lost_ticks_says_which(vform, env, tmp_path):
    """A logger hung past the lease until after the world (which waits 5 s for it) is gone: what it had not had
    is lost. The run is fine; its summary and stderr must say exactly which ticks the recording lacks."""
    def stop_past_the_world(logger, run_dir):
        os.kill(logger, signal.SIGSTOP)
        world = json.loads((run_dir / "pids.json").read_text())["pids"]["world"]
        assert wait_until(lambda: not pid_alive(world), 120), "the world did not end"
        os.kill(logger, signal.SIGCONT)

    summary, err = _run_doing_to_the_logger(vform, env, tmp_path, "lost", 2.0, stop_past_the_world)
    r = report(str(tmp_path / "lost" / "run.rrd"))
    assert summary["recorded_ticks"] == r["ticks"] and summary["processes_left"] == 0
    assert summary["recording_missing"] and summary["recording_missing"][-1][1] == summary["ticks"]
    lost = sum(b - a + 1 for a, b in summary["recording_missing"])
    assert r["ticks"] + lost == summary["ticks"] + 1
    assert f"lacks ticks {ranges_text(summary['recording_missing'])}" in err


def test_a_logger_hung_past_the_lease_mid_run_records_the_rest_of_it(vform, env, tmp_path):
    """Realtime, 12 s: the logger SIGSTOPped at 2 s for 3.5 s, past the router's 2 s lease, so its link drops and
    Zenoh brings it back. It took the world's token going with its link for the world's end, and stopped at the
    next half second without a state: here the world stalls for a second after. It must record the run to its
    last tick, and fill in its hang's ticks from the world's history."""
    def hang(logger, run_dir):
        os.kill(logger, signal.SIGSTOP)
        time.sleep(3.5)
        os.kill(logger, signal.SIGCONT)
        time.sleep(1.0)
        world = json.loads((run_dir / "pids.json").read_text())["pids"]["world"]
        os.kill(world, signal.SIGSTOP)
        time.sleep(1.0)  # inside the lease
        os.kill(world, signal.SIGCONT)

    summary, err = _run_doing_to_the_logger(vform, env, tmp_path, "mid", 2.0, hang,
                                            "--duration", "12", "--keep-going")
    r = report(str(tmp_path / "mid" / "run.rrd"))
    assert summary["sim_time_s"] >= 11.9 and r["last_tick"] == summary["ticks"], err
    assert summary["recorded_ticks"] == r["ticks"] == summary["ticks"] + 1  # the hang's ticks filled in
    assert summary["recording_missing"] == [] == r["missing_ticks"] and "lacks ticks" not in err


def test_a_run_whose_logger_died_says_its_recording_is_unaccounted_for(vform, env, tmp_path):
    # killed at any time it gives no account; killed mid-run (realtime: a fast machine's lockstep run was over before
    # the kill), the launcher's word reaches the world before its end
    summary, err = _run_doing_to_the_logger(vform, env, tmp_path, "died", 2.0,
                                            lambda logger, run_dir: os.kill(logger, signal.SIGKILL))
    assert summary["ticks"] == 50 and summary["processes_left"] == 0
    assert summary["recorded_ticks"] is None and "the logger gave no account of its recording" in err
    # the launcher told the world (SIGUSR1), which ended at once instead of keeping its router up 5 s for it
    assert "world: the logger's process has exited: not waiting for it" in err, err[-2000:]


def test_a_logger_hung_as_the_world_starts_ends_by_itself_with_the_scenario_in_its_file(env, tmp_path):
    """The world starts its clock once the logger's token is up. A logger SIGSTOPped the moment its token
    showed, past the 2 s lease (its link drops on waking): it declared the token before asking for the
    scenario, so its file could hold ticks and no scenario (`vform report` refuses it); and it never heard the
    world go (it had not asked for the world's token's history), so it waited for ever."""
    import threading

    import zenoh

    from agent.transport import client_config, keys

    scen = tmp_path / "straight.toml"
    scen.write_text(STRAIGHT)
    ep, run_id, rrd = f"tcp/127.0.0.1:{free_port()}", "early", tmp_path / "early.rrd"
    world = subprocess.Popen([sys.executable, "-m", "world", str(scen), "--listen", ep, "--run-id", run_id,
                              "--wait-logger", "--duration", "3", "--quiet"], env=env, stderr=subprocess.DEVNULL)
    procs = [world]
    session = None
    try:
        session = zenoh.open(client_config([ep]))
        up = threading.Event()
        sub = session.liveliness().declare_subscriber(keys(run_id)["logger_alive_all"], lambda s: up.set())
        logger = subprocess.Popen([sys.executable, "-m", "viz", "--connect", ep, "--run-id", run_id, "--save",
                                   str(rrd)], env=env, stderr=subprocess.DEVNULL)
        procs.append(logger)
        assert up.wait(60), "the logger's token did not show"
        logger.send_signal(signal.SIGSTOP)
        procs += [subprocess.Popen([sys.executable, "-m", "agent", "--id", str(i), "--connect", ep, "--run-id",
                                    run_id], env=env, stderr=subprocess.DEVNULL) for i in range(3)]
        time.sleep(3.0)  # past the 2 s lease
        logger.send_signal(signal.SIGCONT)
        for p in procs:
            p.wait(timeout=60)  # the logger too: it ends once the world is gone from its view
        sub.undeclare()
    finally:
        if session is not None:
            session.close()
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGCONT)
                p.kill()
                p.wait()
    chunks, _, _ = read_recording(str(rrd))
    assert "/world/scenario" in _entities(chunks)
    assert not pids_with(run_id)


def test_cut_short_recording_reads_with_a_warning(vform, env, tmp_path):
    port = free_port()
    run_id = f"cut{port}"
    ep = f"tcp/127.0.0.1:{port}"
    rrd = tmp_path / "cut.rrd"
    world = subprocess.Popen([sys.executable, "-m", "world", "obstacles", "--listen", ep, "--run-id", run_id,
                              "--wait-logger", "--quiet"], env=env, stderr=subprocess.DEVNULL)
    logger = subprocess.Popen([sys.executable, "-m", "viz", "--connect", ep, "--run-id", run_id, "--save", str(rrd)],
                              env=env, stderr=subprocess.DEVNULL)
    robots = [subprocess.Popen([sys.executable, "-m", "agent", "--id", str(i), "--connect", ep, "--run-id", run_id],
                               env=env, stderr=subprocess.DEVNULL) for i in range(7)]
    try:
        assert wait_until(lambda: rrd.exists() and rrd.stat().st_size > 200_000, 90), "recording did not grow"
        logger.send_signal(signal.SIGKILL)
        logger.wait(timeout=10)
        world.send_signal(signal.SIGUSR1)  # as vform run says so: a dead logger is not waited for (5 s)
    finally:
        for p in (world, *robots):
            p.terminate()
        for p in (world, *robots, logger):
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
    r = report(str(rrd))
    assert r["cut_short"] and r["ticks"] > 10
    out = subprocess.run([*vform, "report", str(rrd)], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0 and "cut short" in out.stderr
    assert "RerunWarning" not in out.stderr  # rerun's own warning of no footer is the report's note
    assert not pids_with(run_id)


def test_report_on_garbage_is_a_clear_error(vform, env, tmp_path):
    bad = tmp_path / "bad.rrd"
    bad.write_bytes(b"not a recording at all")
    out = subprocess.run([*vform, "report", str(bad)], capture_output=True, text=True, env=env, timeout=60)
    assert out.returncode == 2 and "bad.rrd" in out.stderr


def test_view_a_missing_file_or_one_that_is_no_recording(vform, env, tmp_path):
    not_rrd = tmp_path / "run.csv"
    not_rrd.write_text("tick,time_s\n")
    for path, says in (("nope.rrd", "no such recording"), (str(not_rrd), "not a Rerun recording")):
        out = subprocess.run([*vform, "view", path], capture_output=True, text=True, env=env, timeout=60)
        assert out.returncode == 2 and f"{path}: {says}" in out.stderr, out.stderr


def test_report_and_view_take_a_run_folder_for_its_recording(vform, env, tmp_path):
    """vform report RUN_DIR read the folder as a file ("Is a directory"), and vform view RUN_DIR was a traceback."""
    scen = tmp_path / "straight.toml"
    scen.write_text(STRAIGHT)
    (run := tmp_path / "run1").mkdir()
    subprocess.run([*vform, "sim", str(scen), "--duration", "5", "--record", str(run / "run.rrd")], check=True,
                   capture_output=True, env=env, timeout=120)
    said = [subprocess.run([*vform, "report", path, "--json"], capture_output=True, text=True, env=env, timeout=60)
            for path in (str(run), str(run / "run.rrd"))]
    assert said[0].returncode == 0 and json.loads(said[0].stdout) == json.loads(said[1].stdout), said[0].stderr
    (empty := tmp_path / "empty").mkdir()
    for command in ("report", "view"):
        out = subprocess.run([*vform, command, str(empty)], capture_output=True, text=True, env=env, timeout=60)
        assert out.returncode == 2, out.stderr
        assert f"vform: error: {empty}: a folder without a recording (run.rrd)" in out.stderr, out.stderr


def _interrupt(p: subprocess.Popen) -> None:
    """Ctrl-C a vform view, and make sure it is gone."""
    p.send_signal(signal.SIGINT)
    try:
        p.wait(timeout=20)
    finally:
        p.kill()


def test_web_viewer_serves_recordings_side_by_side_on_loopback(vform, env, tmp_path):
    """Two recordings in one viewer: a Rerun client of the served proxy gets both, each its own recording."""
    (tmp_path / "run1").mkdir()
    rrds = [tmp_path / "v0.rrd", tmp_path / "run1" / "run.rrd"]  # a file, and a vform run folder's
    for seed, rrd in enumerate(rrds):
        subprocess.run([*vform, "sim", "obstacles", "--seed", str(seed), "--duration", "2", "--record", str(rrd)],
                       check=True, env=env, capture_output=True, timeout=120)
    import urllib.request

    port, web = free_port(), free_port()
    p = subprocess.Popen([*vform, "view", str(rrds[0]), str(rrds[1].parent), "--web", "--port", str(port),
                          "--web-port", str(web)],
                         stdout=subprocess.PIPE, text=True, env=env)
    try:
        line = ""
        deadline = time.monotonic() + 30
        while "open http" not in line and time.monotonic() < deadline:
            line = p.stdout.readline()
        assert f"127.0.0.1:{web}" in line

        def up():
            try:
                return urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=2).status == 200
            except OSError:
                return False
        assert wait_until(up, 30)
        got = tmp_path / "got.rrd"
        client = _saving_client(got, live_url("127.0.0.1", port))
        try:
            def both():
                if not got.exists():
                    return False
                text = subprocess.run([rerun_exe(), "rrd", "print", str(got)], capture_output=True, text=True,
                                      timeout=60).stdout
                return "inproc-obstacles-0" in text and "inproc-obstacles-1" in text
            assert wait_until(both, 20, step_s=1.0)
        finally:
            _end_group(client)
    finally:
        _interrupt(p)
    # the viewer is a wrapper script and the binary it starts: Ctrl-C must take both
    assert wait_until(lambda: not pids_with(str(rrds[0])), 10), pids_with(str(rrds[0]))


def _saving_viewer(path, port: int) -> subprocess.Popen:
    """viz.live.saving_viewer, up: the viewer's end of --live, made readable."""
    p = saving_viewer(path, port)
    assert viewer_missing(live_url("127.0.0.1", port)) is None
    return p


def _saving_client(path, url: str) -> subprocess.Popen:
    """A Rerun client of the server at url that saves what it is sent: what a viewer opened there would show."""
    return subprocess.Popen([rerun_exe(), "--save", str(path), "--bind", "127.0.0.1", "--port", str(free_port()), url],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)


def _end_group(p: subprocess.Popen) -> None:
    os.killpg(p.pid, signal.SIGKILL)
    p.wait(timeout=20)


@pytest.mark.parametrize("how", ["run", "sim"])
def test_live_streams_the_whole_recording_to_the_viewer(vform, env, tmp_path, how):
    """--live: the recording goes to the viewer listening there as it is made, beside the file. What a Rerun server
    saved of the stream reads back as the file does (it is cut short only as the server is killed, not flushed)."""
    scen = tmp_path / "straight.toml"
    scen.write_text(STRAIGHT)
    port = free_port()
    live, own = tmp_path / "live.rrd", tmp_path / "own.rrd"
    viewer = _saving_viewer(live, port)
    try:
        args = ([*vform, "run", str(scen), "--listen", f"tcp/127.0.0.1:{free_port()}", "--run-id", "live",
                 "--runs-dir", str(tmp_path)] if how == "run" else [*vform, "sim", str(scen), "--record", str(own)])
        out = subprocess.run([*args, "--live", str(port)], capture_output=True, text=True, env=env, timeout=180)
        assert out.returncode == 0, out.stderr
        if how == "run":
            own = tmp_path / "live" / "run.rrd"
        whole = report(str(own))
        assert wait_until(lambda: report(str(live))["ticks"] == whole["ticks"], 20)
    finally:
        _end_group(viewer)
    streamed = report(str(live))
    assert streamed["cut_short"] and not whole["cut_short"]
    for key in ("success", "formed_at_s", "contacts", "alive", "sim_time_s", "ticks", "scenario"):
        assert streamed[key] == whole[key], key
    assert whole["success"] and whole["ticks"] > 100
    # every robot's pose at every tick
    trail, *_ = recorded_trail(read_recording(str(live))[0])
    assert np.array_equal(trail, recorded_trail(read_recording(str(own))[0])[0])


@pytest.mark.parametrize("how", ["run", "sim"])
def test_a_viewer_that_takes_nothing_neither_cuts_the_recording_nor_keeps_the_run_from_ending(vform, env, tmp_path,
                                                                                              how):
    """A viewer stopped (SIGSTOP here; or on a host gone from the network) takes none of --live's stream. With the
    file in one Rerun stream, the file's flushes waited for it: the logger's recording of a 20 s run ended at 10 s,
    and the logger was killed at the run's end; vform sim never ended."""
    scen = tmp_path / "straight.toml"
    scen.write_text(STRAIGHT)
    port = free_port()
    viewer = _saving_viewer(tmp_path / "live.rrd", port)
    os.killpg(viewer.pid, signal.SIGSTOP)
    own = tmp_path / "own.rrd"
    try:
        args = ([*vform, "run", str(scen), "--listen", f"tcp/127.0.0.1:{free_port()}", "--run-id", "stuck",
                 "--runs-dir", str(tmp_path), "--json"] if how == "run" else [*vform, "sim", str(scen), "--record",
                                                                              str(own), "--json"])
        out = subprocess.run([*args, "--live", str(port)], capture_output=True, text=True, env=env, timeout=120)
    finally:
        os.killpg(viewer.pid, signal.SIGCONT)
        _end_group(viewer)
    assert out.returncode == 0, out.stderr
    said = out.stderr
    if how == "run":
        own = tmp_path / "stuck" / "run.rrd"
        said = (tmp_path / "stuck" / "processes.log").read_text()
        summary = json.loads(out.stdout)
        assert summary["processes_left"] == 0 and summary["recording_missing"] == [], summary
        assert f"vform: warning: {summary['live_left']}\n" in out.stderr  # where the user sees it
    whole = report(str(own))
    assert whole["success"] and not whole["cut_short"] and not whole["missing_ticks"]
    assert (f"the viewer at rerun+http://127.0.0.1:{port}/proxy did not take the end of the live stream within 5 s: "
            "left unfinished (the recording is whole)") in said, said


def test_a_viewer_that_takes_nothing_for_a_while_is_given_up_and_the_recording_goes_on(env, tmp_path):
    """Rerun's SDK holds in memory all that a stopped viewer has not taken, with no bound (about 15 MiB a simulated
    minute of 201 robots). vform sim, LIVE_STALL_S lowered to 0.5 s for a short run: the live stream stops, the
    file has every tick. Rerun's own warning that the flush goes on, every 10 s, is not said of it."""
    port = free_port()
    viewer = _saving_viewer(tmp_path / "live.rrd", port)
    os.killpg(viewer.pid, signal.SIGSTOP)
    own = tmp_path / "own.rrd"
    sim = ("import sys, viz.rerun_log as rl; rl.LIVE_STALL_S = 0.5; from deploy.cli import main; "
           f"sys.exit(main(['sim', 'turn', '--duration', '80', '--record', {str(own)!r}, '--live', '{port}']))")
    env = {k: v for k, v in env.items() if k != "RUST_LOG"}
    try:
        out = subprocess.run([sys.executable, "-c", sim], capture_output=True, text=True, env=env, timeout=180)
    finally:
        os.killpg(viewer.pid, signal.SIGCONT)
        _end_group(viewer)
    assert out.returncode == 0, out.stderr
    assert (f"vform: the viewer at rerun+http://127.0.0.1:{port}/proxy took nothing for 0.5 s: the live stream "
            "stopped (the recording goes on)") in out.stderr, out.stderr
    assert "did not take the end" not in out.stderr  # given up already, not waited for again
    assert "will keep waiting" not in out.stderr, out.stderr
    whole = report(str(own))
    assert whole["ticks"] == 801 and not whole["cut_short"] and not whole["missing_ticks"]


def test_a_viewer_gone_mid_run_is_said_to_be_gone_and_the_recording_goes_on(vform, env, tmp_path):
    """Rerun's stream to a viewer that went away does not connect again (to one started again there either): the
    run says the viewer is gone, not that it took nothing for LIVE_STALL_S, which it said at once."""
    port = free_port()
    viewer = _saving_viewer(tmp_path / "live.rrd", port)
    own = tmp_path / "own.rrd"
    # the viewer gone some 2 s into the 9 s of the run, said within a second
    sim = subprocess.Popen([*vform, "sim", "turn", "--duration", "80", "--record", str(own), "--live", str(port)],
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
    try:
        assert wait_until(lambda: own.exists() and own.stat().st_size > 100_000, 60)  # well into the run
        _end_group(viewer)
        err = sim.communicate(timeout=120)[1]
    finally:
        if sim.poll() is None:
            sim.kill()
            sim.communicate()
    assert sim.returncode == 0, err
    assert (f"vform: the viewer at rerun+http://127.0.0.1:{port}/proxy is gone (gRPC connection severed): the live "
            "stream stopped (the recording goes on)") in err, err
    whole = report(str(own))
    assert whole["ticks"] == 801 and not whole["cut_short"] and not whole["missing_ticks"]


def test_a_logger_given_a_second_signal_ends_at_once(vform, env, tmp_path):
    """Told to stop, a logger waits up to 5 s for its live viewer (here stopped) to take the stream's end, and
    5 s for each range of ticks the world is asked for again; a second signal did nothing more."""
    router_at, port = f"tcp/127.0.0.1:{free_port()}", free_port()
    router = subprocess.Popen([*vform, "router", "--listen", router_at], stderr=subprocess.DEVNULL, env=env)
    viewer = _saving_viewer(tmp_path / "live.rrd", port)
    os.killpg(viewer.pid, signal.SIGSTOP)
    logger = None
    try:
        saved = tmp_path / "own.rrd"
        logger = subprocess.Popen([*vform, "viz", "--connect", router_at, "--run-id", "twice", "--live", str(port),
                                   "--save", str(saved), "--wait", "60"], stderr=subprocess.PIPE, text=True, env=env)
        assert wait_until(saved.exists, 30)  # connected, its handlers set, waiting for a world
        logger.send_signal(signal.SIGINT)
        time.sleep(1.0)
        assert logger.poll() is None  # waiting for the viewer
        logger.send_signal(signal.SIGTERM)
        err = logger.communicate(timeout=2.5)[1]  # not the 4 s left of the wait
    finally:
        os.killpg(viewer.pid, signal.SIGCONT)
        _end_group(viewer)
        for p in (logger, router):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
    assert logger.returncode == 130, err
    assert "logger: a second signal: ended at once; the recording holds what was flushed" in err, err


def test_live_with_no_viewer_there_is_refused_before_anything_starts(vform, env, tmp_path):
    port = free_port()
    for args in (["run", "obstacles", "--runs-dir", str(tmp_path), "--run-id", "x",
                  "--listen", f"tcp/127.0.0.1:{free_port()}"], ["sim", "obstacles"]):
        out = subprocess.run([*vform, *args, "--live", str(port)], capture_output=True, text=True, env=env, timeout=60)
        said = out.stderr
        assert out.returncode == 2 and f"--live rerun+http://127.0.0.1:{port}/proxy: no viewer" in said, said
        assert "vform view --live --port" in out.stderr
    assert not (tmp_path / "x").exists()
    out = subprocess.run([*vform, "run", "obstacles", "--no-record", "--live", "nonsense"], capture_output=True,
                         text=True, env=env, timeout=60)
    assert out.returncode == 2 and "'nonsense'" in out.stderr


def test_a_guarded_run_streaming_live_off_this_host_is_warned_that_the_stream_is_plain(vform, env, tmp_path):
    """Rerun's stream has no encryption or sign-in: a run with --tls or --secret-file told to stream to a viewer off
    this host says so, with the tunnel to use, in vform run and in the logger alone; not for an open run, a viewer
    on this host (by name or address) or rerun+https."""
    import socket

    from deploy.certs import make_certs
    from viz.live import in_the_clear

    off = "rerun+http://viewer.invalid:9876/proxy"  # .invalid never resolves: refused with no viewer there, at once
    assert "ssh -N -L 9876:127.0.0.1:9876 viewer.invalid" in in_the_clear(off, True)
    assert in_the_clear(off, False) is None and in_the_clear("rerun+https://viewer.invalid:9876/proxy", True) is None
    for here in ("127.0.0.1", "[::1]", "localhost", socket.gethostname()):
        assert in_the_clear(f"rerun+http://{here}:9876/proxy", True) is None, here
    make_certs(str(tmp_path / "tls"), [], days=1)
    secret = tmp_path / "secret"
    secret.write_text("swarm:pw\n")
    secret.chmod(0o600)
    for args in (["run", "obstacles", "--runs-dir", str(tmp_path), "--tls", str(tmp_path / "tls")],
                 ["viz", "--", "--run-id", "x", "--secret-file", str(secret)]):
        out = subprocess.run([*vform, *args, "--live", off], capture_output=True, text=True, env=env, timeout=60)
        assert out.returncode == 2 and "warning: the live stream to viewer.invalid is plain" in out.stderr, out.stderr
        assert "no viewer listening there" in out.stderr
    out = subprocess.run([*vform, "run", "obstacles", "--runs-dir", str(tmp_path), "--live", off],
                         capture_output=True, text=True, env=env, timeout=60)
    assert out.returncode == 2 and "warning" not in out.stderr, out.stderr


def test_live_web_viewer_keeps_a_stream_for_a_viewer_opened_later(vform, env, tmp_path):
    """vform view --live (the web viewer here: no display): its proxy takes a run's stream, and a viewer connecting
    after the run has ended still gets all of it. Ctrl-C ends the whole viewer."""
    import urllib.request

    scen = tmp_path / "straight.toml"
    scen.write_text(STRAIGHT)
    port, web = free_port(), free_port()
    p = subprocess.Popen([*vform, "view", "--live", "--web", "--port", str(port), "--web-port", str(web)],
                         stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert wait_until(lambda: viewer_missing(live_url("127.0.0.1", port)) is None, 30)
        own = tmp_path / "own.rrd"
        out = subprocess.run([*vform, "sim", str(scen), "--record", str(own), "--live", str(port)],
                             capture_output=True, text=True, env=env, timeout=120)
        assert out.returncode == 0, out.stderr
        assert urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=10).status == 200
        late = tmp_path / "late.rrd"
        viewer = _saving_client(late, live_url("127.0.0.1", port))
        try:
            ticks = report(str(own))["ticks"]
            assert wait_until(lambda: late.exists() and report(str(late))["ticks"] == ticks, 20)
        finally:
            _end_group(viewer)
    finally:
        _interrupt(p)
    assert "open http://127.0.0.1" in p.stdout.read()
    assert wait_until(lambda: not pids_with(f"--web-viewer-port {web}"), 10), pids_with(f"--web-viewer-port {web}")


def test_outputs_that_cannot_be_written_are_said_after_the_summary(vform, env):
    """/dev/full fails every write with ENOSPC, as a disk that a long run filled does. The CSV's first failed write
    ended the run with a traceback, its summary lost; the recording's was a traceback of the SDK's."""
    out = subprocess.run([*vform, "sim", "obstacles", "--duration", "20", "--csv", "/dev/full", "--json"],
                         capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 1 and json.loads(out.stdout)["sim_time_s"] == 20.0, out.stderr
    assert "vform: error: cannot write /dev/full: No space left on device" in out.stderr
    out = subprocess.run([*vform, "sim", "obstacles", "--duration", "20", "--record", "/dev/full"],
                         capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 1 and "vform: error: cannot write /dev/full: the recording did not start" in out.stderr
    assert "Traceback" not in out.stderr, out.stderr


def test_a_logger_whose_recording_cannot_start_says_so_and_ends(vform, env):
    """It raised out of its run with its Zenoh session open: a traceback, the session never closed."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = subprocess.Popen([*vform, "router", "--listen", endpoint], stderr=subprocess.DEVNULL, env=env)
    try:
        out = subprocess.run([*vform, "viz", "--", "--connect", endpoint, "--run-id", "full", "--save", "/dev/full",
                              "--wait", "20"], capture_output=True, text=True, env=env, timeout=60)
    finally:
        router.terminate()
        router.wait(timeout=30)
    assert out.returncode == 1, out.stderr
    assert "logger: error: cannot write /dev/full: the recording did not start" in out.stderr
    assert "Traceback" not in out.stderr, out.stderr


def test_a_disk_error_names_its_file_and_the_same_errors_are_the_disks_in_every_process():
    """A write that fails names no file; the world took ENOSPC, EDQUOT and EROFS as the disk's, and `vform` those
    and EIO (a failing disk): the world's EIO was a traceback. One set now, in world/files.py."""
    import errno
    from pathlib import Path

    import world.process
    from world.files import DISK_ERRORS, write_text

    with pytest.raises(OSError) as exc:
        write_text(Path("/dev/full"), "x")
    assert (exc.value.errno, exc.value.filename) == (errno.ENOSPC, "/dev/full")
    assert DISK_ERRORS == {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EIO}
    assert world.process.DISK_ERRORS is DISK_ERRORS


def test_a_logger_streaming_live_only_ends_once_its_viewer_is_gone(vform, env, tmp_path):
    """vform viz --live with no --save, its viewer closed mid-run: it kept running to the run's end, recording
    nothing anywhere. The run goes on."""
    scen = tmp_path / "straight.toml"
    scen.write_text(STRAIGHT)
    at, port = f"tcp/127.0.0.1:{free_port()}", free_port()
    run = subprocess.Popen([*vform, "run", str(scen), "--listen", at, "--run-id", "live-only", "--runs-dir",
                            str(tmp_path), "--mode", "realtime", "--no-record", "--no-plot", "--keep-going"],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    viewer = _saving_viewer(tmp_path / "live.rrd", port)
    logger = None
    try:
        logger = subprocess.Popen([*vform, "viz", "--connect", at, "--run-id", "live-only", "--live", str(port),
                                   "--wait", "60"], stderr=subprocess.PIPE, text=True, env=env)
        assert wait_until(lambda: (tmp_path / "live.rrd").exists() and (tmp_path / "live.rrd").stat().st_size
                          > 50_000, 60), "the viewer got nothing"
        _end_group(viewer)
        err = logger.communicate(timeout=30)[1]
        assert logger.returncode == 1, err
        assert (f"logger: the viewer at rerun+http://127.0.0.1:{port}/proxy is gone (gRPC connection severed): the "
                "live stream stopped (nothing else is recorded)") in err, err
        assert "there is nothing left to record: ending" in err
        assert run.poll() is None  # the run goes on without it
    finally:
        if viewer.poll() is None:
            _end_group(viewer)
        for p in (logger, run):
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGINT)
                p.wait(60)

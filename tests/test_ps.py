"""vform ps's table, from rows as deploy/ps.run_rows makes them (the rows themselves are tested on real runs in
test_faults.py and test_robots.py)."""

import json
import os

import pytest

from deploy.cli import main
from deploy.kill import leader_of
from deploy.ps import format_runs
from world.scenario import ScenarioError


def test_the_table_says_each_run_s_cells_and_a_dash_where_a_row_has_nothing():
    run = {"run_id": "r1", "folder": "runs/r1", "started_by": "vform run", "scenario": "obstacles", "seed": 1,
           "mode": "realtime", "launcher_pid": 41, "time_s": 35.25, "formed": True, "leader": 0, "robots_up": 6,
           "robots_started": 7, "world": True, "logger": False}
    group = {**run, "run_id": "r1", "folder": "runs/r1-robots-42", "started_by": "vform robots", "scenario": None,
             "seed": None, "mode": None, "launcher_pid": 42, "time_s": None, "formed": None, "leader": None,
             "world": None, "logger": None, "robots_up": 2, "robots_started": 2}
    header, first, second = format_runs([run, group], "runs").splitlines()
    assert header.split() == ["RUN", "STARTED", "BY", "PID", "SCENARIO", "SEED", "MODE", "SIM", "T", "(S)", "FORMED",
                              "LEADER", "ROBOTS", "UP", "WORLD", "LOGGER", "FOLDER"]
    # a seed of 1 and a seed of 0 are seeds, not up or yes (True == 1 in Python)
    assert first.split() == ["r1", "vform", "run", "41", "obstacles", "1", "realtime", "35.2", "yes", "0", "6", "of",
                             "7", "up", "ended", "runs/r1"]
    assert second.split() == ["r1", "vform", "robots", "42", "-", "-", "-", "-", "-", "-", "2", "of", "2", "-", "-",
                              "runs/r1-robots-42"]
    assert format_runs([{**run, "seed": 0, "formed": False, "leader": 3}], "runs").splitlines()[1].split()[5:10] == [
        "0", "realtime", "35.2", "no", "3"]
    assert format_runs([], "here") == "no run is going under here/"


def test_the_leader_is_the_world_status_files_robot_0_before_it(tmp_path):
    """vform kill leader and vform ps read who leads from the status file the world writes each tick in its vform
    run's folder (the cases of a real run are in test_faults.py)."""
    assert leader_of(tmp_path) == 0  # no status yet: the world has not served tick 0, and robot 0 leads
    (tmp_path / "status.json").write_text('{"tick": 412, "time_s": 41.2, "leader": 3, "request": null}')
    assert leader_of(tmp_path) == 3  # an heir
    (tmp_path / "status.json").write_text('{"tick": 413, "time_s": 41.3, "leader": null, "request": null}')
    assert leader_of(tmp_path) is None  # the leader died, and no heir has said it leads yet
    (tmp_path / "status.json").write_text('{"tick": 412, "time_s": 41.2}')  # a world of before
    with pytest.raises(ScenarioError, match=f"{tmp_path / 'status.json'}: no leader in it"):
        leader_of(tmp_path)


def test_vform_kill_leader_while_none_leads_signals_nobody_and_says_why(tmp_path, capsys):
    """Between a leader's death and an heir saying it leads (some 5 s of sim time), the world's status names no leader
    (world/state names the dead one): vform kill leader signals no robot, and says so. A run folder as vform run
    writes it, its launcher this test's process."""
    folder = tmp_path / "r1"
    folder.mkdir()
    (folder / "pids.json").write_text(json.dumps({"launcher": os.getpid(), "run_id": "r1", "pids": {}}))
    (folder / "status.json").write_text('{"tick": 413, "time_s": 41.3, "leader": null, "request": null}')
    assert main(["kill", "leader", "--runs-dir", str(tmp_path)]) == 1
    assert ("vform kill: no robot of run r1 leads at t = 41.3 s: its leader died, and no heir has said it leads yet"
            in capsys.readouterr().err)

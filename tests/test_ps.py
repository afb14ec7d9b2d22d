"""vform ps's table, from rows as deploy/ps.run_rows makes them (the rows themselves are tested on real runs in
test_faults.py and test_robots.py)."""

from deploy.ps import format_runs


def test_the_table_says_each_run_s_cells_and_a_dash_where_a_row_has_nothing():
    run = {"run_id": "r1", "folder": "runs/r1", "started_by": "vform run", "scenario": "obstacles", "seed": 1,
           "mode": "realtime", "launcher_pid": 41, "time_s": 35.25, "formed": True, "robots_up": 6,
           "robots_started": 7, "world": True, "logger": False}
    group = {**run, "run_id": "r1", "folder": "runs/r1-robots-42", "started_by": "vform robots", "scenario": None,
             "seed": None, "mode": None, "launcher_pid": 42, "time_s": None, "formed": None, "world": None,
             "logger": None, "robots_up": 2, "robots_started": 2}
    header, first, second = format_runs([run, group], "runs").splitlines()
    assert header.split() == ["RUN", "STARTED", "BY", "PID", "SCENARIO", "SEED", "MODE", "SIM", "T", "(S)", "FORMED",
                              "ROBOTS", "UP", "WORLD", "LOGGER", "FOLDER"]
    # a seed of 1 and a seed of 0 are seeds, not up or yes (True == 1 in Python)
    assert first.split() == ["r1", "vform", "run", "41", "obstacles", "1", "realtime", "35.2", "yes", "6", "of", "7",
                             "up", "ended", "runs/r1"]
    assert second.split() == ["r1", "vform", "robots", "42", "-", "-", "-", "-", "-", "2", "of", "2", "-", "-",
                              "runs/r1-robots-42"]
    assert format_runs([{**run, "seed": 0, "formed": False}], "runs").splitlines()[1].split()[5:9] == [
        "0", "realtime", "35.2", "no"]
    assert format_runs([], "here") == "no run is going under here/"

"""vform stats, small: resumable results, a table beside the paper's, nothing left running when stopped."""

import json
import signal
import subprocess
import time
from pathlib import Path

import pytest

from tests.procs import pids_with, wait_until


def _children(pid: int) -> list[int]:
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True)
    return [int(x) for x in out.stdout.split()]


def _gone(pids: list[int]) -> bool:
    return not set(pids) & set(pids_with("multiprocessing"))


def test_stats_tabulates_and_does_not_redo_finished_runs(vform, env, tmp_path):
    results = tmp_path / "new" / "r.jsonl"
    cmd = [*vform, "stats", "obstacles", "--seeds", "2", "--results", str(results), "--json",
           "--markdown", str(tmp_path / "t.md")]
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr
    (row,) = json.loads(out.stdout)
    assert row["scenario"] == "obstacles" and row["runs"] == 2 and row["paper_mean_s"] == 130.4
    assert 0 <= row["ci95"][0] <= row["success_rate"] <= row["ci95"][1] <= 1
    lines = results.read_text().splitlines()
    assert sorted(json.loads(x)["seed"] for x in lines) == [0, 1]
    from deploy.stats import code_fingerprint

    assert {json.loads(x)["code"] for x in lines} == {code_fingerprint()}  # which code measured them
    assert "| obstacles | 7 | 30 | default |" in (tmp_path / "t.md").read_text()
    assert f"0 already in {results} (a new file, in a new folder), 2 to do" in out.stderr  # a mistyped path shows
    assert "2/2 done" in out.stderr and "obstacles|-|default|none|1 " in out.stderr  # a log line per run
    assert "vform stats: 2 runs in " in out.stderr  # and how long the sweep took
    assert "\r" not in out.stderr
    again = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert f"2 already in {results}, 0 to do" in again.stderr
    assert results.read_text().splitlines() == lines  # nothing redone, nothing appended
    assert json.loads(again.stdout) == [row]


def test_a_row_cut_short_by_a_sweep_killed_as_it_wrote_does_not_take_the_next_run_with_it(vform, env, tmp_path):
    """A sweep SIGKILLed (or out of disk) in the middle of a row leaves it without its newline: the next sweep
    appended its first row to that piece, and both were unreadable (the run was lost, to be made again)."""
    from deploy.stats import load_results

    results = tmp_path / "r.jsonl"
    results.write_text('{"scenario": "obstacles", "seed": 0, "key": "obst')  # cut short
    out = subprocess.run([*vform, "stats", "obstacles", "--seeds", "1", "--results", str(results)],
                         capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr
    assert f"{results}:1: skipped an unreadable line" in out.stderr
    assert list(load_results(results)) == ["obstacles|-|default|none|0"]


def _stop_a_sweep(vform, env, tmp_path, sig: int) -> tuple[int, list[int]]:
    """Start a sweep, wait for its workers, send sig: (the sweep's exit code, its workers' pids)."""
    p = subprocess.Popen([*vform, "stats", "turn", "--seeds", "4", "--results", str(tmp_path / "r.jsonl")],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    try:
        assert wait_until(lambda: len(_children(p.pid)) >= 2, 60), "workers did not start"
        workers = [c for c in _children(p.pid) if c in pids_with("multiprocessing")]
        assert workers
        time.sleep(2)
        p.send_signal(sig)
        return p.wait(timeout=30), workers
    finally:
        p.kill()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP], ids=["SIGTERM", "SIGHUP"])
def test_sigterm_or_a_hang_up_stops_a_sweep_and_its_workers(vform, env, tmp_path, sig):
    code, workers = _stop_a_sweep(vform, env, tmp_path, sig)
    assert code == 130
    assert wait_until(lambda: _gone(workers), 10), "a worker outlived the sweep"


def test_a_sweep_killed_outright_takes_its_workers_with_it(vform, env, tmp_path):
    _, workers = _stop_a_sweep(vform, env, tmp_path, signal.SIGKILL)
    assert wait_until(lambda: _gone(workers), 10), "a worker outlived the sweep"


def test_the_radius_plot_needs_the_large_swarm_or_a_swept_key_and_draws_it(vform, env, tmp_path):
    out = subprocess.run([*vform, "stats", "obstacles", "--plot", str(tmp_path / "r.png")], capture_output=True,
                         text=True, env=env, timeout=60)
    assert out.returncode == 2 and "--plot" in out.stderr and not (tmp_path / "r.png").exists()
    for sets, needle in ((["fov_deg=180,250", "v_angle_deg=80,100"], "fov_deg and v_angle_deg are swept"),
                         (["far_goal=rank,place"], "far_goal, and its values are not all numbers (rank,place)")):
        out = subprocess.run([*vform, "stats", "obstacles", "--plot", str(tmp_path / "r.png"),
                              *(a for s in sets for a in ("--set", s))], capture_output=True, text=True, env=env,
                             timeout=60)
        assert out.returncode == 2 and needle in out.stderr and not (tmp_path / "r.png").exists()
    from deploy.stats import PAPER, sweep_points
    from viz.plot import plot_sweep

    rows = [{"scenario": "large", "variant": "default", "radius_m": r, "success_rate": s, "runs": 10,
             "ci95": [max(0, s - 0.2), min(1, s + 0.2)], "mean_formed_s": t}
            for r, s, t in ((50.0, 0.5, 1500.0), (100.0, 1.0, 1000.0))]
    plot_sweep(sweep_points(rows, None), str(tmp_path / "r.png"), "R (m)", "large",
               {r: v[:2] for (s, r), v in PAPER.items() if s == "large"})
    assert (tmp_path / "r.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_swept_key_is_read_off_each_row_and_the_rest_of_the_label_is_its_series():
    from deploy.stats import sweep_points

    rows = [{"scenario": s, "radius_m": 30.0, "variant": f"{v} fov_deg={a} k_l_per_s=1.0", "condition": "none"}
            for s in ("obstacles", "turn") for v in ("default", "classic") for a in ("180.0", "250.0")]
    points = sweep_points(rows, "fov_deg")
    assert [p["x"] for p in points] == [180.0, 250.0] * 4
    assert [p["series"] for p in points[::2]] == [f"{s} {v} k_l_per_s=1.0" for s in ("obstacles", "turn")
                                                  for v in ("default", "classic")]
    assert sweep_points(rows[:2], "fov_deg")[0]["series"] == "default k_l_per_s=1.0"  # one scenario: not named
    assert [(p["x"], p["series"]) for p in sweep_points(rows[:1], None)] == [(30.0, rows[0]["variant"])]
    # a --channel key, read off the faults (the other faults name the series)
    lossy = [{**rows[0], "condition": f"kill-leader @formed, broadcast_loss={x}"} for x in ("0", "0.2")]
    assert [(p["x"], p["series"]) for p in sweep_points(lossy, "broadcast_loss")] == \
        [(x, "default fov_deg=180.0 k_l_per_s=1.0 kill-leader @formed") for x in (0.0, 0.2)]
    # when the leader is killed, read off its fault
    killed = [{**rows[0], "condition": f"kill-leader @{t}, broadcast_loss=0.1"} for t in ("20", "40")]
    assert [(p["x"], p["series"]) for p in sweep_points(killed, "kill-leader")] == \
        [(t, "default fov_deg=180.0 k_l_per_s=1.0 broadcast_loss=0.1") for t in (20.0, 40.0)]


def test_a_variant_keeps_its_colour_in_both_panels_when_another_never_formed(tmp_path, monkeypatch):
    """'a' never formed, so it has no times to draw below; 'b' must not take its colour there."""
    import matplotlib.figure

    from viz.plot import plot_sweep

    figures = []
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", lambda fig, path: figures.append(fig))
    rows = [{"series": v, "x": 100.0, "success_rate": s, "ci95": [0.0, 1.0], "runs": 2, "mean_formed_s": t}
            for v, s, t in (("a", 0.0, None), ("b", 1.0, 900.0))]
    plot_sweep(rows, str(tmp_path / "r.png"), "R (m)", "large", {100.0: (100.0, 1284.0)})
    top, bottom = figures[0].axes
    colour = {h.get_label(): h.lines[0].get_color() for h in top.containers}
    assert bottom.lines[0].get_label() == "b"
    assert bottom.lines[0].get_color() == colour["b (2 runs)"] != colour["a (2 runs)"]


def test_with_kills_success_means_re_formed_after_them():
    """The sweep's Condition, not its label, says whether a row had kills."""
    from deploy.stats import Condition, job_key, table

    kills = Condition(kill_leader="formed")
    jobs = [("turn", None, "default", seed, kills) for seed in (0, 1)] + [("turn", None, "default", 0)]
    row = {"scenario": "turn", "sensing_radius_m": 30.0, "variant": "default", "robots": 31, "contacts": 0,
           "formed_at_s": 700.0, "left": 12, "right": 18, "start_apart": 0}
    done = {job_key(*jobs[0]): {**row, "success": True, "reformed": False, "time_to_reform_s": None},
            job_key(*jobs[1]): {**row, "success": False, "reformed": True, "time_to_reform_s": 20.0},
            job_key(*jobs[2]): {**row, "success": True, "start_apart": 2}}
    faulted, clean = table(jobs, done)
    assert (faulted["condition"], faulted["successes"], faulted["mean_time_to_reform_s"]) == \
        ("kill-leader @formed", 1, 20.0)
    assert (clean["condition"], clean["successes"], clean["mean_abs_left_minus_right"]) == ("none", 1, 6)
    assert (clean["split_starts"], clean["split_starts_ok"], faulted["split_starts"]) == (1, 1, 0)
    old = {k: v for k, v in done[job_key(*jobs[2])].items() if k != "start_apart"}  # an older results file
    (row_old,) = table(jobs[2:], {job_key(*jobs[2]): old})
    assert row_old["split_starts"] is None


def test_table_only_runs_nothing_and_runs_from_other_code_are_flagged(vform, env, tmp_path):
    """A results file holding seed 0 of obstacles, measured by code other than this tree's (no fingerprint
    or another one): --table-only tabulates it, says seed 1 is missing, and runs nothing."""
    from deploy.stats import code_fingerprint

    results = tmp_path / "r.jsonl"
    rec = {"scenario": "obstacles", "seed": 0, "robots": 7, "sensing_radius_m": 30.0, "success": True,
           "formed_at_s": 140.0, "contacts": 0, "left": 3, "right": 3, "start_apart": 0, "variant": "default",
           "condition": "none", "key": "obstacles|-|default|none|0", "code": "0123456789ab"}
    results.write_text(json.dumps(rec) + "\n")
    cmd = [*vform, "stats", "obstacles", "--seeds", "2", "--results", str(results), "--table-only", "--json"]
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=60)
    assert out.returncode == 0, out.stderr
    (row,) = json.loads(out.stdout)
    assert (row["runs"], row["mean_formed_s"]) == (1, 140.0)
    assert "1 of the finished runs" in out.stderr and "other code" in out.stderr
    assert "1 of 2 runs are not in" in out.stderr
    assert results.read_text() == json.dumps(rec) + "\n"  # nothing run, nothing written
    results.write_text(json.dumps({**rec, "code": code_fingerprint()}) + "\n")
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=60)
    assert "other code" not in out.stderr
    missing = tmp_path / "typo.jsonl"  # said so, not an empty table with no word why
    out = subprocess.run([*cmd[:-1], "--results", str(missing)], capture_output=True, text=True, env=env, timeout=60)
    assert f"vform stats: {missing}: no such results file (--table-only: none run)" in out.stderr, out.stderr
    assert not missing.exists()


def test_the_fingerprint_ignores_comments_docstrings_and_layout(tmp_path):
    from world.fingerprint import _meaning

    a, b, c = tmp_path / "a.py", tmp_path / "b.py", tmp_path / "c.py"
    a.write_text('def f(x):\n    """Doubles."""\n    return 2 * x  # why\n')
    b.write_text('def f(x):\n\n    # no docstring now\n    return 2*x\n')
    c.write_text('def f(x):\n    return 3 * x\n')
    assert _meaning(a) == _meaning(b) != _meaning(c)
    t1, t2 = tmp_path / "s1.toml", tmp_path / "s2.toml"
    t1.write_text('[scenario]\nrobots = 7  # seven\n')
    t2.write_text('# a comment\n[scenario]\nrobots = 7\n')
    assert _meaning(t1) == _meaning(t2)


def test_the_fingerprint_covers_what_the_engine_imports_and_not_the_process_code(tmp_path):
    """A tree where the engine imports a step module that imports the wire types: changing either changes the
    fingerprint, changing the world process (which no in-process run imports) does not."""
    from world.fingerprint import code_fingerprint, outcome_sources

    for pkg in ("agent", "world", "world/scenarios"):
        (tmp_path / pkg).mkdir()
    files = {"world/engine.py": "from world.step import advance\nimport numpy as np\n",
             "world/step.py": "import agent.wire\n\ndef advance():\n    return 1\n",
             "agent/wire.py": "X = 1\n", "world/process.py": "from world.engine import run\n",
             "world/scenarios/a.toml": "robots = 7\n"}
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    assert [p.relative_to(tmp_path).as_posix() for p in outcome_sources(tmp_path)] == [
        "agent/wire.py", "world/engine.py", "world/scenarios/a.toml", "world/step.py"]
    before = code_fingerprint(tmp_path)
    (tmp_path / "world/process.py").write_text("from world.engine import run\nY = 2\n")
    assert code_fingerprint(tmp_path) == before
    (tmp_path / "agent/wire.py").write_text("X = 2\n")
    assert code_fingerprint(tmp_path) != before


def test_the_table_sums_why_the_failed_runs_failed():
    """Two failed runs' out-of-slot reasons are summed (the run that formed is left out). Runs from
    before results recorded them are left out, and the table says so."""
    from deploy.stats import job_key, markdown, table

    jobs = [("large", 50.0, "default", seed) for seed in (0, 1, 2)]
    row = {"scenario": "large", "sensing_radius_m": 50.0, "variant": "default", "robots": 201, "contacts": 0,
           "left": 100, "right": 100, "start_apart": 0, "formed_at_s": None}
    why = {"ahead_of_leader": 4, "cut_off": 0, "shared_target": 12, "on_the_way": 11}
    done = {job_key(*jobs[0]): {**row, "success": False, "out_of_slot": why},
            job_key(*jobs[1]): {**row, "success": False, "out_of_slot": {**why, "ahead_of_leader": 0}},
            job_key(*jobs[2]): {**row, "success": True, "formed_at_s": 1500.0,
                                "out_of_slot": dict.fromkeys(why, 0)}}
    (r,) = table(jobs, done)
    assert r["failed_out_of_slot"] == {"ahead_of_leader": 4, "cut_off": 0, "shared_target": 24, "on_the_way": 22}
    assert "| 4 ahead of the leader, 24 sharing a target, 22 on the way |" in markdown([r])
    del done[job_key(*jobs[1])]["out_of_slot"]
    (r,) = table(jobs, done)
    assert "| 4 ahead of the leader, 12 sharing a target, 11 on the way (1 of 2 failed runs) |" in markdown([r])
    del done[job_key(*jobs[0])]["out_of_slot"]
    (r,) = table(jobs, done)
    assert r["failed_out_of_slot"] is None and "| ? |" in markdown([r])


def test_a_hang_condition_counts_the_re_formation_after_the_return(tmp_path):
    """--hang-leader: a run succeeds once the V re-formed after the leader went and again after it came back; the
    time to re-form is the longer of the two (FIVE: hung at 30 s, back at 60 s)."""
    from deploy.stats import Condition, job_key, run_job
    from tests.test_faults import FIVE
    from world.engine import run_inproc
    from world.scenario import parse_scenario

    scen = tmp_path / "five.toml"
    scen.write_text(FIVE)
    hang = Condition(hang_leader="30:30")
    assert hang.label == "hang-leader @30 for 30 s" and hang.label in job_key("five", None, "default", 0, hang)
    r = run_job(str(scen), None, "default", 0, hang)
    ref, _ = run_inproc(parse_scenario(FIVE, "five.toml"), 0, faults=hang.faults())
    times = {d["kind"]: d["time_to_reform_s"] for d in ref["disturbances"] if d["kind"] in ("died", "rejoined")}
    assert set(times) == {"died", "rejoined"} and None not in times.values()
    assert r["condition"] == hang.label and r["reformed"] and r["time_to_reform_s"] == max(times.values())


def test_a_run_stored_twice_counts_once_by_its_last_line_and_is_said(tmp_path, capsys):
    from deploy.stats import load_results

    results = tmp_path / "r.jsonl"
    old, new = ({"key": "obstacles|-|default|none|0", "formed_at_s": t} for t in (140.0, 130.0))
    lines = [json.dumps(r) for r in (old, {"key": "obstacles|-|default|none|1"}, new)]
    results.write_text("\n".join(lines) + "\nnot json\n")
    done = load_results(results)
    assert len(done) == 2 and done["obstacles|-|default|none|0"]["formed_at_s"] == 130.0
    err = capsys.readouterr().err
    assert "runs stored more than once: 1 (such as obstacles|-|default|none|0)" in err
    assert f"{results}:4: skipped an unreadable line" in err
    results.write_text(json.dumps(old) + "\n")
    load_results(results)
    assert "more than once" not in capsys.readouterr().err


def test_a_scenario_file_is_known_by_what_it_holds_and_two_of_one_name_are_told_apart(tmp_path):
    """Results of a file edited since are not taken for the file's (they were, by its path alone); a comment or a
    new layout is no edit, and a built-in is known by its name, which the code fingerprint covers."""
    from deploy.stats import job_key, table
    from tests.test_scenarios import STRAIGHT

    f = tmp_path / "mine.toml"
    f.write_text(STRAIGHT)
    first = job_key(str(f), None, "default", 0)
    f.write_text("# my sweep\n" + STRAIGHT.replace("robots = 3", "robots   =   3"))
    assert job_key(str(f), None, "default", 0) == first and first.startswith(f"{f}#")
    f.write_text(STRAIGHT.replace("time_limit_s = 90.0", "time_limit_s = 91.0"))
    assert job_key(str(f), None, "default", 0) != first
    assert job_key("obstacles", None, "default", 0) == "obstacles|-|default|none|0"
    # two files of one [scenario] name: a row each, named with its file (they were one row)
    g = tmp_path / "other.toml"
    g.write_text(STRAIGHT)
    jobs = [(str(f), None, "default", 0), (str(g), None, "default", 0)]
    row = {"scenario": "straight", "sensing_radius_m": 30.0, "variant": "default", "robots": 3, "contacts": 0,
           "left": 1, "right": 1, "start_apart": 0, "success": True}
    done = {job_key(*jobs[0]): {**row, "formed_at_s": 50.0}, job_key(*jobs[1]): {**row, "formed_at_s": 60.0}}
    rows = table(jobs, done)
    assert [(r["scenario"], r["mean_formed_s"]) for r in rows] == [(f"straight ({f})", 50.0),
                                                                  (f"straight ({g})", 60.0)]
    assert [r["scenario"] for r in table(jobs[:1], done)] == ["straight"]


def test_set_sweeps_every_combination_and_remeasure_compares_each_run_with_what_it_gave(vform, env, tmp_path):
    """--set K=A,B --set L=C,D: four rows, each run with its parameters; --remeasure runs again the runs of other
    code, says which came out the same and which not (a result altered here), and the new lines count."""
    from tests.test_scenarios import STRAIGHT
    from world.engine import run_inproc
    from world.scenario import parse_scenario

    f = tmp_path / "straight.toml"
    f.write_text(STRAIGHT)
    results = tmp_path / "r.jsonl"
    cmd = [*vform, "stats", str(f), "--seeds", "1", "--results", str(results), "--json",
           "--set", "k_l_per_s=0.5,1,1.0", "--set", "v_angle_deg=80,120"]  # 1 and 1.0: one value, run once
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr
    rows = {r["variant"]: r for r in json.loads(out.stdout)}
    assert set(rows) == {f"default k_l_per_s={k} v_angle_deg={a}" for k in ("0.5", "1.0") for a in ("80.0", "120.0")}
    ref, _ = run_inproc(parse_scenario(STRAIGHT, "s.toml").with_settings(["k_l_per_s=0.5", "v_angle_deg=80"]), 0)
    assert rows["default k_l_per_s=0.5 v_angle_deg=80.0"]["mean_formed_s"] == ref["formed_at_s"] is not None
    assert len({r["mean_formed_s"] for r in rows.values()}) > 1  # the settings were applied
    bad = subprocess.run([*cmd[:-1], "v_angle_deg=80,200"], capture_output=True, text=True, env=env, timeout=60)
    assert bad.returncode == 2 and "v_angle must lie in (0, 180)" in bad.stderr

    lines = [json.loads(x) for x in results.read_text().splitlines()]
    measured = lines[0]["formed_at_s"]
    lines[0]["formed_at_s"] = 1.0  # as if the code before had given another time
    results.write_text("".join(json.dumps({**r, "code": "0123456789ab"}) + "\n" for r in lines))
    again = subprocess.run([*cmd, "--remeasure"], capture_output=True, text=True, env=env, timeout=300)
    assert again.returncode == 0, again.stderr
    assert "4 to do (of them 4 measured with other code, to measure again)" in again.stderr
    assert "measured again with this code: 3 as before in every outcome, 1 changed" in again.stderr
    assert f"{lines[0]['key']}: formed_at_s 1.0 -> {measured}" in again.stderr
    assert json.loads(again.stdout) == json.loads(out.stdout)
    third = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert "0 to do" in third.stderr and "other code" not in third.stderr and "more than once" not in third.stderr
    assert [json.loads(x)["remeasured"] for x in results.read_text().splitlines()[4:]] == ["0123456789ab"] * 4
    assert len(lines) == 4
    png = tmp_path / "k.png"  # two of those runs, against the one key swept
    plotted = subprocess.run([*cmd[:-1], "v_angle_deg=80", "--table-only", "--plot", str(png)], capture_output=True,
                             text=True, env=env, timeout=60)
    assert plotted.returncode == 0, plotted.stderr
    assert len(json.loads(plotted.stdout)) == 2 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_channel_key_given_several_values_is_a_sweep_of_conditions(vform, env, tmp_path):
    """--channel broadcast_loss=0,0.5: a row for each, in its faults column, and a plot against it."""
    from tests.test_scenarios import STRAIGHT

    f = tmp_path / "straight.toml"
    f.write_text(STRAIGHT)
    png = tmp_path / "loss.png"
    out = subprocess.run([*vform, "stats", str(f), "--seeds", "2", "--results", str(tmp_path / "r.jsonl"), "--json",
                          "--channel", "broadcast_loss=0,0.5", "--plot", str(png)], capture_output=True, text=True,
                         env=env, timeout=300)
    assert out.returncode == 0, out.stderr
    rows = json.loads(out.stdout)
    assert [(r["condition"], r["runs"]) for r in rows] == [("broadcast_loss=0", 2), ("broadcast_loss=0.5", 2)]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    bad = subprocess.run([*vform, "stats", str(f), "--results", str(tmp_path / "r.jsonl"),
                          "--channel", "broadcast_loss=0,1.5"], capture_output=True, text=True, env=env, timeout=60)
    assert bad.returncode == 2 and "broadcast_loss" in bad.stderr



def test_the_leader_killed_at_several_times_is_a_sweep_of_conditions(vform, env, tmp_path):
    """--kill-leader 20,40: a row for each, and a plot of the rate and time of forming again against it (a sweep of
    kill times took a shell loop of vform sim runs)."""
    from tests.test_faults import FIVE

    f = tmp_path / "five.toml"
    f.write_text(FIVE)
    png, results = tmp_path / "killed.png", str(tmp_path / "r.jsonl")
    out = subprocess.run([*vform, "stats", str(f), "--seeds", "2", "--results", results, "--json",
                          "--kill-leader", "20,40,20", "--plot", str(png)], capture_output=True, text=True, env=env,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    rows = json.loads(out.stdout)
    assert [(r["condition"], r["runs"]) for r in rows] == [("kill-leader @20", 2), ("kill-leader @40", 2)]
    assert all(r["mean_time_to_reform_s"] is not None for r in rows), rows  # FIVE forms again after either
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    bad = subprocess.run([*vform, "stats", str(f), "--results", results, "--kill-leader", "20,formed", "--plot",
                          str(png)], capture_output=True, text=True, env=env, timeout=60)
    assert bad.returncode == 2 and "--plot draws against kill-leader, and its values are not all numbers" in bad.stderr
    bad = subprocess.run([*vform, "stats", str(f), "--results", results, "--kill-leader", "20,soon"],
                         capture_output=True, text=True, env=env, timeout=60)
    assert bad.returncode == 2 and "--kill-leader 'soon'" in bad.stderr


def test_again_makes_every_stored_run_again_as_it_was_made(vform, env, tmp_path):
    """A controller changed: every table's runs measured again by one command, not by each table's own command
    given again. Each run is made from its stored key (scenario, R, variant and settings, faults, seed)."""
    from deploy.stats import Condition, condition_of
    from tests.test_faults import FIVE

    for c in (Condition(), Condition(("2@60", "1@formed"), "formed", ("broadcast_loss=0.1", "range_noise_frac=0.02"),
                                     None, "realtime"), Condition(hang_leader="formed:30", mode="lockstep")):
        assert condition_of(c.label) == c
    f = tmp_path / "five.toml"
    f.write_text(FIVE)
    results = tmp_path / "r.jsonl"
    made = [[*vform, "stats", str(f), "--seeds", "1", "--results", str(results), "--json", *more] for more in
            (["--kill-leader", "20"], ["--set", "k_l_per_s=0.5", "--channel", "broadcast_loss=0.1"])]
    for cmd in made:
        assert subprocess.run(cmd, capture_output=True, env=env, timeout=300).returncode == 0
    lines = [json.loads(x) for x in results.read_text().splitlines()]
    assert len(lines) == 2
    measured = lines[1]["formed_at_s"]
    lines[1]["formed_at_s"] = 1.0  # as if the code before had given another time
    stale = [{**lines[0], "code": "0123456789ab"}, {**lines[1], "code": "ba9876543210"},
             {**lines[0], "key": lines[0]["key"].replace("|default|", "|nosuch|"), "code": "0123456789ab"}]
    results.write_text("".join(json.dumps(r) + "\n" for r in stale))
    again = [*vform, "stats", "--again", "--results", str(results), "--json"]
    one = subprocess.run([*again, "--code", "ba9876543210"], capture_output=True, text=True, env=env, timeout=300)
    assert one.returncode == 0, one.stderr
    assert "1 runs, 0 already in" in one.stderr and f"{lines[1]['key']}: formed_at_s 1.0 -> {measured}" in one.stderr
    rest = subprocess.run(again, capture_output=True, text=True, env=env, timeout=300)
    assert rest.returncode == 0, rest.stderr
    assert "measured again with this code: 1 as before in every outcome, 0 changed" in rest.stderr
    assert "not made again: " + stale[2]["key"] in rest.stderr  # its variant is no variant
    rows = json.loads(rest.stdout)
    assert sorted(r["condition"] for r in rows) == ["broadcast_loss=0.1", "kill-leader @20"]
    assert [json.loads(x).get("remeasured") for x in results.read_text().splitlines()[3:]] == \
        ["ba9876543210", "0123456789ab"]
    for bad, said in (([str(f)], "not with SCENARIO"), (["--kill-leader", "20"], "not with --kill-leader")):
        out = subprocess.run([*again, *bad], capture_output=True, text=True, env=env, timeout=60)
        assert out.returncode == 2 and said in out.stderr, out.stderr
    out = subprocess.run([*vform, "stats", str(f), "--code", "0123456789ab"], capture_output=True, text=True,
                         env=env, timeout=60)
    assert out.returncode == 2 and "give --again too" in out.stderr


def test_a_time_limit_of_its_own_gives_a_late_fault_time_to_form_again(vform, env, tmp_path):
    """A sweep's runs ended at their scenario's time limit: a leader killed 10 s before it left no time to form
    again, and the row said "not re-formed" of a swarm that does, given time. --time-limit S: a row of its own,
    stored under a key of its own, its failed runs' command saying it; as real processes, the world's limit."""
    import shlex

    from deploy.stats import Condition, condition_of, rerun_command
    from tests.test_faults import FIVE

    f = tmp_path / "five.toml"
    f.write_text(FIVE.replace("time_limit_s = 200.0", "time_limit_s = 50.0"))
    results = str(tmp_path / "r.jsonl")
    rows = []
    for more in ([], ["--time-limit", "120"], ["--time-limit", "120", "--mode", "lockstep"]):
        out = subprocess.run([*vform, "stats", str(f), "--seeds", "1", "--results", results, "--json",
                              "--kill-leader", "40", *more], capture_output=True, text=True, env=env, timeout=300)
        assert out.returncode == 0, out.stderr
        rows += json.loads(out.stdout)
    assert [(r["condition"], r["successes"]) for r in rows] == [
        ("kill-leader @40", 0), ("kill-leader @40, time limit 120 s", 1),
        ("lockstep processes, kill-leader @40, time limit 120 s", 1)], rows
    stored = [json.loads(x) for x in Path(results).read_text().splitlines()]
    assert [r["sim_time_s"] for r in stored] == [50.0, 120.0, 120.0]  # the world process's limit too
    assert stored[2]["formed_at_s"] == stored[1]["formed_at_s"]
    cond = Condition(kill_leader="40", time_limit_s=120.0)
    assert condition_of(cond.label) == cond
    command = rerun_command((str(f), None, "default", 0, cond), 0)
    assert command.endswith("--kill-leader 40 --time-limit 120")
    again = subprocess.run([*vform, *shlex.split(command)[1:], "--json"], capture_output=True, text=True, env=env,
                           timeout=300)
    run = json.loads(again.stdout)  # vform sim takes it too: the very run
    assert (run["sim_time_s"], run["success"], run["formed_at_s"]) == (120.0, True, stored[1]["formed_at_s"])
    out = subprocess.run([*vform, "stats", "--again", "--results", results, "--time-limit", "120"],
                         capture_output=True, text=True, env=env, timeout=60)
    assert out.returncode == 2 and "not with --time-limit" in out.stderr, out.stderr


def test_the_command_for_a_failed_run_makes_that_very_run_again(vform, env, tmp_path):
    """Below the table, each row's failed seeds and the vform sim command of the first: run, it gives the stored
    outcome field by field (a 2 s time limit: the three robots form at 2.7 s)."""
    import shlex

    from deploy.stats import Condition, rerun_command
    from tests.test_scenarios import STRAIGHT

    scen = tmp_path / "short.toml"
    scen.write_text(STRAIGHT.replace("time_limit_s = 90.0", "time_limit_s = 2.0"))
    results = tmp_path / "r.jsonl"
    out = subprocess.run([*vform, "stats", str(scen), "--seeds", "1", "--seed-start", "3", "--set", "fov_deg=200",
                          "--results", str(results)], capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr
    (line,) = [ln for ln in out.stdout.splitlines() if "the first again: " in ln]
    assert "1 failed (seeds 3)" in line
    command = line.split("the first again: ")[1]
    assert command == f"vform sim {scen} --seed 3 --set fov_deg=200.0"
    again = subprocess.run([*vform, *shlex.split(command)[1:], "--json"], capture_output=True, text=True, env=env,
                           timeout=300)
    run, (stored,) = json.loads(again.stdout), [json.loads(x) for x in results.read_text().splitlines()]
    for key in ("success", "formed_at_s", "sim_time_s", "in_slot", "out_of_slot", "left", "right", "contacts",
                "min_separation_m", "start_apart"):
        assert run[key] == stored[key], key
    # every option of a sweep's job, in the form vform sim takes it
    cond = Condition(kill_random=("2@formed",), kill_leader="100", channel=("broadcast_loss=0.1",),
                     hang_leader="formed:30")
    assert rerun_command(("my file.toml", 50.0, "even+placed k_l_per_s=0.4", 0, cond), 7) == (
        "vform sim 'my file.toml' --seed 7 --radius 50 --variant even+placed --set k_l_per_s=0.4 --channel "
        "broadcast_loss=0.1 --kill-random 2@formed --kill-leader 100 --hang-leader formed:30")


def test_a_sweep_as_real_processes_in_lockstep_gives_the_in_process_runs(vform, env, tmp_path):
    """--mode lockstep and realtime: each run as vform run makes it, its row's faults column saying so and its
    results keyed and fingerprinted apart (the process code counts too). Lockstep gives the in-process run in every
    outcome; realtime runs one at a time by default and keeps its lateness."""
    from deploy.stats import NOT_OUTCOME
    from tests.test_scenarios import STRAIGHT
    from world.fingerprint import code_fingerprint

    scen = tmp_path / "straight.toml"
    scen.write_text(STRAIGHT.replace("robots = 3", "robots = 3\nformed_hold_s = 2.0"))  # ends at 4.7 s
    results = tmp_path / "r.jsonl"
    said = {}
    for mode in ("inproc", "lockstep", "realtime"):
        out = subprocess.run([*vform, "stats", str(scen), "--seeds", "1", "--mode", mode, "--results", str(results),
                              "--json"], capture_output=True, text=True, env=env, timeout=300)
        assert out.returncode == 0, out.stderr
        (row,) = json.loads(out.stdout)
        assert row["condition"] == ("none" if mode == "inproc" else f"{mode} processes") and row["successes"] == 1
        said[mode] = out.stderr
    runs = {r["condition"]: r for r in map(json.loads, results.read_text().splitlines())}
    inproc, lockstep, realtime = runs["none"], runs["lockstep processes"], runs["realtime processes"]
    for key in set(inproc) - NOT_OUTCOME - {"condition"}:
        assert lockstep[key] == inproc[key], key
    assert inproc["code"] == code_fingerprint() != lockstep["code"] == realtime["code"] == code_fingerprint(
        processes=True)
    assert 0 <= realtime["late_command_fraction"] < 0.5 and "late_command_fraction" not in lockstep
    assert "on 1 worker" in said["realtime"] and "on 2 workers" in said["lockstep"]
    assert realtime["wall_time_s"] >= 0.9 * realtime["sim_time_s"]  # the wall clock kept


def test_a_sweep_as_processes_stopped_by_ctrl_c_leaves_no_process_and_no_folder(vform, env, tmp_path):
    """Ctrl-C kills the workers, and with them every process of their runs; the runs' folders, which a killed
    worker cannot remove, go with the sweep's own."""
    env = dict(env, TMPDIR=str(tmp_path))  # where the sweep keeps them
    p = subprocess.Popen([*vform, "stats", "obstacles", "--seeds", "2", "--mode", "lockstep", "--results",
                          str(tmp_path / "r.jsonl")], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                         env=env)
    try:
        assert wait_until(lambda: len(pids_with("--run-id stats")) >= 4, 60)  # robots of a run under way
        assert any(tmp_path.glob("vform-stats-*"))
        p.send_signal(signal.SIGINT)
        assert p.wait(timeout=60) == 130
    finally:
        p.kill()
        p.wait()
    assert wait_until(lambda: not pids_with("--run-id stats"), 15), pids_with("--run-id stats")
    assert not list(tmp_path.glob("vform-stats-*"))


def test_a_sweep_removes_the_scratch_folders_of_sweeps_sigkilled_and_only_theirs(tmp_path, monkeypatch):
    """A SIGKILLed sweep cannot remove its scratch folder; the next sweep as processes does, by the pid in its name,
    and leaves those of a sweep still running (and anything else) alone."""
    import os
    import tempfile

    from deploy.stats import remove_stale_scratch

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    dead = subprocess.Popen(["true"])
    dead.wait()  # its pid is free now
    killed, running = tmp_path / f"vform-stats-{dead.pid}-abc", tmp_path / f"vform-stats-{os.getpid()}-def"
    other = tmp_path / "vform-stats-xyz"  # not named by a pid
    for d in (killed, running, other):
        (d / "stats").mkdir(parents=True)
    assert remove_stale_scratch() == [str(killed)]
    assert not killed.exists() and running.exists() and other.exists()


def test_a_results_file_that_cannot_be_written_stops_the_sweep_at_once_naming_it(tmp_path, monkeypatch):
    """A full disk: a row's write failed, and the pool's exit then waited for every run still to do (a sweep's
    hours, none of them kept) before the error came out, naming no file."""
    import errno
    import pathlib

    import pytest

    from deploy import stats
    from tests.test_scenarios import STRAIGHT

    results, quick = tmp_path / "r.jsonl", tmp_path / "straight.toml"
    quick.write_text(STRAIGHT)
    real_open = pathlib.Path.open

    class Full:  # the results file on a full disk
        def __init__(self, f):
            self.f = f

        def write(self, text):
            raise OSError(errno.ENOSPC, "No space left on device")  # as a failed write: no file name

        def flush(self):
            pass

        def close(self):
            self.f.close()

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.close()

    def open_full(self, mode="r", *args, **kwargs):
        f = real_open(self, mode, *args, **kwargs)
        return Full(f) if self == results and mode == "a" else f

    monkeypatch.setattr(pathlib.Path, "open", open_full)
    jobs = [(str(quick), None, "default", 0, stats.Condition()),
            *(("turn", None, "default", seed, stats.Condition()) for seed in (0, 1))]  # a minute or more each
    t0 = time.monotonic()
    with pytest.raises(OSError) as exc:
        stats.run_all(jobs, results, workers=1, progress=False)
    assert exc.value.errno == errno.ENOSPC and exc.value.filename == str(results)
    assert time.monotonic() - t0 < 60, "the sweep ran on past a row it could not write"


def test_paper_takes_no_scenario_radius_or_seeds_of_its_own(capsys):
    """They were ignored: --paper --seeds 3 ran the paper's 20, 20 and 10 runs."""
    from deploy.cli import main

    for extra, named in ((["--seeds", "3"], "--seeds"), (["obstacles"], "SCENARIO"), (["--radius", "30"], "--radius")):
        assert main(["stats", "--paper", *extra, "--table-only"]) == 2
        assert capsys.readouterr().err.endswith(f"radii and run counts: not with {named}\n")


def test_the_table_is_printed_and_written_under_a_locale_that_cannot_encode_its_dashes(vform, env, tmp_path):
    """An ASCII locale (C, not made UTF-8 by Python) failed on the header's "−": a traceback, no table, no file."""
    md = tmp_path / "t.md"
    ascii_env = {**env, "LC_ALL": "C", "PYTHONCOERCECLOCALE": "0", "PYTHONUTF8": "0", "PYTHONIOENCODING": ""}
    out = subprocess.run([*vform, "stats", "obstacles", "--seeds", "2", "--results", str(tmp_path / "r.jsonl"),
                          "--table-only", "--markdown", str(md)], capture_output=True, env=ascii_env, timeout=60)
    assert out.returncode == 0, out.stderr
    assert b"left ? right" in out.stdout  # what the terminal can show
    assert "left − right" in md.read_text(encoding="utf-8")

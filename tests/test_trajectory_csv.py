"""Trajectories as CSV (vform sim --csv, vform run --csv, vform report --csv), snapshots (--snapshots), and output paths
checked up front."""

import argparse
import csv
import json
import subprocess

import pytest

from agent.argtypes import output_file
from viz.record import StateFeed
from viz.report import read_recording, recorded_states
from viz.snapshots import Frames, moments
from viz.view import rerun_exe
from world.engine import run_inproc
from world.scenario import load_scenario

NUMBERS = ("x_m", "y_m", "heading_rad", "v_mps", "omega_radps")


def _rows(path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_an_output_file_in_no_folder_or_that_is_a_folder_is_named(tmp_path):
    assert output_file(str(tmp_path / "a.csv")) == str(tmp_path / "a.csv")
    for bad, says in ((str(tmp_path / "nope" / "a.png"), f"no folder {tmp_path / 'nope'}"),
                      (str(tmp_path), "is a folder"), ("", "empty"),
                      # a folder root may write in by its mode, and where no file can be made: a traceback at the end
                      ("/proc/vform.csv", "cannot write /proc/vform.csv: ")):
        with pytest.raises(argparse.ArgumentTypeError, match=says):
            output_file(bad)


def test_an_output_file_is_tried_beside_it_not_made(tmp_path, monkeypatch):
    """The launcher takes the world's status file for tick 0 served, and tests its summary file for its end: made
    and removed by the check, either was there for a moment at the world's start."""
    import os

    removed = []
    remove = os.remove
    monkeypatch.setattr(os, "remove", lambda path: (removed.append(str(path)), remove(path)))
    output_file(str(tmp_path / "status.json"))
    assert len(removed) == 1 and os.path.basename(removed[0]).startswith(".vform-write-check-")
    assert os.listdir(tmp_path) == []


def test_an_image_file_matplotlib_cannot_draw_is_named(tmp_path):
    """x.plot was a traceback after the run, and x made matplotlib write x.png instead."""
    from deploy.cli import image_file

    assert image_file(str(tmp_path / "a.svg")) == str(tmp_path / "a.svg")
    (tmp_path / "dir.png").mkdir()
    for bad in ("x.plot", "x", str(tmp_path / "dir.png" / "x")):
        with pytest.raises(argparse.ArgumentTypeError, match="an image file ends with one of .*[.]png"):
            image_file(bad)


@pytest.mark.parametrize("option", ["--plot", "--record", "--csv", "--snapshots"])
def test_a_bad_output_path_is_refused_before_the_run(vform, env, tmp_path, option):
    """It was a traceback, and for --plot only after the whole run, its summary lost with it."""
    out = subprocess.run([*vform, "sim", "obstacles", option, str(tmp_path / "nope" / "f")], capture_output=True,
                         text=True, env=env, timeout=60)
    assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
    assert f"argument {option}: cannot write {tmp_path / 'nope' / 'f'}: no folder" in out.stderr
    assert out.stdout == ""  # no summary: nothing ran


def test_sim_csv_has_every_robot_at_every_tick_and_the_recording_gives_the_same_rows(vform, env, tmp_path):
    exact, rrd, recorded = tmp_path / "sim.csv", tmp_path / "sim.rrd", tmp_path / "rec.csv"
    out = subprocess.run([*vform, "sim", "obstacles", "--seed", "3", "--duration", "30", "--csv", str(exact),
                          "--record", str(rrd), "--json"], capture_output=True, text=True, env=env, timeout=180)
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout)
    rows = _rows(exact)
    assert len(rows) == 7 * 301 and [r["id"] for r in rows[:8]] == ["0", "1", "2", "3", "4", "5", "6", "0"]
    assert rows[0]["tick"] == "0" and rows[-1]["time_s"] == "30.0"
    last = [r for r in rows if r["tick"] == "300"]
    # the last tick's poses are the summary's final poses, to the bit
    assert [[int(r["id"]), float(r["x_m"]), float(r["y_m"]), float(r["heading_rad"])] for r in last] == \
        summary["final_poses"]
    roles = [r["role"] for r in last]
    assert (roles.count("left"), roles.count("right"), roles.count("leader")) == (summary["left"], summary["right"], 1)
    assert {r["state"] for r in rows} <= {"search", "avoid", "form"} and {r["alive"] for r in rows} == {"1"}

    out = subprocess.run([*vform, "report", str(rrd), "--csv", str(recorded), "--json"], capture_output=True,
                         text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["csv_rows"] == len(rows)
    back = _rows(recorded)
    assert len(back) == len(rows)
    for a, b in zip(rows, back, strict=True):
        assert {k: v for k, v in a.items() if k not in NUMBERS} == {k: v for k, v in b.items() if k not in NUMBERS}
        for k in NUMBERS:  # float32 in the recording
            assert abs(float(a[k]) - float(b[k])) <= 1e-4 * max(1.0, abs(float(a[k]))), (a, b, k)

    # a recording from before robot_states (made so with rerun's own filter): roles, life and targets read from the
    # drawing, speeds and states left empty
    old_rrd, old_csv = tmp_path / "old.rrd", tmp_path / "old.csv"
    subprocess.run([rerun_exe(), "rrd", "filter", "--drop-entity", "/robot_states", "-o", str(old_rrd), str(rrd)],
                   check=True, capture_output=True, timeout=60)
    out = subprocess.run([*vform, "report", str(old_rrd), "--csv", str(old_csv)], capture_output=True, text=True,
                         env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    old = _rows(old_csv)
    assert [(r["tick"], r["id"], r["alive"], r["role"], r["target"], r["x_m"]) for r in old] == \
        [(r["tick"], r["id"], r["alive"], r["role"], r["target"], r["x_m"]) for r in back]
    assert {(r["v_mps"], r["omega_radps"], r["state"]) for r in old} == {("", "", "")}


def test_snapshot_moments_are_seconds_or_words_and_a_bad_one_is_named():
    assert moments("0, first,12.5,formed,end") == (0.0, "first", 12.5, "formed", "end")
    for bad, says in (("soon", "'soon' is neither seconds nor one of first, formed, end"), ("-1", ">= 0 s"),
                      ("inf", ">= 0 s")):
        with pytest.raises(argparse.ArgumentTypeError, match=says):
            moments(bad)


def test_snapshots_pick_the_first_tick_at_or_after_each_moment_and_share_a_tick():
    asked = (0.15, "first", "formed", "end", 99.0)
    frames = Frames(asked, hold_s=0.2)
    for k in range(5):  # robot 0 at x = k; formed from tick 2 on, settled from the start
        frames.add({"time_s": 0.1 * k, "pose": [float(k), 0.0, 0.0, 0.0, 1.0, 0.0], "role": [3, 1],
                    "alive": [True, k < 3], "target": [-1, 0], "formed": k >= 2, "settled": True})
    picked = frames.pick({"first_formed_at_s": 0.2, "formed_at_s": 0.2})
    assert [p[0] for p in picked] == ["t = 0.2 s (first formed, formed)", "t = 0.4 s (end)"]  # 0.15 s: tick 2 too
    assert picked[1][1][0, 0] == 4.0 and picked[1][3].tolist() == [True, False] and picked[0][4].tolist() == [-1, 0]
    never = Frames(("formed", 0.0), hold_s=0.2)
    never.add({"time_s": 0.0, "pose": [0.0, 0.0, 0.0], "role": [3], "alive": [True], "target": [-1], "formed": False})
    assert [p[0] for p in never.pick({"formed_at_s": None})] == ["t = 0.0 s"]


def test_snapshots_keep_a_handful_of_ticks_and_draw_those_every_tick_would():
    """Frames kept every tick (96 MB for a whole `large` run); now the few the moments can need, the same ones."""
    asked = (0.0, 50.0, "first", "formed", "end")
    frames, every = Frames(asked, hold_s=load_scenario("obstacles").formed_hold_s), []
    summary, _ = run_inproc(load_scenario("obstacles"), 3, on_tick=StateFeed([frames.add, every.append]).on_tick)
    assert summary["success"] and summary["first_formed_at_s"] < summary["formed_at_s"]  # a window broken, then final
    assert len(frames.kept) <= 4 < len(every) // 100
    for moment, (title, pose, roles, alive, targets) in zip(asked, frames.pick(summary), strict=True):
        t = summary.get({"first": "first_formed_at_s", "formed": "formed_at_s"}.get(moment, ""), moment)
        msg = every[-1] if moment == "end" else next(m for m in every if m["time_s"] >= t - 1e-9)
        assert title.startswith(f"t = {msg['time_s']:.1f} s") and (pose.ravel() == msg["pose"]).all()
        assert roles.tolist() == msg["role"] and alive.tolist() == msg["alive"] and targets.tolist() == msg["target"]


def test_snapshots_of_a_recording_are_those_of_the_run(vform, env, tmp_path):
    rrd, png, from_rrd = tmp_path / "run.rrd", tmp_path / "snap.png", tmp_path / "rec.png"
    out = subprocess.run([*vform, "sim", "obstacles", "--seed", "3", "--duration", "20", "--record", str(rrd),
                          "--snapshots", str(png), "--at", "0,10,end"], capture_output=True, text=True, env=env,
                         timeout=180)
    assert out.returncode == 0 and png.stat().st_size > 20_000, out.stderr
    out = subprocess.run([*vform, "report", str(rrd), "--snapshots", str(from_rrd), "--at", "0,10,end", "--json"],
                         capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0 and json.loads(out.stdout)["snapshots"] == 3 and from_rrd.stat().st_size > 20_000
    run = Frames((0.0, 10.0, "end"), 1.0)
    summary, _ = run_inproc(load_scenario("obstacles"), 3, duration_s=20.0, on_tick=StateFeed([run.add]).on_tick)
    recorded = Frames((0.0, 10.0, "end"), 1.0)
    chunks = read_recording(str(rrd))[0]
    for msg in recorded_states(chunks):
        recorded.add(msg)
    assert list(recorded_states(chunks, progress="reading")) == list(recorded_states(chunks))  # the bar shows only
    mine, theirs = run.pick(summary), recorded.pick(summary)
    assert [m[0] for m in mine] == [t[0] for t in theirs] == ["t = 0.0 s", "t = 10.0 s", "t = 20.0 s (end)"]
    for m, t in zip(mine, theirs, strict=True):
        assert abs(m[1] - t[1]).max() < 1e-4 and all((a == b).all() for a, b in zip(m[2:], t[2:], strict=True))
    # moments the run never reached: nothing drawn, and said
    none = tmp_path / "none.png"
    out = subprocess.run([*vform, "report", str(rrd), "--snapshots", str(none), "--at", "999,formed", "--json"],
                         capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0 and json.loads(out.stdout)["snapshots"] == 0 and not none.exists()
    assert f"{none} not written: the run reached none of the --at moments" in out.stderr


def test_a_ctrl_c_inside_a_ticks_write_leaves_the_file_at_its_last_whole_tick(tmp_path):
    """The interrupt is raised by the file's write once half of tick 2's text is in (stubbed: where a real SIGINT
    falls is chance); closed, the file holds the header and ticks 0 and 1, every robot's row of each."""
    from viz.trajectory_csv import TrajectoryCsv

    path = tmp_path / "t.csv"
    table = TrajectoryCsv(str(path))
    msg = {"pose": [0.0, 1.0, 0.5] * 3, "alive": [True] * 3, "role": [3, 1, 2], "target": [-1, 0, 0],
           "v_mps": [1.0] * 3, "omega_radps": [0.0] * 3, "state": [3] * 3}
    for k in range(2):
        table.tick({**msg, "tick": k, "time_s": 0.1 * k})
    real_write = table._file.write

    def cut_write(text):
        real_write(text[:len(text) // 2])
        raise KeyboardInterrupt

    table._file.write = cut_write
    with pytest.raises(KeyboardInterrupt):
        table.tick({**msg, "tick": 2, "time_s": 0.2})
    table.close()
    rows = list(csv.reader(path.open()))
    assert rows[0][:3] == ["tick", "time_s", "id"] and len(rows) == 1 + 2 * 3
    assert [r[:3] for r in rows[1:]] == [[str(k), str(0.1 * k), str(i)] for k in range(2) for i in range(3)]
    assert table.last_tick == 1 and table.rows == 6

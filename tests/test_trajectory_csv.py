"""Trajectories as CSV (vform sim --csv, vform run --csv, vform report --csv), and output paths checked up front."""

import argparse
import csv
import json
import subprocess

import pytest

from agent.argtypes import output_file
from viz.view import rerun_exe

NUMBERS = ("x_m", "y_m", "heading_rad", "v_mps", "omega_radps")


def _rows(path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_an_output_file_in_no_folder_or_that_is_a_folder_is_named(tmp_path):
    assert output_file(str(tmp_path / "a.csv")) == str(tmp_path / "a.csv")
    for bad, says in ((str(tmp_path / "nope" / "a.png"), f"no folder {tmp_path / 'nope'}"),
                      (str(tmp_path), "is a folder"), ("", "empty")):
        with pytest.raises(argparse.ArgumentTypeError, match=says):
            output_file(bad)


@pytest.mark.parametrize("option", ["--plot", "--record", "--csv"])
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

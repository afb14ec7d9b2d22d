"""vform compare (viz/compare.py): two runs tick by tick, from recordings or trajectory CSVs."""

import csv
import json
import math
import subprocess

import pytest

from viz.compare import compare, format_comparison
from viz.report import ReportError
from viz.trajectory_csv import COLUMNS


def test_a_run_equals_its_recording_and_a_perturbed_run_parts_where_its_rows_first_differ(vform, env, tmp_path):
    a, a_rrd, b, png = tmp_path / "a.csv", tmp_path / "a.rrd", tmp_path / "b.csv", tmp_path / "d.png"
    for out, extra in ((a, ["--record", str(a_rrd)]), (b, ["--channel", "bearing_noise_deg=0.01"])):
        done = subprocess.run([*vform, "sim", "obstacles", "--seed", "3", "--duration", "20", "--csv", str(out),
                               *extra], capture_output=True, text=True, env=env, timeout=180)
        assert done.returncode == 0, done.stderr
    same = subprocess.run([*vform, "compare", str(a), str(a_rrd)], capture_output=True, text=True, env=env,
                          timeout=120)
    assert same.returncode == 0 and "same run" in same.stdout and "as float32" in same.stdout, same.stdout

    # the oracle: the CSVs' rows side by side, by hand
    rows_a, rows_b = (list(csv.DictReader(open(f))) for f in (a, b))
    assert len(rows_a) == len(rows_b) == 7 * 201
    differ = [(int(p["tick"]), int(p["id"])) for p, q in zip(rows_a, rows_b, strict=True)
              if any(p[k] != q[k] for k in ("x_m", "y_m", "heading_rad"))]
    first_tick = differ[0][0]
    far = max(math.hypot(float(p["x_m"]) - float(q["x_m"]), float(p["y_m"]) - float(q["y_m"]))
              for p, q in zip(rows_a, rows_b, strict=True))

    parted = subprocess.run([*vform, "compare", str(a), str(b), "--json", "--plot", str(png)], capture_output=True,
                            text=True, env=env, timeout=120)
    assert parted.returncode == 1, parted.stderr
    c = json.loads(parted.stdout)
    assert c["first_difference"]["tick"] == first_tick > 0
    assert c["first_difference"]["robots"] == [i for t, i in differ if t == first_tick]
    assert c["largest_distance_m"] == pytest.approx(far, rel=1e-12) and far > 0
    assert c["common_ticks"] == 201 and not c["identical"] and png.stat().st_size > 10_000
    assert compare(str(a), str(b), tolerance=10.0)["identical"]  # nothing moved 10 m apart, nor turned 10 rad


def _csv(path, ticks):
    """ticks: [(tick, [(x, y, heading, alive), ...]), ...]"""
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COLUMNS)
        for k, robots in ticks:
            for i, (x, y, h, up) in enumerate(robots):
                w.writerow([k, k / 10, i, int(up), x, y, h, 0.2, 0.0, "left", "form", -1])
    return str(path)


def test_ticks_one_run_lacks_a_death_and_a_wrapped_heading(tmp_path):
    two = [(0.0, 0.0, math.pi, True), (1.0, 0.0, 0.0, True)]
    a = _csv(tmp_path / "a.csv", [(0, two), (1, two), (2, two)])
    b = _csv(tmp_path / "b.csv", [(0, two), (1, [(0.0, 0.0, -math.pi, True), two[1]])])  # the same heading
    c = compare(a, b)
    assert (c["common_ticks"], c["only_a_ticks"], c["only_b_ticks"]) == (2, 1, 0)
    assert c["first_difference"] is None and not c["identical"]
    dead = _csv(tmp_path / "d.csv", [(0, two), (1, [two[0], (1.0, 0.0, 0.0, False)]), (2, two)])
    c = compare(a, dead)
    assert c["first_difference"] == {"tick": 1, "time_s": 0.1, "robots": [1], "largest_distance_m": 0.0}


def test_a_csv_cut_as_it_was_written_is_read_up_to_its_last_whole_tick(tmp_path):
    """A world SIGKILLed while it wrote its CSV (a second Ctrl-C) leaves it ending inside a row, or with a tick
    lacking some robots' rows: vform compare refused it, naming its last line. Cut at every byte past its first
    tick, it is read up to its last whole tick, says so, and never reads a pose from a cut row."""
    robots = [(1.25 * i, -0.5 * i, 0.125 * i, True) for i in range(3)]
    whole = _csv(tmp_path / "whole.csv", [(k, [(x + k, y, h, up) for x, y, h, up in robots]) for k in range(4)])
    text = open(whole, newline="").read()
    header, *rows = text.split("\r\n")[:-1]
    starts = [len(header) + 2 + sum(len(r) + 2 for r in rows[:i]) for i in range(len(rows) + 1)]
    ready = [at + [j for j, ch in enumerate(r) if ch == ","][10] + 1 for at, r in zip(starts[:-1], rows, strict=True)]
    cut_file = tmp_path / "cut.csv"
    for end in range(ready[2], len(text) + 1):
        cut_file.write_text(text[:end], newline="")
        if starts[3] < end < starts[3] + 2:  # "1" with no comma: tick 1 begun, or tick 10 (tick 0 not known whole)
            with pytest.raises(ReportError, match="cut.csv is cut short before its first whole tick"):
                compare(whole, str(cut_file))
            continue
        c = compare(whole, str(cut_file))
        n_ready = sum(at <= end for at in ready)
        last = n_ready // 3 - 1
        cut = end > starts[n_ready] or n_ready % 3 != 0  # a row begun, not all there; or a tick's rows not all there
        assert (c["common_ticks"], c["only_a_ticks"], c["first_difference"]) == (last + 1, 3 - last, None), end
        assert c["cut_short"] == ({str(cut_file): last} if cut else {}), (end, text[:end][-30:], c["cut_short"])
    assert c["identical"] and not cut  # the whole file, at last
    cut_file.write_text(text[:starts[5] + 7], newline="")
    assert f"cut short      {cut_file}: it ends inside a tick (its writer killed as it wrote); read up to tick 0, " \
           "its last whole one" in format_comparison(compare(whole, str(cut_file)))
    cut_file.write_text(text[:ready[2] - 5], newline="")  # inside the first tick
    with pytest.raises(ReportError, match="no tick in common .*cut.csv is cut short before its first whole tick"):
        compare(whole, str(cut_file))


def test_what_cannot_be_compared_is_named(tmp_path):
    two = [(0.0, 0.0, 0.0, True), (1.0, 0.0, 0.0, True)]
    a = _csv(tmp_path / "a.csv", [(0, two)])
    three = _csv(tmp_path / "three.csv", [(0, [*two, two[0]])])
    with pytest.raises(ReportError, match="has 2 robots at tick 0, .*three.csv 3: not runs of one scenario"):
        compare(a, three)
    later = _csv(tmp_path / "later.csv", [(5, two)])
    with pytest.raises(ReportError, match="no tick in common"):
        compare(a, later)
    other = tmp_path / "other.csv"
    other.write_text("a,b\n1,2\n")
    with pytest.raises(ReportError, match="other.csv: not a vformation trajectory CSV"):
        compare(a, str(other))
    bad = tmp_path / "bad.csv"
    bad.write_text(",".join(COLUMNS) + "\n0,0.0,0,1,0.5\n" + open(a).read().split("\n", 1)[1])  # not its last row
    with pytest.raises(ReportError, match="bad.csv:2: not a row"):
        compare(a, str(bad))
    with pytest.raises(ReportError, match="missing.csv: No such file"):
        compare(a, str(tmp_path / "missing.csv"))
    (tmp_path / "run").mkdir()
    with pytest.raises(ReportError, match=r"run: a folder without trajectory.csv or a recording \(run.rrd\) "
                       r"\(run without --csv; run with --no-record"):
        compare(a, str(tmp_path / "run"))
    (tmp_path / "run" / "trajectory.csv").write_text((tmp_path / "a.csv").read_text())
    assert compare(a, str(tmp_path / "run"))["identical"]  # a vform run folder: its CSV

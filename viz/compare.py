"""vform compare: two runs side by side, tick by tick, from their recordings (.rrd) or trajectory CSVs (vform sim
--csv, vform run --csv, vform report --csv). Says whether they are the same run and, if not, where they part and by
how much: a process run against its in-process twin, a change to the code against the run before it, a fault's
effect as it grows."""

from __future__ import annotations

import csv
import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from viz.report import VIEWER_ONLY, ReportError, read_recording, recorded_states, run_file
from viz.trajectory_csv import COLUMNS

# a recording keeps a heading as a float32 arrow: read back through atan2 it is off by up to ~1e-7 rad (5.2e-8 at
# most over a whole obstacles run against the run's exact CSV), so with a recording among the two this is its equal
RECORDED_HEADING_RAD = 1e-6


@dataclass
class Tick:
    tick: int
    time_s: float
    pose: np.ndarray  # (n, 3): x_m, y_m, heading_rad
    alive: np.ndarray  # (n,) bool


def _csv_ticks(path: str, cut: dict | None = None) -> Iterator[Tick]:
    """A trajectory CSV's ticks. One whose writer was killed while it wrote (a world SIGKILLed, as a second Ctrl-C
    does) ends inside a row, or with a tick lacking some robots' rows: it is read up to its last whole tick, and
    cut[path] is that tick (None if it has none), as a recording cut short is read up to its last whole message."""
    try:
        f = open(path, newline="")  # noqa: SIM115 (closed below, also when the caller stops early)
    except OSError as exc:
        raise ReportError(f"{path}: {exc.strerror}") from None
    with f:
        rows = csv.reader(f)
        header = tuple(next(rows, ()))
        if header != COLUMNS:
            raise ReportError(f"{path}: not a vformation trajectory CSV (its first line is not {','.join(COLUMNS)})")
        at, time_s, poses, alive, robots, cut_row, last = None, 0.0, [], [], None, False, None
        for n, row in enumerate(rows, 2):
            try:
                if len(row) != len(COLUMNS):  # a row cut in its heading would read as a shorter heading
                    raise ValueError
                tick, t, pose, up = int(row[0]), float(row[1]), (float(row[4]), float(row[5]), float(row[6])), \
                    row[3] == "1"
            except ValueError:
                if next(rows, None) is None:  # its last line
                    cut_row = True
                    if robots is None and len(row) > 1 and row[0] != str(at):  # the second tick begun: the first whole
                        robots = len(poses)
                    break
                raise ReportError(f"{path}:{n}: not a row of {','.join(COLUMNS)}") from None
            if tick != at and at is not None:
                robots, last = robots or len(poses), at
                yield Tick(at, time_s, np.array(poses), np.array(alive))
                poses, alive = [], []
            at, time_s = tick, t
            poses.append(pose)
            alive.append(up)
        whole = not cut_row if robots is None else len(poses) == robots  # one tick alone: whole unless cut inside
        if at is not None and whole:
            yield Tick(at, time_s, np.array(poses), np.array(alive))
            last = at
        if (cut_row or not whole) and cut is not None:
            cut[path] = last


def _csv_end_s(path: str) -> float:
    """The time of a trajectory CSV's last row (0 if it cannot say): how far a comparison has to go."""
    try:
        with open(path, "rb") as f:
            f.seek(max(0, f.seek(0, 2) - 4096))
            return float(f.read().decode(errors="replace").strip().splitlines()[-1].split(",")[1])
    except (OSError, IndexError, ValueError):
        return 0.0


def _rrd_ticks(path: str) -> Iterator[Tick]:
    chunks, _, _ = read_recording(path, skip=VIEWER_ONLY)
    for msg in recorded_states(chunks):
        yield Tick(msg["tick"], float(msg["time_s"]), np.array(msg["pose"]).reshape(-1, 3),
                   np.array(msg["alive"], bool))


def run_ticks(path: str, cut: dict | None = None) -> Iterator[Tick]:
    """A run's ticks in order, from its recording or its trajectory CSV (one cut short: see _csv_ticks)."""
    return _rrd_ticks(path) if path.endswith(".rrd") else _csv_ticks(path, cut)


def _both(a: Iterator[Tick], b: Iterator[Tick]) -> Iterator[tuple[Tick | None, Tick | None]]:
    """The two runs' ticks merged by tick number: (a's, b's), None where one lacks it."""
    x, y = next(a, None), next(b, None)
    while x is not None or y is not None:
        if y is None or (x is not None and x.tick < y.tick):
            yield x, None
            x = next(a, None)
        elif x is None or y.tick < x.tick:
            yield None, y
            y = next(b, None)
        else:
            yield x, y
            x, y = next(a, None), next(b, None)


def compare(path_a: str, path_b: str, tolerance: float = 0.0, progress: bool = False) -> dict:
    """Where two runs part: the first tick at which a pose number (x, y in metres, heading in radians) of a robot
    alive in either differs by more than tolerance or a robot's life differs, the largest distance between a
    robot's two positions, and that distance every tick (for a plot). A recording keeps float32 positions and
    headings as float32 arrows: with one among the two, both are compared as float32, headings within
    RECORDED_HEADING_RAD, so a run and its own recording are the same run. With progress, a progress line on
    stderr (two whole `large` runs are 30,000 ticks of 201 robots each)."""
    from world.progress import Progress

    # in a run's folder its exact trajectory.csv, else its recording
    path_a, path_b = (run_file(p, ("trajectory.csv", "run.rrd")) for p in (path_a, path_b))
    as32 = path_a.endswith(".rrd") or path_b.endswith(".rrd")
    out = {"a": path_a, "b": path_b, "tolerance": tolerance, "as_float32": as32, "common_ticks": 0,
           "only_a_ticks": 0, "only_b_ticks": 0, "robots": None, "identical": None, "first_difference": None,
           "largest_distance_m": 0.0, "largest_at": None, "last_common_tick": None, "cut_short": {}}
    series = []  # (time_s, largest distance, median distance) of each common tick
    heading_tolerance = max(tolerance, RECORDED_HEADING_RAD) if as32 else tolerance
    ends = [_csv_end_s(p) for p in (path_a, path_b) if not p.endswith(".rrd")]
    bar = Progress("comparing", max(ends, default=0.0), enabled=None if progress else False, plain=progress)
    try:
        for x, y in _both(run_ticks(path_a, out["cut_short"]), run_ticks(path_b, out["cut_short"])):
            _take(out, series, x, y, tolerance, heading_tolerance, as32, path_a, path_b)
            if x is not None and x.tick % 50 == 0:
                bar.update(x.time_s)
    finally:
        bar.close()
    if not out["common_ticks"]:
        cut = "".join(f" ({p} is cut short before its first whole tick)" for p, k in out["cut_short"].items()
                      if k is None)
        raise ReportError(f"{path_a} and {path_b} have no tick in common{cut}")
    out["identical"] = out["first_difference"] is None and not (out["only_a_ticks"] or out["only_b_ticks"])
    out["series"] = series
    return out


def _take(out: dict, series: list, x: Tick | None, y: Tick | None, tolerance: float, heading_tolerance: float,
          as32: bool, path_a: str, path_b: str) -> None:
    """One tick of the merged runs into the comparison."""
    if x is None or y is None:
        out["only_a_ticks" if y is None else "only_b_ticks"] += 1
        return
    if len(x.pose) != len(y.pose):
        raise ReportError(f"{path_a} has {len(x.pose)} robots at tick {x.tick}, {path_b} {len(y.pose)}: not "
                          "runs of one scenario")
    pa, pb = (p.astype(np.float32).astype(np.float64) if as32 else p for p in (x.pose, y.pose))
    delta = np.abs(pa - pb)
    delta[:, 2] = np.abs((pa[:, 2] - pb[:, 2] + math.pi) % (2 * math.pi) - math.pi)  # headings wrap
    shown = x.alive | y.alive  # a dead robot's pose is where it died, in both
    distance = np.where(shown, np.hypot(delta[:, 0], delta[:, 1]), 0.0)
    off = (delta[:, :2].max(axis=1) > tolerance) | (delta[:, 2] > heading_tolerance)
    parted = np.flatnonzero((shown & off) | (x.alive != y.alive))
    out["common_ticks"] += 1
    out["robots"] = len(x.pose)
    out["last_common_tick"] = {"tick": x.tick, "time_s": x.time_s, "largest_distance_m": float(distance.max()),
                               "alive": [int(x.alive.sum()), int(y.alive.sum())]}
    if len(parted) and out["first_difference"] is None:
        out["first_difference"] = {"tick": x.tick, "time_s": x.time_s, "robots": parted.tolist(),
                                   "largest_distance_m": float(distance.max())}
    if distance.max() > out["largest_distance_m"]:
        i = int(distance.argmax())
        out["largest_distance_m"] = float(distance[i])
        out["largest_at"] = {"tick": x.tick, "time_s": x.time_s, "robot": i}
    series.append((x.time_s, float(distance.max()), float(np.median(distance[shown])) if shown.any() else 0.0))


def format_comparison(c: dict) -> str:
    def at(d):
        return f"tick {d['tick']} ({d['time_s']:.1f} s)"

    lines = [f"{c['a']}\n  against {c['b']}" + (" (as float32: a recording among them)" if c["as_float32"] else ""),
             f"  ticks          {c['common_ticks']} in common, {c['only_a_ticks']} in the first only, "
             f"{c['only_b_ticks']} in the second only; {c['robots']} robots"]
    first = c["first_difference"]
    if c["identical"]:
        lines.append(f"  same run       every pose and life equal{'' if not c['tolerance'] else ' within '}"
                     f"{c['tolerance'] or ''} at every tick")
    elif first is None:
        lines.append("  same run       every common tick equal, but not the same ticks")
    else:
        robots = first["robots"]
        named = ", ".join(map(str, robots[:8])) + (f" and {len(robots) - 8} more" if len(robots) > 8 else "")
        lines.append(f"  parted at      {at(first)}: robot{'s' if len(robots) > 1 else ''} {named} "
                     f"(largest distance then {first['largest_distance_m']:.3g} m)")
    if c["largest_at"] is not None:
        lines.append(f"  largest        {c['largest_distance_m']:.3g} m, robot {c['largest_at']['robot']} at "
                     f"{at(c['largest_at'])}")
    for path, tick in c["cut_short"].items():
        lines.append(f"  cut short      {path}: it ends inside a tick (its writer killed as it wrote); read up to "
                     + ("no whole tick" if tick is None else f"tick {tick}, its last whole one"))
    last = c["last_common_tick"]
    lines.append(f"  at the end     {at(last)}: largest distance {last['largest_distance_m']:.3g} m; alive "
                 f"{last['alive'][0]} and {last['alive'][1]}")
    return "\n".join(lines)


def plot_comparison(c: dict, path: str) -> None:
    """The distance between the two runs' robots over time: the largest and the median."""
    from viz.plot import _pyplot

    plt = _pyplot()
    t, largest, median = (np.array(v) for v in zip(*c["series"], strict=True))
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(t, largest, label="largest over robots")
    ax.plot(t, median, label="median over robots")
    if largest.max() > 0:
        ax.set_yscale("symlog", linthresh=max(1e-6, float(largest[largest > 0].min())))
    ax.set_xlabel("simulated time (s)")
    ax.set_ylabel("distance between the runs' positions (m)")
    ax.set_title("how far apart the two runs' robots are")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

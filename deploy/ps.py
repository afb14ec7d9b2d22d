"""vform ps: the runs going on this host (started by vform run, vform robots or vform world), from their folders'
pids.json and the world's status.json: how far each is and which of its processes still run."""

from __future__ import annotations

import json
from pathlib import Path

from deploy.kill import OTHERS, going_runs, leads_here, robot_pids, runs_as, started_by
from deploy.world_alone import WORLD_ALONE


def run_rows(runs_dir: str) -> list[dict]:
    """A row per run folder whose launcher is alive: a vform run's, a vform robots' (robots only) or a vform world's
    (the world alone). world and logger are None where the folder has none (a vform robots' folder, a run with
    --no-record); time_s, formed and leader (the robot leading now) None before the world's first status; in a vform
    robots' folder (the world's status is on its host) leader is the robot of its own that says it leads, None if
    none does. A world alone lists no robot processes: its robots_up is the robots alive in its status, and
    robots_started None."""
    rows = []
    for folder, run_id in going_runs(runs_dir):
        try:
            d = json.loads((folder / "pids.json").read_text())
            pids: dict = dict(d["pids"])
        except (OSError, ValueError, KeyError, TypeError):  # ended since going_runs read it, or not one of ours
            continue
        robots = robot_pids(pids)
        up = {name for name, pid in pids.items() if name in OTHERS and runs_as(pid, name, run_id)}
        t, formed, leader, alive = _status(folder / "status.json")
        kind = started_by(folder, d)
        if kind == "vform robots":
            leader = leads_here([folder])
        robots_up, started = sum(runs_as(pid, i, run_id) for i, pid in robots.items()), len(robots)
        if kind == WORLD_ALONE:
            robots_up, started = alive, None
        rows.append({"run_id": run_id, "folder": str(folder), "started_by": kind,
                     **{k: d.get(k) for k in ("scenario", "seed", "mode")},  # None for vform robots: the world's
                     "launcher_pid": int(d["launcher"]), "time_s": t if t >= 0 else None,
                     "formed": formed if t >= 0 else None, "leader": leader, "robots_up": robots_up,
                     "robots_started": started,
                     **{other: (other in up if other in pids else None) for other in OTHERS}})
    return rows


def _status(path: Path) -> tuple[float, bool, int | None, int | None]:
    """(sim time, formed yet, the robot leading now, robots alive) from one reading of the world's status file: it
    is written again each tick, and a row of several readings could mix ticks. (-1, False, None, None) before it
    is written; leader None while none leads (or before the world said who does), alive None if not said."""
    try:
        d = json.loads(path.read_text())
        t, formed = float(d["time_s"]), bool(d.get("formed"))
    except (OSError, ValueError, KeyError, TypeError):
        return -1.0, False, None, None

    def whole(key: str) -> int | None:
        try:
            return int(d[key])
        except (KeyError, ValueError, TypeError):
            return None
    return t, formed, whole("leader"), whole("alive")


def robots_up(row: dict) -> str:
    """3 of 7 (robot processes up of those started here); for a world alone, the robots alive in its status."""
    if row["robots_started"] is None:
        return "-" if row["robots_up"] is None else f"{row['robots_up']} alive"
    return f"{row['robots_up']} of {row['robots_started']}"


def format_runs(rows: list[dict], runs_dir: str) -> str:
    """A table, one run a line; or that none is going. "-" where a row has nothing to say."""
    if not rows:
        return f"no run is going under {Path(runs_dir)}/"

    def cell(value, yes: str = "yes", no: str = "no") -> str:
        if isinstance(value, bool):  # before str(): a seed of 1 is no True
            return yes if value else no
        return "-" if value is None else f"{value:.1f}" if isinstance(value, float) else str(value)

    table = [("RUN", "STARTED BY", "PID", "SCENARIO", "SEED", "MODE", "SIM T (S)", "FORMED", "LEADER", "ROBOTS UP",
              "WORLD", "LOGGER", "FOLDER")]
    table += [(r["run_id"], r["started_by"], cell(r["launcher_pid"]), cell(r["scenario"]), cell(r["seed"]),
               cell(r["mode"]), cell(r["time_s"]), cell(r["formed"]), cell(r["leader"]),
               robots_up(r),
               cell(r["world"], "up", "ended"), cell(r["logger"], "up", "ended"), r["folder"]) for r in rows]
    widths = [max(len(row[i]) for row in table) for i in range(len(table[0]) - 1)]
    return "\n".join("  ".join([*(c.ljust(w) for c, w in zip(row, widths, strict=False)), row[-1]]) for row in table)

"""vform ps: the runs going on this host (started by vform run or vform robots), from their folders' pids.json
and the world's status.json: how far each is and which of its processes still run."""

from __future__ import annotations

import json
from pathlib import Path

from deploy.kill import OTHERS, going_runs, runs_as
from deploy.launcher import sim_status


def run_rows(runs_dir: str) -> list[dict]:
    """A row per run folder whose launcher is alive. world and logger are None where the folder has none (a vform
    robots' folder, a run with --no-record); time_s and formed None before the world's first status."""
    rows = []
    for folder, run_id in going_runs(runs_dir):
        try:
            d = json.loads((folder / "pids.json").read_text())
        except (OSError, ValueError):  # ended since going_runs read it
            continue
        pids: dict = d["pids"]
        robots = [name for name in pids if name.removeprefix("robot-").isdigit()]
        up = {name for name, pid in pids.items() if name in OTHERS and runs_as(pid, name, run_id)
              or name in robots and runs_as(pid, int(name.removeprefix("robot-")), run_id)}
        t, formed, _ = sim_status(folder / "status.json")
        rows.append({"run_id": run_id, "folder": str(folder),
                     "started_by": "vform robots" if run_id != folder.name else "vform run",
                     "launcher_pid": int(d["launcher"]), "time_s": t if t >= 0 else None,
                     "formed": formed if t >= 0 else None, "robots_up": sum(n in up for n in robots),
                     "robots_started": len(robots),
                     **{other: (other in up if other in pids else None) for other in OTHERS}})
    return rows


def format_runs(rows: list[dict], runs_dir: str) -> str:
    """A table, one run a line; or that none is going."""
    if not rows:
        return f"no run is going under {Path(runs_dir)}/"

    def shown(value) -> str:
        return "-" if value is None else {True: "up", False: "ended"}.get(value, str(value))

    table = [("RUN", "STARTED BY", "PID", "SIM T (S)", "FORMED", "ROBOTS UP", "WORLD", "LOGGER", "FOLDER")]
    for r in rows:
        table.append((r["run_id"], r["started_by"], str(r["launcher_pid"]),
                      "-" if r["time_s"] is None else f"{r['time_s']:.1f}",
                      "-" if r["formed"] is None else ("yes" if r["formed"] else "no"),
                      f"{r['robots_up']} of {r['robots_started']}", shown(r["world"]), shown(r["logger"]),
                      r["folder"]))
    widths = [max(len(row[i]) for row in table) for i in range(len(table[0]) - 1)]
    return "\n".join("  ".join([*(cell.ljust(w) for cell, w in zip(row, widths, strict=False)), row[-1]])
                     for row in table)

"""Static plots like the paper's: trajectories (its Figure 10), snapshots (Figures 8, 9, 11, 13), success against R
or another swept value (matplotlib, no display needed)."""

from __future__ import annotations

import math

import numpy as np

from viz.colours import ROLE_RGB
from world.shapes import Circle, Rect

# the recording's colours (viz/colours.py): a plot and the viewer each had their own, nearly alike
ROLE_COLORS = {role: "#{:02x}{:02x}{:02x}".format(*rgb) for role, rgb in ROLE_RGB.items()}
DEAD_COLOR = "#555555"  # a dead robot is a cross where it died: drawn black, as before, it looked like the leader
LEGEND = "blue = left part, red = right part, black = leader, green = targets"


TITLE_CHARS = 80  # a line of the title that fits the narrowest figure (7 in wide): the rest goes on a second


def legend(alive) -> str:
    return LEGEND + (", × = died" if alive is not None and not np.all(alive) else "")


def _title(name: str, alive, chars: int = TITLE_CHARS) -> str:
    """The scenario and what the colours mean, on more lines if it would not fit on one of chars (with "× = died"
    the title of a tall arena's plot was cut at both ends), each colour's meaning whole on its line."""
    first, *parts = f"{name}: {legend(alive)}".split(", ")
    lines = [first]
    for part in parts:
        if len(lines[-1]) + 2 + len(part) <= chars:
            lines[-1] += ", " + part
        else:
            lines[-1] += ","
            lines.append(part)
    return "\n".join(lines)


def plot_trajectories(trail: np.ndarray, scenario, path: str, *, roles=None, targets=None, title: str = "",
                      alive=None) -> None:
    """trail: (T, N, 3) poses over time; draws trails, obstacles, the final poses and target links."""
    plt = _pyplot()
    trail = np.asarray(trail)
    n = trail.shape[1]
    roles = np.zeros(n, int) if roles is None else np.asarray(roles)
    fig, ax = plt.subplots(figsize=(7, 9) if scenario.arena_x_m else (8, 8), dpi=110)
    _draw_ground(ax, scenario)
    for i in range(n):
        c = ROLE_COLORS.get(int(roles[i]), ROLE_COLORS[0])
        ax.plot(trail[:, i, 0], trail[:, i, 1], "-", color=c, lw=0.7 if i else 1.4, alpha=0.8)
        ax.plot(trail[0, i, 0], trail[0, i, 1], "o", ms=3, mfc="none", color=c)
    _draw_swarm(ax, trail[-1], roles, alive, targets, 2.5)
    ax.set_title(title or _title(scenario.name, alive))
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_snapshots(frames: list[tuple[str, np.ndarray, np.ndarray, np.ndarray, np.ndarray]], scenario, path: str,
                   fov_rad: float, radius_m: float) -> None:
    """The swarm at several moments side by side, as the paper's Figures 8, 9, 11 and 13 show it: frames are
    (title, poses (N, 3), roles, alive, targets). Each live robot's field of view (fov_rad wide, radius_m deep) is
    shaded for swarms of up to 40 (for more it covers the panel); a panel shows the arena, or else the swarm."""
    from matplotlib.patches import Wedge

    if not frames:
        return  # nothing to draw: the caller says so
    plt = _pyplot()
    cols = 2 if len(frames) == 4 else min(3, len(frames))
    rows = math.ceil(len(frames) / cols)
    tall = bool(scenario.arena_x_m) and np.ptp(scenario.arena_y_m) > np.ptp(scenario.arena_x_m)
    # constrained: tight_layout left a row of equal-aspect panels' x axis label below the figure's foot, cut off
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, (6.5 if tall else 4.4) * rows), dpi=110, squeeze=False,
                             layout="constrained")
    for ax in axes.ravel()[len(frames):]:
        ax.set_visible(False)
    for ax, (title, pose, roles, alive, targets) in zip(axes.ravel(), frames, strict=False):
        _draw_ground(ax, scenario)
        if len(pose) <= 40:
            for x, y, a in pose[alive]:
                half = math.degrees(0.5 * fov_rad)
                ax.add_patch(Wedge((x, y), radius_m, math.degrees(a) - half, math.degrees(a) + half, color="#1f77b4",
                                   alpha=0.04, lw=0))
        if scenario.arena_x_m:
            (x0, x1), (y0, y1) = scenario.arena_x_m, scenario.arena_y_m
        else:
            margin = 0.3 * radius_m
            (x0, x1), (y0, y1) = [(pose[:, c].min() - margin, pose[:, c].max() + margin) for c in (0, 1)]
        ax.set_xlim(x0 - 2, x1 + 2)  # the fields of view reach past the walls: the arena is what is shown
        ax.set_ylim(y0 - 2, y1 + 2)
        _draw_swarm(ax, pose, roles, alive, targets, max(2.5, 0.015 * max(x1 - x0, y1 - y0)))
        ax.set_title(title, fontsize=10)
    # a title of 10 pt fits 1.2 times the characters of the plot's 12 pt one per inch: one panel's figure (4.2 in)
    # cut it at both ends
    title = _title(scenario.name, np.concatenate([f[3] for f in frames]),
                   int(TITLE_CHARS * 1.2 * fig.get_figwidth() / 7))
    fig.suptitle(title, fontsize=10)
    fig.savefig(path)
    plt.close(fig)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _draw_ground(ax, scenario) -> None:
    """Obstacles and the arena's walls."""
    import matplotlib.pyplot as plt

    for o in scenario.obstacles:
        if isinstance(o, Circle):
            ax.add_patch(plt.Circle((o.x_m, o.y_m), o.radius_m, color="#7f7f7f"))
        elif isinstance(o, Rect):
            ax.add_patch(plt.Rectangle((o.x_min_m, o.y_min_m), o.x_max_m - o.x_min_m, o.y_max_m - o.y_min_m,
                                       color="#7f7f7f"))
    if scenario.arena_x_m:
        (x0, x1), (y0, y1) = scenario.arena_x_m, scenario.arena_y_m
        ax.add_patch(plt.Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, lw=2, ec="k"))
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, east)")
    ax.set_ylabel("y (m, north)")
    ax.grid(alpha=0.3)


def _draw_swarm(ax, pose: np.ndarray, roles, alive, targets, arrow_m: float) -> None:
    """Each live robot as an arrow along its heading, coloured by its part, each dead one as a cross where it died,
    and each follower's link to its target."""
    n = len(pose)
    roles = np.zeros(n, int) if roles is None else np.asarray(roles)
    if targets is not None:
        for i, j in enumerate(targets):
            if 0 <= j < n and i != j:
                ax.plot([pose[i, 0], pose[j, 0]], [pose[i, 1], pose[j, 1]], "-", color="#2ca02c", lw=1.0)
    for i in range(n):
        x, y, a = pose[i]
        if alive is not None and not alive[i]:
            ax.plot(x, y, "x", color=DEAD_COLOR, ms=7, mew=2)
            continue
        ax.arrow(x, y, arrow_m * math.cos(a), arrow_m * math.sin(a), width=(0.5 if i == 0 else 0.3) * arrow_m / 2.5,
                 color=ROLE_COLORS.get(int(roles[i]), ROLE_COLORS[0]), length_includes_head=True)


def plot_sweep(rows: list[dict], path: str, x_label: str, title: str, paper: dict | None = None,
               after_faults: bool = False) -> None:
    """Success rate (with its 95 % interval) and mean formation time against a swept value, one line per series,
    beside the paper's points if given ({x: (success %, mean s)}). rows: vform stats' table rows, each with its
    "x" and "series" (the variant, say, or the scenario and what else was set). after_faults: of a sweep of when
    a fault comes, the rate of runs that formed again after it and their mean time to do so."""
    time_key = "mean_time_to_reform_s" if after_faults else "mean_formed_s"
    plt = _pyplot()

    fig, (top, bottom) = plt.subplots(2, 1, figsize=(6, 7), dpi=110, sharex=True)
    for n, series in enumerate(sorted({r["series"] for r in rows})):
        color = f"C{n}"  # one colour per series in both panels: one that never formed has no times
        mine = sorted((r for r in rows if r["series"] == series), key=lambda r: r["x"])
        xs = [r["x"] for r in mine]
        rate = np.array([100 * r["success_rate"] for r in mine])
        lo = rate - np.array([100 * r["ci95"][0] for r in mine])
        hi = np.array([100 * r["ci95"][1] for r in mine]) - rate
        label = f"{series} ({', '.join(str(r['runs']) for r in mine)} runs)"
        top.errorbar(xs, rate, yerr=[lo, hi], marker="o", capsize=4, label=label, color=color)
        timed = [(r["x"], r[time_key]) for r in mine if r[time_key] is not None]
        if timed:
            bottom.plot(*zip(*timed, strict=True), marker="o", label=series, color=color)
    if paper:
        xs = sorted(paper)
        top.plot(xs, [paper[x][0] for x in xs], "kx", ms=9, mew=2, label="paper, Table 1")
        timed = [(x, paper[x][1]) for x in xs if paper[x][1] is not None]
        bottom.plot(*zip(*timed, strict=True), "kx", ms=9, mew=2, label="paper, Table 1")
    top.set_ylabel(f"{'formed again' if after_faults else 'success'} (%), 95 % interval")
    top.set_ylim(-5, 105)
    bottom.set_ylabel("mean time to form again (s)" if after_faults else "mean time to formation (s)")
    bottom.set_xlabel(x_label)
    top.set_title(title)
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)

"""Static trajectory plots like the paper's Figure 10 (matplotlib, no display needed)."""

from __future__ import annotations

import math

import numpy as np

from world.shapes import Circle, Rect

ROLE_COLORS = {0: "#888888", 1: "#1f77b4", 2: "#d62728", 3: "#111111"}


def plot_trajectories(trail: np.ndarray, scenario, path: str, *, roles=None, targets=None, title: str = "",
                      alive=None) -> None:
    """trail: (T, N, 3) poses over time; draws trails, obstacles, the final poses and target links."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    trail = np.asarray(trail)
    n = trail.shape[1]
    roles = np.zeros(n, int) if roles is None else np.asarray(roles)
    fig, ax = plt.subplots(figsize=(7, 9) if scenario.arena_x_m else (8, 8), dpi=110)
    for o in scenario.obstacles:
        if isinstance(o, Circle):
            ax.add_patch(plt.Circle((o.x_m, o.y_m), o.radius_m, color="#7f7f7f"))
        elif isinstance(o, Rect):
            ax.add_patch(plt.Rectangle((o.x_min_m, o.y_min_m), o.x_max_m - o.x_min_m, o.y_max_m - o.y_min_m,
                                       color="#7f7f7f"))
    if scenario.arena_x_m:
        (x0, x1), (y0, y1) = scenario.arena_x_m, scenario.arena_y_m
        ax.add_patch(plt.Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, lw=2, ec="k"))
    for i in range(n):
        c = ROLE_COLORS.get(int(roles[i]), "#888888")
        ax.plot(trail[:, i, 0], trail[:, i, 1], "-", color=c, lw=0.7 if i else 1.4, alpha=0.8)
        ax.plot(trail[0, i, 0], trail[0, i, 1], "o", ms=3, mfc="none", color=c)
    last = trail[-1]
    if targets is not None:
        for i, j in enumerate(targets):
            if 0 <= j < n and i != j:
                ax.plot([last[i, 0], last[j, 0]], [last[i, 1], last[j, 1]], "-", color="#2ca02c", lw=1.0)
    for i in range(n):
        c = ROLE_COLORS.get(int(roles[i]), "#888888")
        dead = alive is not None and not alive[i]
        x, y, a = last[i]
        ax.arrow(x, y, 2.5 * math.cos(a), 2.5 * math.sin(a), width=0.5 if i == 0 else 0.3, color="k" if dead else c,
                 length_includes_head=True)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, east)")
    ax.set_ylabel("y (m, north)")
    ax.set_title(title or f"{scenario.name}: blue = left part, red = right part, black = leader, green = targets")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_against_radius(rows: list[dict], path: str, paper: dict) -> None:
    """Success rate (with its 95 % interval) and mean formation time against the sensing radius,
    one line per variant, beside the paper's Table 1 points (paper: {R: (success %, mean s)})."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (top, bottom) = plt.subplots(2, 1, figsize=(6, 7), dpi=110, sharex=True)
    for n, variant in enumerate(sorted({r["variant"] for r in rows})):
        color = f"C{n}"  # one colour per variant in both panels: a variant that never formed has no times
        mine = sorted((r for r in rows if r["variant"] == variant), key=lambda r: r["radius_m"])
        radius = [r["radius_m"] for r in mine]
        rate = np.array([100 * r["success_rate"] for r in mine])
        lo = rate - np.array([100 * r["ci95"][0] for r in mine])
        hi = np.array([100 * r["ci95"][1] for r in mine]) - rate
        label = f"{variant} ({', '.join(str(r['runs']) for r in mine)} runs)"
        top.errorbar(radius, rate, yerr=[lo, hi], marker="o", capsize=4, label=label, color=color)
        timed = [(r["radius_m"], r["mean_formed_s"]) for r in mine if r["mean_formed_s"] is not None]
        if timed:
            bottom.plot(*zip(*timed, strict=True), marker="o", label=variant, color=color)
    rs = sorted(paper)
    top.plot(rs, [paper[r][0] for r in rs], "kx", ms=9, mew=2, label="paper, Table 1")
    timed = [(r, paper[r][1]) for r in rs if paper[r][1] is not None]
    bottom.plot(*zip(*timed, strict=True), "kx", ms=9, mew=2, label="paper, Table 1")
    top.set_ylabel("success (%), 95 % interval")
    top.set_ylim(-5, 105)
    bottom.set_ylabel("mean time to formation (s)")
    bottom.set_xlabel("sensing radius R (m)")
    top.set_title("large: 201 robots")
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)

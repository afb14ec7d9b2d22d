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

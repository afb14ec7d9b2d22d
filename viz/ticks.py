"""Which ticks a recording holds, as [first, last] runs: what the logger's account says and the report reads."""

from __future__ import annotations


def tick_ranges(ticks) -> list[list[int]]:
    """The ticks recorded, as [first, last] runs of consecutive ticks: [0, 1, 2, 5, 6] -> [[0, 2], [5, 6]]."""
    out: list[list[int]] = []
    for k in sorted(set(ticks)):
        if out and k == out[-1][1] + 1:
            out[-1][1] = k
        else:
            out.append([k, k])
    return out


def missing_ticks(ranges: list[list[int]], last_tick: int) -> list[list[int]]:
    """The [first, last] runs of ticks 0..last_tick not among the recorded runs (sorted, as tick_ranges gives)."""
    out, nxt = [], 0
    for a, b in ranges:
        if a > nxt:
            out.append([nxt, min(a - 1, last_tick)])
        nxt = max(nxt, b + 1)
    if nxt <= last_tick:
        out.append([nxt, last_tick])
    return out


def ranges_text(ranges: list[list[int]]) -> str:
    """[[3, 4], [7, 7]] -> '3-4, 7'."""
    return ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in ranges)

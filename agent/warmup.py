"""A robot process's controller run on made-up frames before it joins the run, its answers thrown away.

CPython specializes each piece of bytecode only after it has run a few times, and a process's caches start
cold. Run realtime at 201 robot processes on two cores, every late command of a run fell in its first ticks,
while each robot's first decisions ran unspecialized (docs/findings.md, "The bench's own load")."""

from __future__ import annotations

import math

import numpy as np

from agent.codec import pack_broadcast, pack_command, pack_observation, unpack_observation
from agent.controller import decide
from agent.wire import LEADER, LEFT, RIGHT, S3_FORM, Broadcast, BroadcastBatch, Observation

WARMUP_TICKS = 12
WARMUP_MEMBERS = 40


def _frame(tick: int, robot_id: int, params) -> Observation:
    """Members all round (one of them the leader) at 6-60 m, with parts, targets and leader vectors."""
    ids = np.array([i for i in range(WARMUP_MEMBERS + 1) if i != robot_id][:WARMUP_MEMBERS], dtype=np.int64)
    k = np.arange(len(ids))
    range_m = 6.0 + 54.0 * (k % 10) / 9.0
    bearing_rad = np.radians(-120.0 + 240.0 * k / max(1, len(ids) - 1))
    north = math.pi / 2
    inbox = [Broadcast(int(i), north, LEADER if i == ids[0] else (LEFT if n % 2 else RIGHT), north,
                       0 if i == ids[0] else 1 + n % 5, 1.0, 0.0, S3_FORM, int(ids[n - 1]) if n else -1,
                       float(-r * math.sin(b)), float(r * math.cos(b)), n % 7)
             for n, (i, r, b) in enumerate(zip(ids, range_m, bearing_rad, strict=True))]
    return Observation(tick=tick, time_s=tick * params.dt_s, heading_rad=north, seen_id=ids, seen_range_m=range_m,
                       seen_bearing_rad=bearing_rad, inbox=BroadcastBatch.from_broadcasts(inbox),
                       rangers_m=np.full(params.ranger_count, params.ranger_max_m))


def _answer(tick: int, frame: bytes, memory, params):
    """What a robot does with a frame: decode, decide, encode; the new memory (nothing is sent)."""
    cmd, bc, memory = decide(unpack_observation(frame), memory, params)
    pack_broadcast(tick, bc, 0)
    pack_command(cmd, 0)
    return memory


def warm_up(robot_id: int, memory, params) -> None:
    """Decode, decide on and encode WARMUP_TICKS made-up frames; nothing is kept or sent."""
    for tick in range(WARMUP_TICKS):
        memory = _answer(tick, pack_observation(_frame(tick, robot_id, params)), memory, params)


def first_decisions_ms(count: int, robot_id: int = 5) -> list[float]:
    """Each of this process's first count decisions on the warm-up's frames (decode, decide, encode), in ms: what
    a robot's cold start costs. Meaningful in a fresh process only."""
    from time import perf_counter

    from agent.controller import initial_memory
    from world.scenario import load_scenario

    params = load_scenario("large").params
    memory = initial_memory(robot_id, False, 0)
    frames = [pack_observation(_frame(tick, robot_id, params)) for tick in range(count)]
    out = []
    for tick, frame in enumerate(frames):
        t0 = perf_counter()
        memory = _answer(tick, frame, memory, params)
        out.append(1000.0 * (perf_counter() - t0))
    return out


def build_parser():
    import argparse

    from agent.argtypes import positive_int

    ap = argparse.ArgumentParser(prog="python -m agent.warmup",
                                 description="time a fresh process's first decisions on the warm-up's frames "
                                             "(decode, decide, encode; docs/findings.md, 'A warm-up')")
    ap.add_argument("--decisions", type=positive_int, default=30, help="how many to time (default 30)")
    return ap


if __name__ == "__main__":
    args = build_parser().parse_args()
    print(" ".join(f"{ms:.2f}" for ms in first_decisions_ms(args.decisions)), "ms")

"""The transport alone: what lockstep could reach with robots and a world that compute nothing.

A router process plays the world's part of a lockstep tick (one frame of --frame-bytes to each robot, then wait
for each one's command and broadcast) and N echo processes play the robots' (answer each frame with two
messages of a command's and a broadcast's size), over the same Zenoh configs the swarm uses. Rounds a second
at dt = 0.1 s is the lockstep real-time factor no controller or world code can beat on this machine, and the time
from a round's first frame to each command the least sense-to-command latency a realtime tick can have.

    python -m deploy.floor world --robots N --rounds R --listen ENDPOINT [--out FILE.json]
    python -m deploy.floor robot --id I --connect ENDPOINT

`vform bench transport` runs it with 201 robots (transport_floor in deploy/bench.py).
"""

from __future__ import annotations

import argparse
import json
import os
import struct
import sys
import threading
import time

import zenoh

from agent.startup import on_ending_signals
from agent.transport import ONE_ZENOH_RUNTIME, client_config, router_config

ROOT = "floor"
CMD_BYTES, BCAST_BYTES = 40, 150  # a packed command and broadcast, about


def world(robots: int, rounds: int, listen: str, frame_bytes: int, wait_s: float, round_timeout_s: float) -> dict:
    """Rounds of one frame to every robot and both answers back; the figures as a dict."""
    alive: set[int] = set()
    answers = [0, 0]  # round, answers to it
    sent_at = [0.0]  # when the round's first frame went out
    latency_ms: list[float] = []  # frame to command, as the world process measures a realtime tick's
    lock, done, woke = threading.Lock(), threading.Event(), threading.Event()

    def on_answer(sample, is_cmd: bool = False):
        r = struct.unpack_from("<q", sample.payload.to_bytes())[0]
        with lock:
            if r == answers[0]:
                answers[1] += 1
                if is_cmd:
                    latency_ms.append(1000.0 * (time.perf_counter() - sent_at[0]))
                if answers[1] == 2 * robots:
                    done.set()

    def on_alive(sample):
        rid = int(str(sample.key_expr).rsplit("/", 1)[1])
        (alive.add if sample.kind == zenoh.SampleKind.PUT else alive.discard)(rid)
        woke.set()

    with zenoh.open(router_config([listen])) as z:
        subs = [z.declare_subscriber(f"{ROOT}/*/cmd", lambda s: on_answer(s, is_cmd=True)),
                z.declare_subscriber(f"{ROOT}/*/bcast", on_answer),
                z.liveliness().declare_subscriber(f"{ROOT}/alive/*", on_alive, history=True)]
        token = z.liveliness().declare_token(f"{ROOT}/world")
        pubs = [z.declare_publisher(f"{ROOT}/{i}/sense", congestion_control=zenoh.CongestionControl.BLOCK)
                for i in range(robots)]
        deadline = time.monotonic() + wait_s
        while len(alive) < robots:
            if time.monotonic() > deadline:
                raise RuntimeError(f"{robots - len(alive)} of {robots} echo robots not up within {wait_s:g} s")
            woke.wait(0.2)
            woke.clear()
        missed, t0 = 0, time.perf_counter()
        for r in range(rounds):
            frame = struct.pack("<q", r) + bytes(frame_bytes - 8)
            with lock:
                answers[:] = [r, 0]
                done.clear()
                sent_at[0] = time.perf_counter()
            for p in pubs:
                p.put(frame)
            if not done.wait(round_timeout_s):
                missed += 1
        wall_s = time.perf_counter() - t0
        for d in (*pubs, *subs, token):
            d.undeclare()
    from world.process import latency_percentiles  # here: the echo robots import nothing of the world

    return {"robots": robots, "rounds": rounds, "frame_bytes": frame_bytes, "wall_s": round(wall_s, 3),
            "rounds_per_s": round(rounds / wall_s, 2), "missed_rounds": missed, **latency_percentiles(latency_ms)}


def robot(robot_id: int, connect: str, wait_s: float) -> int:
    """Answer every frame, in the Zenoh thread that delivers it as a robot does (agent/process.py Steering),
    until the world's token goes or a signal comes."""
    os.environ.setdefault("ZENOH_RUNTIME", ONE_ZENOH_RUNTIME)  # as a robot process runs
    done = threading.Event()
    on_ending_signals(lambda *_: done.set())
    with zenoh.open(client_config([connect], timeout_ms=int(wait_s * 1000))) as z:
        cmd = z.declare_publisher(f"{ROOT}/{robot_id}/cmd", congestion_control=zenoh.CongestionControl.BLOCK)
        bc = z.declare_publisher(f"{ROOT}/{robot_id}/bcast", congestion_control=zenoh.CongestionControl.BLOCK)

        def answer(sample):
            frame = sample.payload.to_bytes()
            bc.put(frame[:8] + bytes(BCAST_BYTES - 8))
            cmd.put(frame[:8] + bytes(CMD_BYTES - 8))

        sub = z.declare_subscriber(f"{ROOT}/{robot_id}/sense", answer)
        gone = z.liveliness().declare_subscriber(
            f"{ROOT}/world", lambda s: s.kind == zenoh.SampleKind.DELETE and done.set(), history=True)
        token = z.liveliness().declare_token(f"{ROOT}/alive/{robot_id}")
        while not done.wait(1.0):
            pass
        for d in (sub, token, gone, cmd, bc):
            d.undeclare()
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m deploy.floor", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="part", required=True)
    w = sub.add_parser("world", help="the router that sends the frames and counts the rounds")
    w.add_argument("--robots", type=int, required=True, help="echo robots to wait for and serve")
    w.add_argument("--rounds", type=int, default=100, help="lockstep rounds to time (default 100)")
    w.add_argument("--listen", required=True, help="Zenoh endpoint to listen on")
    w.add_argument("--frame-bytes", type=int, default=8000, help="bytes of each frame (default 8000: R = 100 m)")
    w.add_argument("--wait", type=float, default=120.0, help="seconds to wait for the robots (default 120)")
    w.add_argument("--round-timeout", type=float, default=5.0, help="seconds before a round counts as missed")
    w.add_argument("--out", help="write the figures (JSON) to this file too")
    r = sub.add_parser("robot", help="one echo robot")
    r.add_argument("--id", type=int, required=True, help="this echo robot's id")
    r.add_argument("--connect", required=True, help="Zenoh endpoint of the router")
    r.add_argument("--wait", type=float, default=60.0, help="seconds to wait for the router (default 60)")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    os.environ.setdefault("RUST_LOG", "error")
    if args.part == "robot":
        return robot(args.id, args.connect, args.wait)
    try:
        got = json.dumps(world(args.robots, args.rounds, args.listen, args.frame_bytes, args.wait,
                               args.round_timeout))
    except RuntimeError as exc:
        print(f"floor: {exc}", file=sys.stderr)
        return 1
    print(got, flush=True)
    if args.out:
        with open(args.out, "w") as f:
            f.write(got)
    return 0


if __name__ == "__main__":
    sys.exit(main())

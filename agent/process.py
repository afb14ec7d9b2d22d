"""The robot process: a thin Zenoh shell around the pure controller.

It subscribes only to its own sensor frame, publishes its broadcast and command, holds
a liveliness token, stops its wheels if frames stop for the watchdog period, goes on when
a dropped link comes back, and exits with a clear message when the world ends or is gone.
It imports neither world, viz nor rerun.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import random
import signal
import sys
import threading
import time

import zenoh

from agent.argtypes import positive_seconds
from agent.codec import WIRE_LAYOUT, WireError, pack_broadcast, pack_command, unpack_observation
from agent.controller import decide, initial_memory
from agent.params import params_from_dict
from agent.profiling import profiled
from agent.transport import DEFAULT_ENDPOINT, ONE_ZENOH_RUNTIME, client_config, keys, zenoh_reason
from agent.wire import Command
from agent.world_link import WorldLink

STOP = Command(tick=-1, v_mps=0.0, omega_radps=0.0)  # tick -1: not an answer to a frame
WAKE = object()  # put in the frame queue by the signal handler: the loop blocked on its next frame sees the stop
EXIT_OK, EXIT_NO_WORLD, EXIT_WORLD_GONE, EXIT_BAD_SETUP = 0, 3, 4, 2
# a world's token can go a moment before its end notice comes: a link lost this long is said to be
LOST_SAY_S = 0.5


def log(robot_id: int, msg: str) -> None:
    print(f"robot {robot_id}: {msg}", file=sys.stderr, flush=True)


def fetch_setup(session, scenario_key: str, wait_s: float, stop: threading.Event) -> dict | None:
    """Ask the world's queryable for parameters; retried until wait_s runs out (None once stop is set)."""
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline:
        if stop.is_set():
            return None
        for reply in session.get(scenario_key, timeout=1.0):
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_bytes())
        time.sleep(0.2)
    raise TimeoutError(f"no answer on {scenario_key} within {wait_s:g} s")


def run(robot_id: int, connect: list[str], run_id: str, wait_world_s: float, watchdog_s: float,
        world_timeout_s: float = 5.0, rejoin: bool = False) -> int:
    k = keys(run_id)
    stop = threading.Event()
    frames: queue.SimpleQueue = queue.SimpleQueue()  # in C: 0.8 us a frame against queue.Queue 3.5 us

    def on_signal(signum, frame):
        stop.set()
        frames.put(WAKE)  # SimpleQueue.put is reentrant, safe in a signal handler

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        session = zenoh.open(client_config(connect, timeout_ms=int(wait_world_s * 1000)))
    except zenoh.ZError as exc:
        log(robot_id, f"no world reachable at {', '.join(connect)} within {wait_world_s:g} s ({zenoh_reason(exc)})")
        return EXIT_NO_WORLD
    try:
        return _loop(session, robot_id, k, wait_world_s, watchdog_s, world_timeout_s, stop, frames, rejoin)
    finally:
        session.close()


def _loop(session, robot_id: int, k: dict, wait_world_s: float, watchdog_s: float, world_timeout_s: float,
          stop: threading.Event, frames: queue.SimpleQueue, rejoin: bool = False) -> int:
    try:
        setup = fetch_setup(session, k["scenario"], wait_world_s, stop)
        if setup is None:
            return EXIT_OK
        if setup.get("wire") != WIRE_LAYOUT:
            log(robot_id, f"the world's messages are laid out otherwise ({setup.get('wire') or 'not said'}; this "
                f"robot's: {WIRE_LAYOUT}): run one vformation version on every machine")
            return EXIT_BAD_SETUP
        params = params_from_dict(setup["params"])
        if not 0 <= robot_id < int(setup["robots"]):
            log(robot_id, f"id out of range: this run has robots 0..{int(setup['robots']) - 1}")
            return EXIT_BAD_SETUP
    except TimeoutError as exc:
        log(robot_id, f"no world for run {k['root']}: {exc}")
        return EXIT_NO_WORLD
    except (KeyError, ValueError, TypeError) as exc:
        log(robot_id, f"unusable scenario reply: {exc}")
        return EXIT_BAD_SETUP

    link = WorldLink()

    def on_frame(sample):  # Zenoh thread: no Zenoh calls, no blocking
        frames.put(sample.payload.to_bytes())

    def on_world_liveliness(sample):
        link.token(sample.kind == zenoh.SampleKind.PUT, time.monotonic())
        frames.put(None)  # wakes the loop

    def on_world_end(sample):
        link.end(sample.payload.to_bytes())
        frames.put(None)

    def on_world_hold(sample):
        link.hold(sample.payload.to_bytes())

    # a robot restarted mid-run joins as a follower, whatever its id (as in-process): the swarm has a leader
    memory = initial_memory(robot_id, robot_id == int(setup["leader"]) and not rejoin, int(setup["seed"]))
    instance = random.getrandbits(62)  # tells the world two processes claiming one id apart
    sub = session.declare_subscriber(k["sense"].format(id=robot_id), on_frame)
    end_sub = session.declare_subscriber(k["end"], on_world_end)
    hold_sub = session.declare_subscriber(k["hold"], on_world_hold)
    world_sub = session.liveliness().declare_subscriber(k["world_alive"], on_world_liveliness, history=True)
    cmd_pub = session.declare_publisher(k["cmd"].format(id=robot_id), congestion_control=zenoh.CongestionControl.BLOCK)
    bc_pub = session.declare_publisher(k["bcast"].format(id=robot_id),
                                       congestion_control=zenoh.CongestionControl.BLOCK)
    token = session.liveliness().declare_token(k["alive"].format(id=robot_id, instance=instance))
    last_frame = None  # the watchdog arms at the first frame: before it the wheels have never turned
    last_heard = time.monotonic()  # the world answered the setup query: the world timeout counts from here
    stopped_wheels = False
    dropped = False  # the world's token went without its end notice
    out_of_reach = False  # and that has been said
    no_router_since = None
    bad_frames = 0
    skipped_frames = 0
    last_tick = -1
    code = EXIT_OK
    try:
        while not stop.is_set():
            batch = _drain(frames, _wait_s(time.monotonic(), last_frame, stopped_wheels, watchdog_s,
                                           world_timeout_s))
            if stop.is_set():
                break
            if link.ended:
                cmd_pub.put(pack_command(STOP, instance))
                log(robot_id, "the world ended: wheels stopped, exiting")
                code = EXIT_WORLD_GONE
                break
            now = time.monotonic()
            if link.lost_for(now) > world_timeout_s:
                log(robot_id, f"world gone (its token went without its end notice, and it was not back within "
                    f"{world_timeout_s:g} s): exiting")
                code = EXIT_WORLD_GONE
                break
            if link.lost_since is not None:
                if not out_of_reach and link.lost_for(now) > LOST_SAY_S:
                    out_of_reach = True
                    log(robot_id, f"lost the world's link (the network, or the world died): waiting up to "
                        f"{world_timeout_s:g} s for it")
                dropped = True
            elif dropped:
                dropped = out_of_reach = False
                log(robot_id, "the link to the world dropped (this robot hung past its lease, or the network) "
                    "and is back: rejoining")
            batch = [b for b in batch if b is not None]
            obs, bad, error = _newest_valid(batch, last_tick)
            skipped_frames += max(0, len(batch) - 1 - bad)
            if bad and not bad_frames:
                log(robot_id, f"ignored a bad sensor frame: {error} [further ones are counted, not shown]")
            bad_frames += bad
            if obs is None:
                now = time.monotonic()
                routed = bool(list(session.info.routers_zid()))
                no_router_since = None if routed else no_router_since or now
                if (now - last_heard > world_timeout_s and not routed
                        and now - no_router_since > world_timeout_s):
                    # a SIGKILLed world takes its router with it, and its token's end may never reach us (it
                    # died before tick 0). While a router is there a silent world is waiting: for the other
                    # robots before tick 0, or a lockstep tick held for a stuck robot. The router's absence
                    # counts from when it was first missed: a robot let go after a long hang finds its link
                    # gone, and Zenoh brings it back within milliseconds
                    log(robot_id, f"world gone (no sensor frame for {world_timeout_s:g} s, no router): "
                        "wheels stopped, exiting")
                    code = EXIT_WORLD_GONE
                    break
                if last_frame is not None and now - last_frame > watchdog_s and not stopped_wheels:
                    stopped_wheels = True  # no frames: stop the wheels (the world holds v = 0)
                    cmd_pub.put(pack_command(STOP, instance))
                    if not link.holds_after(last_tick):  # a lockstep hold is no fault of the frames: not said
                        log(robot_id, f"no sensor frame for {watchdog_s:g} s: wheels stopped")
                continue
            last_tick = obs.tick
            last_frame = last_heard = time.monotonic()
            stopped_wheels = False
            cmd, bc, memory = decide(obs, memory, params)
            bc_pub.put(pack_broadcast(obs.tick, bc, instance))
            cmd_pub.put(pack_command(cmd, instance))
    finally:
        if bad_frames:
            log(robot_id, f"ignored {bad_frames} bad sensor frames in all")
        if skipped_frames:
            log(robot_id, f"skipped {skipped_frames} stale sensor frames (it fell behind)")
        token.undeclare()
        sub.undeclare()
        world_sub.undeclare()
        end_sub.undeclare()
        hold_sub.undeclare()
    return code


def _wait_s(now: float, last_frame: float | None, stopped_wheels: bool, watchdog_s: float,
            world_timeout_s: float) -> float:
    """How long to block for the next frame: until the watchdog falls due, and no longer than a fifth of the
    world timeout (to look for a silent world's router). A frame, the world's end or a signal wakes it sooner,
    so with 200 robot processes on two cores no robot wakes for nothing while a tick is slow (one that woke
    every 0.25 s was profiled waking 5 times a frame)."""
    wait_s = world_timeout_s / 5
    if last_frame is not None and not stopped_wheels:
        wait_s = min(wait_s, last_frame + watchdog_s - now + 0.001)  # just past: the check is strict
    return max(wait_s, 0.001)


def _drain(frames: queue.SimpleQueue, timeout_s: float) -> list:
    """Everything waiting (None marks news of the world's token or end), blocking up to timeout_s for the first."""
    try:
        batch = [frames.get(timeout=timeout_s)]
    except queue.Empty:
        return []
    while True:
        try:
            batch.append(frames.get_nowait())
        except queue.Empty:
            return batch


def _newest_valid(batch: list[bytes], last_tick: int):
    """(newest valid frame newer than last_tick or None, bad frames looked at, the first one's error).

    A late robot acts on the newest frame so it does not fall further behind; garbage that
    arrives after a good frame must not hide it."""
    bad, error = 0, ""
    for raw in reversed(batch):
        try:
            obs = unpack_observation(raw)
        except WireError as exc:
            bad, error = bad + 1, error or str(exc)
            continue
        if obs.tick > last_tick:
            return obs, bad, error
    return None, bad, error


def build_parser(prog: str = "python -m agent") -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog=prog, description="One robot of a vformation swarm, as its own process.")
    ap.add_argument("--id", type=int, required=True, help="robot id (0 is the leader)")
    ap.add_argument("--connect", action="append", default=None,
                    help=f"Zenoh endpoint of the world/router (repeatable; default {DEFAULT_ENDPOINT})")
    ap.add_argument("--run-id", default="default", help="run id the world was started with (default 'default')")
    ap.add_argument("--wait-world", type=positive_seconds, default=10.0,
                    help="seconds to wait for the world (default 10)")
    ap.add_argument("--watchdog", type=positive_seconds, default=1.0,
                    help="stop the wheels after this many seconds without a sensor frame (default 1)")
    ap.add_argument("--world-timeout", type=positive_seconds, default=5.0,
                    help="how long a world out of reach is waited for: its token gone without its end notice (a "
                    "dropped link: Zenoh reconnects), or no frame and no router (default 5; a world that is there "
                    "but silent is waited for)")
    ap.add_argument("--rejoin", action="store_true",
                    help="a restart mid-run: join as a follower even with the leader's id")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    os.environ.setdefault("RUST_LOG", "error")
    os.environ.setdefault("ZENOH_RUNTIME", ONE_ZENOH_RUNTIME)  # read when the first session opens; a set one wins
    return profiled(lambda: run(args.id, args.connect or [DEFAULT_ENDPOINT], args.run_id, args.wait_world,
                                args.watchdog, args.world_timeout, args.rejoin), f"robot-{args.id}")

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
import traceback

import zenoh

from agent.access import OPEN, Access, add_access_options
from agent.argtypes import non_negative_int, positive_seconds, run_id_arg
from agent.code_id import agent_code_id
from agent.codec import WIRE_LAYOUT, WireError, pack_broadcast, pack_command, unpack_frame
from agent.controller import decide, initial_memory
from agent.freshness import FrameAge
from agent.leads_file import LeadsFile
from agent.params import params_from_dict
from agent.profiling import CallbackProfile, profiled
from agent.startup import on_ending_signals, second_signal_ends
from agent.transport import (
    DEFAULT_ENDPOINT,
    DEFAULT_TLS_ENDPOINT,
    LEASE_MS,
    ONE_ZENOH_RUNTIME,
    client_config,
    close_or_end,
    endpoints_and_access,
    keys,
    token_of,
    unreached_hint,
    zenoh_reason,
)
from agent.warmup import warm_up
from agent.wire import LEADER, Command
from agent.world_link import WorldLink

STOP = Command(tick=-1, v_mps=0.0, omega_radps=0.0)  # tick -1: not an answer to a frame
WAKE = object()  # put in the wake-up queue by the signal handler: the main loop sees the stop at once
EXIT_OK, EXIT_FAILED, EXIT_NO_WORLD, EXIT_WORLD_GONE, EXIT_BAD_SETUP, EXIT_INTERRUPTED = 0, 1, 3, 4, 2, 130
# a world's token can go a moment before its end notice comes: a link lost this long is said to be
LOST_SAY_S = 0.5
# the world sending this id's frames to one other process this many frames on end, none to this one: it holds the id
# (this robot was cut off, and another started as it meanwhile; or two started at once): this one exits
REPLACED_FRAMES = 20
# the main loop woke this much later than it asked: the process was held (SIGSTOP, a suspended machine, no CPU)
HELD_SAY_S = 0.5
# the watchdog looks twice, this far apart: a robot let go after a SIGSTOP finds its watchdog past due at once, the
# frames queued meanwhile not yet in (they come within a few ms); it said "no sensor frame" with ten frames queued
SECOND_LOOK_S = 0.05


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


def id_holder(session, k: dict, robot_id: int) -> int | None:
    """The instance of a process whose token holds robot_id now (None: the id is free)."""
    for reply in session.liveliness().get(k["alive"].format(id=robot_id, instance="*"), timeout=2.0):
        token = token_of(str(reply.ok.key_expr), k["root"]) if reply.ok is not None else None
        if token is not None and token[0] == robot_id:
            return token[1]
    return None


def wait_id_free(session, k: dict, robot_id: int, stop: threading.Event) -> int | None:
    """Wait while another process holds robot_id's token, up to its lease and two seconds (a robot killed while cut
    off, or hung, keeps it that long: a hung one's went 1.9-2.1 s after it hung); the holder's instance if it still
    does. The world never hands a held id to a second process: started anyway, that one would run unanswered to
    the end."""
    holder = id_holder(session, k, robot_id)
    deadline = time.monotonic() + LEASE_MS / 1000 + 2.0
    if holder is not None:
        log(robot_id, f"another process holds this id (its token alive/{robot_id}/{holder}): waiting up to "
            f"{deadline - time.monotonic():.0f} s for it to go")
    while holder is not None and time.monotonic() < deadline and not stop.wait(0.2):
        holder = id_holder(session, k, robot_id)
    return holder


def run(robot_id: int, connect: list[str], run_id: str, wait_world_s: float, watchdog_s: float,
        world_timeout_s: float = 5.0, rejoin: bool = False, access: Access = OPEN, other_code: bool = False,
        leads_file: str | None = None) -> int:
    k = keys(run_id)
    stop = threading.Event()
    # wakes the main loop: news of the world (its token, its end), a signal, a decision that failed
    wake: queue.SimpleQueue = queue.SimpleQueue()

    def on_signal(signum, frame):
        stop.set()
        wake.put(WAKE)  # SimpleQueue.put is reentrant, safe in a signal handler

    # while it connects there is nothing to close, and a handler would run only once zenoh.open returns (up to
    # --wait-world later: vform robots waited its 5 s grace and killed robots waiting for a world): the signals'
    # default ends it at once
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    try:
        session = zenoh.open(client_config(connect, timeout_ms=int(wait_world_s * 1000), access=access))
    except zenoh.ZError as exc:
        log(robot_id, f"no world reachable at {', '.join(connect)} within {wait_world_s:g} s ({zenoh_reason(exc)}"
            f"{unreached_hint(connect, access)})")
        return EXIT_NO_WORLD
    on_ending_signals(on_signal)
    second_signal_ends(f"robot {robot_id}: a second signal: ended at once, closing nothing", EXIT_INTERRUPTED)
    code = EXIT_FAILED  # a traceback's, if the loop raises
    try:
        code = _loop(session, robot_id, k, wait_world_s, watchdog_s, world_timeout_s, stop, wake, rejoin, other_code,
                     leads_file)
        return code
    finally:
        close_or_end(session, f"robot {robot_id}", code)


def _loop(session, robot_id: int, k: dict, wait_world_s: float, watchdog_s: float, world_timeout_s: float,
          stop: threading.Event, wake: queue.SimpleQueue, rejoin: bool = False, other_code: bool = False,
          leads_file: str | None = None) -> int:
    try:
        setup = fetch_setup(session, k["scenario"], wait_world_s, stop)
        if setup is None:
            return EXIT_OK
        if setup.get("wire") != WIRE_LAYOUT:
            log(robot_id, f"the world's messages are laid out otherwise ({setup.get('wire') or 'not said'}; this "
                f"robot's: {WIRE_LAYOUT}): run one vformation version on every machine")
            return EXIT_BAD_SETUP
        if (theirs := setup.get("agent_code")) != (mine := agent_code_id()):
            text = (f"this machine's agent code ({mine}) is not the world's ({theirs or 'not said'}): its robots "
                    "would run another controller than the run says")
            if not other_code:
                log(robot_id, f"{text}; run one vformation version on every machine (or --other-code)")
                return EXIT_BAD_SETUP
            log(robot_id, f"warning: {text} (--other-code: running anyway)")
            for _ in session.get(f"{k['scenario']}?id={robot_id};other_code={mine}", timeout=2.0):
                pass  # the world's summary names the robots running other code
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
    holder = wait_id_free(session, k, robot_id, stop)
    if stop.is_set():
        return EXIT_OK
    if holder is not None:
        log(robot_id, f"robot {robot_id} is running in another process (token alive/{robot_id}/{holder}): not "
            "starting a second one (was one id given twice?)")
        return EXIT_BAD_SETUP

    link = WorldLink()
    # a robot restarted mid-run joins as a follower, whatever its id (as in-process): the swarm has a leader
    memory = initial_memory(robot_id, robot_id == int(setup["leader"]) and not rejoin, int(setup["seed"]))
    instance = random.getrandbits(62)  # tells the world two processes claiming one id apart
    cmd_pub = session.declare_publisher(k["cmd"].format(id=robot_id), congestion_control=zenoh.CongestionControl.BLOCK)
    bc_pub = session.declare_publisher(k["bcast"].format(id=robot_id),
                                       congestion_control=zenoh.CongestionControl.BLOCK)
    lead = LeadsFile(leads_file, lambda text: log(robot_id, text))
    lead.set(memory.role == LEADER)  # the first leader from the start, as the world's status has it before tick 0
    steer = Steering(robot_id, memory, params, instance, cmd_pub, bc_pub, stop, wake, lead)
    warm_up(robot_id, memory, params)  # before the token: the world waits for it, the run's first ticks do not

    def on_world_liveliness(sample):
        link.token(sample.kind == zenoh.SampleKind.PUT, time.monotonic())
        wake.put(None)

    def on_world_end(sample):
        link.end(sample.payload.to_bytes())
        wake.put(None)

    def on_world_hold(sample):
        link.hold(sample.payload.to_bytes())

    profile = CallbackProfile(f"robot-{robot_id}-frames")
    sub = session.declare_subscriber(k["sense"].format(id=robot_id), profile.wrap(steer.on_frame))
    end_sub = session.declare_subscriber(k["end"], on_world_end)
    hold_sub = session.declare_subscriber(k["hold"], on_world_hold)
    world_sub = session.liveliness().declare_subscriber(k["world_alive"], on_world_liveliness, history=True)
    token = session.liveliness().declare_token(k["alive"].format(id=robot_id, instance=instance))
    last_heard = time.monotonic()  # the world answered the setup query: the world timeout counts from here
    out_of_reach = False  # and that has been said
    no_router_since = None
    code = EXIT_OK
    try:
        while not stop.is_set():
            asleep_from = time.monotonic()
            asked_s = _wait_s(asleep_from, steer.last_frame, steer.stopped_wheels, watchdog_s, world_timeout_s)
            _drain(wake, asked_s)
            held_s = time.monotonic() - asleep_from - asked_s
            if held_s > HELD_SAY_S:  # what follows (frames skipped, the link dropped and back) is told by this
                log(robot_id, f"this process was held at least {held_s:.1f} s (stopped, or starved of CPU): going on")
            if steer.error is not None:
                log(robot_id, f"failed deciding on tick {steer.error[0]}'s frame:\n{steer.error[1]}")
                code = EXIT_FAILED
                break
            if steer.restarted is not None:
                log(robot_id, f"the world restarted its clock (a frame of tick {steer.restarted[1]} after tick "
                    f"{steer.restarted[0]}): a new world under this run id, and this robot's memory is of the run "
                    "before; wheels stopped, exiting (start the robots again, or give the new run its own id)")
                cmd_pub.put(pack_command(STOP, instance))
                code = EXIT_WORLD_GONE
                break
            if steer.replaced_run >= REPLACED_FRAMES and steer.replaced_by is not None:
                log(robot_id, f"the world sends this id's frames to another process (instance {steer.replaced_by}, "
                    f"{REPLACED_FRAMES} on end): it holds the id (started while this one was cut off, or with it); "
                    "exiting")
                code = EXIT_BAD_SETUP
                break
            if stop.is_set():
                break
            if link.untold_return():
                out_of_reach = False
                log(robot_id, "the link to the world dropped (this robot hung past its lease, or the network) "
                    "and is back: rejoining")
            if link.ended:
                steer.done = True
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
            last_frame = steer.last_frame
            if last_frame is not None:
                last_heard = max(last_heard, last_frame)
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
            if last_frame is not None and now - last_frame > watchdog_s and not steer.stopped_wheels:
                # a sleep, not a wait for wake-ups: those it took (the world's token back) went untold a second
                time.sleep(SECOND_LOOK_S)
                if time.monotonic() - steer.last_frame <= watchdog_s or stop.is_set():
                    continue  # frames after all (a hang just ended), or stopping: the next pass judges
                # no frames: stop the wheels (the world holds v = 0). A frame answered meanwhile is no matter:
                # the world keeps a tick's answer over a stop that comes after it (world/inbox.py)
                steer.stopped_wheels = True
                cmd_pub.put(pack_command(STOP, instance))
                if not link.holds_after(steer.last_tick):  # a lockstep hold is no fault of the frames: not said
                    log(robot_id, f"no sensor frame for {watchdog_s:g} s: wheels stopped")
    finally:
        steer.done = True
        sub.undeclare()  # first: no frame is answered while the rest goes
        lead.set(False)
        profile.close()
        if steer.bad_frames:
            log(robot_id, f"ignored {steer.bad_frames} bad sensor frames in all")
        if steer.foreign_frames:
            log(robot_id, f"ignored {steer.foreign_frames} sensor frames for another process in all")
        if steer.stale_frames:
            log(robot_id, f"ignored {steer.stale_frames} sensor frames no newer than one answered")
        if steer.late_frames:
            log(robot_id, f"skipped {steer.late_frames} sensor frames that came after their tick's deadline "
                "(realtime: this robot fell behind)")
        token.undeclare()
        world_sub.undeclare()
        end_sub.undeclare()
        hold_sub.undeclare()
    return code


class Steering:
    """The robot's answer to each sensor frame, given in the Zenoh thread that delivers it: decode, decide,
    publish. Answering there, not in the main thread, saves waking that thread every tick: with 201 robot
    processes on two cores a robot's CPU a tick fell 13 % and the realtime commands that missed their tick from
    36-46 % to 23-24 % (`vform bench transport`, alternating, two runs each). The main thread watches the
    world and the watchdog, which read last_frame, stopped_wheels and last_tick."""

    def __init__(self, robot_id: int, memory, params, instance: int, cmd_pub, bc_pub, stop: threading.Event,
                 wake: queue.SimpleQueue, lead: LeadsFile):
        self.robot_id, self.memory, self.params, self.instance, self.lead = robot_id, memory, params, instance, lead
        self.cmd_pub, self.bc_pub, self.stop, self.wake = cmd_pub, bc_pub, stop, wake
        self.last_tick = -1
        self.last_frame: float | None = None  # the watchdog arms at the first frame: before it the wheels never turned
        self.stopped_wheels = False
        self.bad_frames = self.stale_frames = self.late_frames = self.foreign_frames = 0
        self.replaced_by: int | None = None  # the process the last frame not for this one was for
        self.replaced_run = 0  # frames on end for that process, none for this one
        self.restarted: tuple[int, int] | None = None  # (the last tick answered, the older one a frame then had)
        self.age = FrameAge()
        self.done = False  # the main thread is ending: no more answers
        self.error: tuple[int, str] | None = None  # (tick, traceback) of a decision that raised: the robot ends

    def on_frame(self, sample) -> None:
        if self.done or self.stop.is_set() or self.error is not None:
            return
        arrived = time.perf_counter()  # the world's clock too, on one machine (another's: FrameAge copes)
        try:
            obs, stamp, to = unpack_frame(sample.payload.to_bytes())
        except WireError as exc:
            if not self.bad_frames:
                log(self.robot_id, f"ignored a bad sensor frame: {exc} [further ones are counted, not shown]")
            self.bad_frames += 1
            return
        if to != self.instance:  # not the world's frame for this process: one of the far future froze a robot
            if not self.foreign_frames:
                log(self.robot_id, f"ignored a sensor frame for {'no' if to is None else 'another'} process "
                    f"(to {to}, this one {self.instance}): not from the world, or the world holds this id for "
                    "another process [further ones are counted, not shown]")
            self.foreign_frames += 1
            self.replaced_by, self.replaced_run = to, self.replaced_run + 1 if to == self.replaced_by else 1
            if self.replaced_run == REPLACED_FRAMES:
                self.wake.put(None)  # the main loop says so and exits
            return
        self.replaced_run = 0
        if obs.tick <= self.last_tick:  # a duplicate, or a world that restarted its clock
            if obs.tick < self.last_tick and self.restarted is None:
                # the world sends this process each tick once, in order: an older one is a new world under this
                # run id, serving tick 0 on, and this robot's memory is of the run before
                self.restarted = (self.last_tick, obs.tick)
                self.wake.put(None)
            self.stale_frames += 1
            return
        if stamp is not None and self.age.too_late(arrived, *stamp):
            # realtime, and this robot fell behind: the frame came after its tick's deadline, so its answer would
            # be late, and acted on only if the newer frame (out already) were answered late too
            self.late_frames += 1
            self.last_frame = time.monotonic()  # the world is there: no watchdog stop
            return
        try:
            cmd, bc, self.memory = decide(obs, self.memory, self.params)
            self.bc_pub.put(pack_broadcast(obs.tick, bc, self.instance))
            self.cmd_pub.put(pack_command(cmd, self.instance))
            self.lead.set(bc.role == LEADER)  # a file written only as the role changes: an heir, a leader gone
        except Exception:
            if not self.done:  # a put on publishers undeclared as the robot ends is no failure
                self.error = (obs.tick, traceback.format_exc())
                self.wake.put(None)
            return
        self.last_tick, self.last_frame, self.stopped_wheels = obs.tick, time.monotonic(), False


def _wait_s(now: float, last_frame: float | None, stopped_wheels: bool, watchdog_s: float,
            world_timeout_s: float) -> float:
    """How long the main loop sleeps: until the watchdog falls due, and no longer than a fifth of the world
    timeout (to look for a silent world's router). The world's token or end, a signal or a failed decision wakes
    it sooner; frames do not (Steering answers them in Zenoh's thread), so it wakes about once a second."""
    wait_s = world_timeout_s / 5
    if last_frame is not None and not stopped_wheels:
        wait_s = min(wait_s, last_frame + watchdog_s - now + 0.001)  # just past: the check is strict
    return max(wait_s, 0.001)


def _drain(wake: queue.SimpleQueue, timeout_s: float) -> None:
    """Sleep up to timeout_s for a wake-up, then take every other one waiting."""
    try:
        wake.get(timeout=timeout_s)
    except queue.Empty:
        return
    while True:
        try:
            wake.get_nowait()
        except queue.Empty:
            return


PROG = "python -m agent"  # vform agent gives its own name


def build_parser(prog: str = PROG) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog=prog, description="One robot of a vformation swarm, as its own process.",
        epilog=f"exit codes: {EXIT_OK} stopped by SIGINT/SIGTERM/SIGHUP/SIGQUIT; {EXIT_FAILED} a decision failed; "
        f"{EXIT_BAD_SETUP} unusable setup (id out of range, another vformation version's message layout or agent "
        f"code, the id held by another process); {EXIT_NO_WORLD} no world reachable; {EXIT_WORLD_GONE} the world "
        f"ended or is gone; {EXIT_INTERRUPTED} a second signal (ended at once, its Zenoh session not closed)")
    ap.add_argument("--id", type=non_negative_int, required=True, help="robot id (0 is the leader)")
    ap.add_argument("--connect", action="append", default=None,
                    help=f"Zenoh endpoint of the world/router (repeatable; default {DEFAULT_ENDPOINT}, with --tls "
                    f"{DEFAULT_TLS_ENDPOINT})")
    ap.add_argument("--run-id", type=run_id_arg, default="default",
                    help="run id the world was started with (default 'default')")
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
    add_access_options(ap, part=True)
    ap.add_argument("--leads-file", metavar="FILE",
                    help="a file that is there while this robot's broadcasts say it leads (vform robots gives each "
                    "robot one in its folder, so that vform kill leader and vform ps on this host know who leads)")
    ap.add_argument("--other-code", action="store_true",
                    help="run even though this machine's agent code differs from the world's (refused otherwise)")
    return ap


def main(argv: list[str] | None = None, prog: str = PROG) -> int:
    ap = build_parser(prog)
    args = ap.parse_args(argv)
    connect, access = endpoints_and_access(ap, args, args.connect, "--connect")
    try:
        access = access.for_robot(args.id)  # its own certificate, if the folder has one
    except ValueError as exc:
        ap.error(str(exc))
    os.environ.setdefault("RUST_LOG", "error")
    os.environ.setdefault("ZENOH_RUNTIME", ONE_ZENOH_RUNTIME)  # read when the first session opens; a set one wins
    return profiled(lambda: run(args.id, connect, args.run_id, args.wait_world, args.watchdog, args.world_timeout,
                                args.rejoin, access, args.other_code, args.leads_file),
                    f"robot-{args.id}")

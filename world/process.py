"""The world process: embedded Zenoh router, physics, sensing and relay for a swarm of robot processes."""

from __future__ import annotations

import argparse
import json
import random
import re
import shlex
import signal
import socket
import sys
import threading
import time
from array import array
from collections import deque
from dataclasses import replace
from pathlib import Path

import numpy as np
import zenoh

from agent.access import OPEN, Access, add_access_options, identities_said, tls_problems
from agent.argtypes import non_negative_int, output_file, positive_metres, positive_seconds, run_id_arg
from agent.code_id import agent_code_id
from agent.codec import WIRE_LAYOUT, pack, pack_observation
from agent.params import params_to_dict
from agent.profiling import profiled
from agent.startup import on_ending_signals, second_signal_ends
from agent.transport import (
    DEFAULT_ENDPOINT,
    DEFAULT_TLS_ENDPOINT,
    TICK_TIMEOUT_S,
    client_config,
    close_or_end,
    endpoints_and_access,
    keys,
    logger_of,
    router_config,
    token_of,
    unreached_hint,
    zenoh_reason,
)
from agent.world_link import end_notice, hold_notice, notice_value
from world.ending import note_ending
from world.faults import apply_fault, due_faults, faults_from_json
from world.files import DISK_ERRORS, write_text
from world.fingerprint import provenance
from world.inbox import Inbox
from world.monitor import RunMonitor, heard_fields, tracer
from world.progress import Progress, add_trace_option, stderr_behind
from world.scenario import Scenario, ScenarioError, load_scenario
from world.shapes import Circle, Rect
from world.step import BroadcastTable, WorldConfig, advance, channel_generator, initial_state, sense

EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_NO_ROBOTS, EXIT_INTERRUPTED = 0, 1, 2, 3, 130
RAW_NEVER_WAKES = 1 << 62  # World.wake_at that no count of queued robot messages reaches
MODES = ("lockstep", "realtime")
OVERLOAD_WINDOW_TICKS = 100  # realtime: the late fraction is judged over this many ticks (10 s at dt = 0.1 s)
OVERLOAD_LATE_FRACTION = 0.5
HISTORY_TICKS = 600  # the world/state messages kept for a logger to fill in from (60 s at dt = 0.1 s)
LOGGER_WAIT_S = 5.0  # how long a finished world keeps its router up for a logger not yet done
HOLD_SAY_S = 0.5  # lockstep: a wait for the robots' answers this long is said on world/hold (their watchdog is 1 s)


def latency_percentiles(latency_ms) -> dict:
    """latency_p50_ms and latency_p99_ms of the latencies; None when no command came (every robot dead, or stopped
    at once) rather than NaN, which is not JSON. The transport floor (deploy/floor.py) reports its own so too."""
    p50, p99 = np.percentile(latency_ms, (50, 99)).tolist() if len(latency_ms) else (None, None)
    return {"latency_p50_ms": None if p50 is None else round(p50, 3),
            "latency_p99_ms": None if p99 is None else round(p99, 3)}


class LateWindow:
    """Realtime: the fraction of commands that missed their tick, over windows of OVERLOAD_WINDOW_TICKS ticks.
    A machine that cannot keep the swarm at its clock gives a run whose robots act on frames a tick or more
    old: it shows the machine, not the controller (201 robots here: 98.5 % late, 24 contacts, never formed)."""

    def __init__(self, ticks: int = OVERLOAD_WINDOW_TICKS):
        self.ticks, self.n, self.late, self.expected = ticks, 0, 0, 0

    def add(self, late: int, expected: int) -> float | None:
        """One tick's counts; at the end of each window its late fraction, else None."""
        self.n, self.late, self.expected = self.n + 1, self.late + late, self.expected + expected
        if self.n < self.ticks:
            return None
        frac = self.late / max(1, self.expected)
        self.n = self.late = self.expected = 0
        return frac


class LatencyLog:
    """Realtime: each command's time from its tick's frames going out to its arrival, late ones too. Taken only
    from the commands in by their deadline, the figures left out every late one: 82 % of the commands late, and
    a p99 of 77 ms, under the 100 ms tick."""

    KEEP_TICKS = 64  # a command later than this is not timed (it is stale: a newer one holds by then)

    def __init__(self):
        self.ms = array("d")  # 8 bytes each (a list of floats took 32: 190 MB for a whole 3,000 s `large` run)
        self.sent_at: dict[int, float] = {}  # tick -> when its frames went out
        self.timed: dict[int, int] = {}  # robot id -> the tick of its last command timed

    def sent(self, tick: int, at_s: float) -> None:
        self.sent_at[tick] = at_s
        self.sent_at.pop(tick - self.KEEP_TICKS, None)

    def take(self, cmds: dict, robots) -> None:
        """The latest commands (robot id -> (Command, arrival s)) of robots, each timed once: an answer on time
        at its own tick's deadline, a late one at the next deadline it is in by."""
        for i in robots:
            c = cmds.get(i)
            if c is None or self.timed.get(i) == c[0].tick or c[0].tick not in self.sent_at:
                continue  # none yet, timed already, or a watchdog stop (tick -1) or one too old
            self.timed[i] = c[0].tick
            self.ms.append((c[1] - self.sent_at[c[0].tick]) * 1000.0)


def scenario_reply(s: Scenario, seed: int, run_id: str, world_instance: int | None = None,
                   provenance: dict | None = None) -> bytes:
    """What world/scenario answers: enough for a robot to set itself up, and for a logger to draw. world_instance:
    the world process's random number, which its world/state messages carry (a logger records only those);
    provenance: what made the run (world/fingerprint.py), so that its recording says so."""
    obstacles = []
    for o in s.all_obstacles:
        if isinstance(o, Circle):
            obstacles.append({"kind": "circle", "x_m": o.x_m, "y_m": o.y_m, "radius_m": o.radius_m})
        elif isinstance(o, Rect):
            obstacles.append({"kind": "rect", "x_m": [o.x_min_m, o.x_max_m], "y_m": [o.y_min_m, o.y_max_m]})
    return json.dumps({
        "run_id": run_id, "scenario": s.name, "variant": s.variant, "robots": s.robots, "leader": 0, "seed": seed,
        "sensing_radius_m": s.sensing_radius_m, "body_radius_m": s.body_radius_m,
        "arena": {"x_m": s.arena_x_m, "y_m": s.arena_y_m} if s.arena_x_m else None,
        "obstacles": obstacles, "params": params_to_dict(s.params),
        "time_limit_s": s.time_limit_s, "settle_after_leader_m": s.settle_after_leader_m,
        "formed_hold_s": s.formed_hold_s, "wire": WIRE_LAYOUT, "agent_code": agent_code_id(),
        **({} if world_instance is None else {"world": world_instance}), **(provenance or {}),
    }).encode()


def state_dict(state, table: BroadcastTable, v, w, monitor: RunMonitor, new_events: list) -> dict:
    """The world/state message: ground truth of one tick, for loggers and tools."""
    smp = monitor.last
    states, roles, targets = heard_fields(table)
    return {
        "tick": state.tick, "time_s": state.time_s,
        "pose": state.pose.ravel().tolist(), "alive": state.alive.tolist(),
        "v_mps": np.asarray(v).tolist(), "omega_radps": np.asarray(w).tolist(),
        "state": states.tolist(), "role": roles.tolist(), "target": targets.tolist(),
        "contacts": state.contacts, "leader": monitor.leader(state, table),
        "in_slot": smp.in_slot, "followers": smp.followers,
        "max_abs_el_frac": smp.max_abs_el_frac, "max_abs_ephi_rad": smp.max_abs_ephi_rad,
        "formed": smp.ok, "settled": monitor.tracker.settle_time_s is not None, "events": new_events,
    }


def _write_status(path: Path, state, monitor: RunMonitor, leader: int | None, request: dict | None = None) -> None:
    """Sim time for tools that hold no Zenoh session (the launcher schedules faults by it, or carries out
    the world's request: {"seq", "kind", "robots"} while the lockstep clock holds for it; vform kill leader
    signals the robot that leads now, an heir once the first leader died)."""
    tmp = path.with_suffix(".tmp")
    write_text(tmp, json.dumps({"tick": state.tick, "time_s": state.time_s, "alive": int(state.alive.sum()),
                            "formed": monitor.tracker.first_formed_s is not None, "leader": leader,
                            "request": request}))
    tmp.replace(path)


class World:
    def __init__(self, s: Scenario, seed: int, run_id: str, listen: list[str], mode: str,
                 tick_timeout_s: float, quiet: bool, access: Access = OPEN, connect: list[str] = ()):
        self.s, self.seed, self.run_id, self.mode = s, seed, run_id, mode
        self.k = keys(run_id)
        self.cfg = WorldConfig.from_scenario(s)
        self.n = s.robots
        self.tick_timeout_s = tick_timeout_s
        self.quiet = quiet
        self.stop = threading.Event()
        self.wake = threading.Event()
        self.wake_at = 1  # robot messages queued before their callback wakes the world thread (_collect_lockstep)
        self.csv = None  # a viz.trajectory_csv.TrajectoryCsv (--csv-out): each tick's state as rows
        self.provenance: dict = {}  # world/fingerprint.py: in the scenario reply and the summary
        self.inbox = Inbox(self.n, self.k["root"], s.params.v_max_mps, s.params.omega_max_radps, quiet)
        self.tokens: set[int] = set()
        self.other_code: dict[int, str] = {}  # robots that said they run with other agent code (--other-code)
        self.lively: deque = deque()  # (up, id, instance) robot token changes from the Zenoh thread
        self.changes: deque = deque()  # (up, id): robots come alive or gone, by the token holding their id
        # its own router by default; with connect, a client of routers the user runs (zenohd, vform router)
        self.session = zenoh.open(client_config(connect, access=access) if connect else
                                  router_config(listen, access=access))
        self.missed_ticks = 0
        self.instance = random.getrandbits(62)  # in world/state: a world started again under this run id is another
        self.loggers_up: set[int] = set()  # the instances of the loggers whose tokens are up
        self.status_path: Path | None = None
        self.run_past_formation = False
        self.latency = LatencyLog()  # realtime: every command's sense-to-command time
        self.late_cmds = 0
        self.expected_cmds = 0
        self.frames_out = 0  # realtime: sensor frames put out, to tell those never answered (a robot behind skips)
        self.late_window = LateWindow()
        self.overload_warned = False
        self.faults: list = []  # lockstep: the schedule the clock holds for (the launcher carries it out)
        self.fault_timeout_s = 30.0
        self.requests = 0
        self.last_tick = -1  # the last tick served, for the end notice
        self.leader: int | None = 0  # the robot leading at the last tick served (the status file's): robot 0 first
        self.history: deque = deque(maxlen=HISTORY_TICKS)  # (tick, world/state payload), for a logger to fill in
        self.loggers_seen: set[int] = set()  # every logger whose token was up in the run: each is waited for at the end
        self.loggers_done: set[int] = set()  # those that said logger/done
        self.logger_news = threading.Event()  # a logger/done came
        self.logger_gone = threading.Event()  # the launcher's word (SIGUSR1): the logger's process has exited
        self.own_logger: int | None = None  # that logger's instance (--own-logger), if the launcher said it

    # -- Zenoh callbacks: append and wake, nothing else
    def _on_msg(self, kind):
        def cb(sample):
            raw = self.inbox.raw
            raw.append((kind, str(sample.key_expr), sample.payload.to_bytes(), time.perf_counter()))
            if len(raw) >= self.wake_at:
                self.wake.set()
        return cb

    def _on_alive(self, sample):
        key = str(sample.key_expr)
        logger = logger_of(key, self.k["root"])
        if logger is not None:
            if sample.kind == zenoh.SampleKind.PUT:
                self.loggers_up.add(logger)
                self.loggers_seen.add(logger)
            else:
                self.loggers_up.discard(logger)
            self.wake.set()
            return
        token = token_of(key, self.k["root"])
        if token is not None:
            self.lively.append((sample.kind == zenoh.SampleKind.PUT, *token))
            self.wake.set()

    def _on_scenario(self, query, reply: bytes) -> None:
        """world/scenario: the setup reply. Asked with ?id=N;other_code=CODE, a robot says it runs with other agent
        code than the world's (--other-code), and the summary names it; parameters that are not that are ignored."""
        code, robot = query.parameters.get("other_code"), query.parameters.get("id")
        if code and robot and re.fullmatch(r"[0-9a-f]{12}", code) and robot.isdecimal() and int(robot) < self.n:
            self.other_code[int(robot)] = code
        query.reply(query.key_expr, reply)

    def _on_history(self, query) -> None:
        """world/history?from=A;to=B: the states of ticks A..B still kept, one reply each, oldest first."""
        try:
            first, last = int(query.parameters.get("from")), int(query.parameters.get("to"))
        except (TypeError, ValueError):
            return  # no reply: the asker's get ends empty
        for tick, payload in list(self.history):  # a copy: the world thread appends meanwhile
            if first <= tick <= last:
                query.reply(query.key_expr, payload)

    def _on_logger_done(self, sample) -> None:
        """logger/done, {"ticks": N, "instance": I} from a logger; garbage on the key does not end the wait for it."""
        payload = sample.payload.to_bytes()
        instance = notice_value(payload, "instance")
        if notice_value(payload, "ticks") is not None and instance is not None:
            self.loggers_done.add(instance)
            self.logger_news.set()

    def see_the_logger_off(self, timeout_s: float = LOGGER_WAIT_S) -> None:
        """Keep the router up after the run until every logger seen in it says it has every tick it could get, for
        up to timeout_s, saying the end every half second: a logger hung past the lease at the run's end gets its
        link back (Zenoh reconnects it), hears the end and fills in what it missed from world/history. One done
        does not end the wait for another (someone else recording the run, done at once, ended it for the run's
        own logger, hung: it lost 29 of 51 ticks)."""
        deadline = time.monotonic() + timeout_s
        said_gone = False
        while time.monotonic() < deadline:
            waiting = set(self.loggers_seen) - set(self.loggers_done)  # copies: Zenoh's threads add meanwhile
            if self.logger_gone.is_set():  # the launcher's was killed: it never says it is done, and its token is gone
                if not said_gone:
                    print("world: the logger's process has exited: not waiting for it", file=sys.stderr)
                    said_gone = True
                if self.own_logger is not None:
                    waiting.discard(self.own_logger)  # another, hung past the lease, has no token either: still waited
                else:  # which one is not known: only those whose tokens are up (a hung one looks alike)
                    waiting &= set(self.loggers_up)
            if not waiting:
                return
            self._say_end()
            self.logger_news.wait(0.5)
            self.logger_news.clear()

    def _say_hold(self, served_tick: int) -> None:
        self.session.put(self.k["hold"], hold_notice(served_tick), congestion_control=zenoh.CongestionControl.BLOCK)

    def _say_end(self) -> None:
        self.session.put(self.k["end"], end_notice(self.last_tick), congestion_control=zenoh.CongestionControl.BLOCK)

    def open(self) -> None:
        z = self.session
        reply = scenario_reply(self.s, self.seed, self.run_id, self.instance, self.provenance)
        self._decls = [
            z.declare_subscriber(self.k["cmd_all"], self._on_msg("cmd")),
            z.declare_subscriber(self.k["bcast_all"], self._on_msg("bcast")),
            z.liveliness().declare_subscriber(self.k["alive_all"], self._on_alive, history=True),
            z.declare_queryable(self.k["scenario"], lambda q: self._on_scenario(q, reply)),
            z.declare_queryable(self.k["history"], self._on_history),
            z.declare_subscriber(self.k["logger_done"], self._on_logger_done),
        ]
        self.token = z.liveliness().declare_token(self.k["world_alive"])
        self.state_pub = z.declare_publisher(self.k["state"], congestion_control=zenoh.CongestionControl.BLOCK)
        self.sense_pub = [z.declare_publisher(self.k["sense"].format(id=i),
                                              congestion_control=zenoh.CongestionControl.BLOCK)
                          for i in range(self.n)]

    def close(self, code: int = EXIT_OK) -> None:
        """The run's end said, and the session closed: or, with the router it joined unreachable, the process
        ended with code 3 s into the close (close_or_end). Called last, with the files written."""
        try:
            # before the token goes: a client that sees the token go without this lost its link instead (it
            # waits for the world to come back, and rejoins)
            self._say_end()
            self.token.undeclare()
            for d in self._decls:
                d.undeclare()
        except Exception:
            pass
        close_or_end(self.session, "world", code)

    def _take_tokens(self) -> None:
        """Robot token changes into robot changes (self.changes), in the order they came: an id is held by
        the process that declared its token while the id was free, and the robot is gone when that token
        goes. A token declared for a held id is a second claimant, counted and never promoted: it would keep
        a dead robot alive (Zenoh reports a key gone only when its last token is)."""
        while self.lively:
            up, rid, instance = self.lively.popleft()
            if not 0 <= rid < self.n:
                continue
            holder = self.inbox.instance.get(rid)
            if up and holder is None:
                self.inbox.claim(rid, instance)
                self.changes.append((True, rid))
            elif up and holder != instance:
                self.inbox.count("duplicate_id", f"alive/{rid}: a second process declares robot {rid}'s token")
            elif not up and holder == instance:
                self.inbox.release(rid)
                self.changes.append((False, rid))

    def _liveliness(self) -> list[tuple[bool, int]]:
        self._take_tokens()
        changes = []
        while self.changes:
            up, rid = self.changes.popleft()
            (self.tokens.add if up else self.tokens.discard)(rid)
            changes.append((up, rid))
        return changes

    def wait_for_robots(self, timeout_s: float, logger: bool = False) -> list:
        """Block until every expected robot (and the logger, if asked) holds its token; returns what is
        missing on timeout or stop."""
        deadline = time.monotonic() + timeout_s
        last_note = 0.0
        while True:
            self._liveliness()
            missing = sorted(set(range(self.n)) - self.tokens)
            if logger and not self.loggers_up:
                missing.append("logger")
            if not missing or self.stop.is_set():  # stopped (a signal) before the first look too
                return missing
            now = time.monotonic()
            if now > deadline:
                return missing
            if now - last_note > 2.0 and not self.quiet:
                print(f"world: waiting for robots: {len(self.tokens)}/{self.n} alive", file=sys.stderr, flush=True)
                last_note = now
            self.wake.wait(0.1)
            self.wake.clear()

    def run(self, duration_s: float | None, progress=None, on_tick=None) -> dict:
        s, cfg = self.s, self.cfg
        state = initial_state(s, self.seed)
        table = BroadcastTable(self.n)
        monitor = RunMonitor(s, self.seed, run_past_formation=self.run_past_formation)
        channel_rng = channel_generator(self.seed)
        v, w = np.zeros(self.n), np.zeros(self.n)
        steps, t0 = 0, time.perf_counter()
        next_tick = time.perf_counter()
        seen_events = 0
        pending, pick = list(self.faults), random.Random(self.seed)  # as run_inproc's
        # one way out, at the bottom, once the tick is published: a stop that came while the swarm moved on ended
        # the loop at its top, the summary of a tick never served (its recording lacked it)
        while True:
            formed = monitor.tracker.first_formed_s is not None
            for kind, robots in due_faults(pending, state.time_s, formed, state.alive, pick):
                self._hold_for(kind, robots, state, monitor)
                for i in robots:
                    if apply_fault(kind, i, state, table, monitor):
                        self.inbox.release(i)
            for up, rid in self._liveliness():
                if not up and state.alive[rid]:  # its id already released (_take_tokens)
                    state.alive[rid] = False
                    table.forget(rid)
                    monitor.event(state.time_s, "died", f"robot {rid} died (liveliness token gone)")
                elif up and not state.alive[rid]:
                    state.alive[rid] = True
                    monitor.event(state.time_s, "rejoined", f"robot {rid} rejoined")
            frames = sense(state, table, cfg, channel_rng)
            sent = time.perf_counter()
            stamp = None  # lockstep frames are never late: not stamped
            if self.mode == "realtime":
                next_tick += cfg.dt_s
                stamp = (sent, next_tick)
                self.frames_out += len(frames)
            for i, obs in frames.items():  # to the process holding the id: a robot answers only frames for it
                self.sense_pub[i].put(pack_observation(obs, stamp, self.inbox.instance.get(i)))
            live = state.alive.copy()
            if self.mode == "lockstep":
                self._collect_lockstep(state.tick, live)
            else:
                self.latency.sent(state.tick, sent)
                self._collect_realtime(state.tick, live, next_tick)
            v[:] = 0.0
            w[:] = 0.0
            said = []
            for i in np.flatnonzero(state.alive).tolist():
                c = self.inbox.cmd.get(i)
                if c is not None and (self.mode == "realtime" or c[0].tick == state.tick):
                    v[i], w[i] = c[0].v_mps, c[0].omega_radps
                b = self.inbox.bcast.get(i)
                if b is not None:
                    said.append(b[1])
            table.put_all(said)
            table.keep(cfg.channel.broadcast_delay_ticks)
            steps += len(frames)
            done = monitor.observe(state, table)
            if on_tick is not None:
                on_tick(state, table, v, w, monitor)
            new_events = monitor.events[seen_events:]
            seen_events = len(monitor.events)
            msg = state_dict(state, table, v, w, monitor, [list(e) for e in new_events])
            msg["world"] = self.instance
            payload = pack(msg)
            self.state_pub.put(payload)
            if self.csv is not None:
                self.csv.tick(msg)
            self.history.append((state.tick, payload))
            self.last_tick = state.tick
            if progress is not None and state.tick % 10 == 0:
                progress(monitor, state)
            # None while no live robot leads: the leader died, and no heir has yet said it leads (world/state names
            # the dead one, as in-process)
            self.leader = msg["leader"] if state.alive[msg["leader"]] else None
            if self.status_path is not None:
                _write_status(self.status_path, state, monitor, self.leader)
            if done or self.stop.is_set() or (duration_s is not None and state.time_s >= duration_s - 1e-9):
                break  # stopped: the summary is of this tick, the last served, as in-process
            state = advance(state, v, w, cfg)
        summary = monitor.summary(state, table, self.mode, time.perf_counter() - t0, steps)
        self.monitor, self.final_alive = monitor, state.alive.copy()
        summary["interrupted"] = self.stop.is_set()
        summary["bad_messages"] = dict(self.inbox.bad)
        summary["missed_ticks"] = self.missed_ticks
        summary["other_code_robots"] = {str(i): code for i, code in sorted(self.other_code.items())}
        if self.mode == "realtime":
            summary["late_command_fraction"] = round(self.late_cmds / max(1, self.expected_cmds), 5)
            summary["unanswered_frame_fraction"] = round(max(0, 1 - self.inbox.answers / max(1, self.frames_out)), 5)
            summary.update(latency_percentiles(self.latency.ms))
        return summary

    def _hold_for(self, kind: str, robots: list[int], state, monitor: RunMonitor) -> None:
        """Lockstep: ask for a fault (status file) and hold the clock until the robots' liveliness shows it
        done, so that it takes effect at this very tick, as in-process: a killed or stopped robot's token
        gone, a respawned or continued one's back (a respawned one after going, if it was still up)."""
        self.requests += 1
        self._say_hold(state.tick - 1)  # this tick's frames are not out yet
        if self.status_path is not None:
            _write_status(self.status_path, state, monitor, self.leader,
                          {"seq": self.requests, "kind": kind, "robots": robots})
        was_up, went = set(robots) & self.tokens, set()
        returning = kind in ("respawn", "cont")
        todo = set(robots) if returning else set(was_up)  # a robot already gone is done
        deadline, others = time.monotonic() + self.fault_timeout_s, []
        while todo and not self.stop.is_set():
            self._take_tokens()
            while self.changes:
                up, rid = self.changes.popleft()
                if rid not in todo:
                    others.append((up, rid))  # for the tick's own liveliness pass
                    continue
                (self.tokens.add if up else self.tokens.discard)(rid)
                if not up:
                    went.add(rid)
                back = up and (rid not in was_up or rid in went)  # a respawned robot's new token
                if back if returning else not up:
                    todo.discard(rid)
            if todo and time.monotonic() > deadline:
                print(f"world: {kind} of robot(s) {sorted(todo)} at t={state.time_s:g} s not seen within "
                      f"{self.fault_timeout_s:g} s; applied as scheduled", file=sys.stderr, flush=True)
                break
            self.wake.wait(0.05)
            self.wake.clear()
        self.changes.extendleft(reversed(others))

    def _collect_lockstep(self, tick: int, live: np.ndarray) -> None:
        """Wait for every live robot's tick-k command and broadcast (a robot that misses the timeout holds v = 0)."""
        deadline = time.perf_counter() + self.tick_timeout_s
        waiting = set(np.flatnonzero(live).tolist())
        try:
            self._wait_answers(tick, waiting, deadline)
        finally:
            self.wake_at = 1

    def _wait_answers(self, tick: int, waiting: set[int], deadline: float) -> None:
        say_hold_at = time.perf_counter() + HOLD_SAY_S
        while not self.stop.is_set():
            self._take_tokens()
            self.inbox.drain(tick)
            for up, rid in list(self.changes):  # a robot dying mid-tick is not waited for
                if not up:
                    waiting.discard(rid)
            waiting -= self.inbox.answered_since(tick)
            if not waiting:
                return
            if say_hold_at is not None and time.perf_counter() > say_hold_at:
                say_hold_at = None
                self._say_hold(tick)  # the robots that answered hear no frame until the late ones do
            if time.perf_counter() > deadline:
                if not self.missed_ticks and not self.quiet:
                    print(f"world: tick {tick}: robots {sorted(waiting)} sent no command within "
                          f"{self.tick_timeout_s:g} s and are held still, so this run no longer follows the "
                          "in-process one (--tick-timeout waits longer) [further misses are counted]",
                          file=sys.stderr, flush=True)
                self.missed_ticks += len(waiting)
                return
            # wake for half of the two messages each robot still owes, not for each one: 201 robots in lockstep
            # took 7 passes a tick instead of about 40, and this wait 12 ms of the world's CPU instead of 17.5
            # (a liveliness change or a stop still wakes it at once)
            self.wake_at = max(1, len(waiting))
            if len(self.inbox.raw) >= self.wake_at:
                continue  # they came while this pass looked at the others
            self.wake.wait(0.05)
            self.wake.clear()

    def _collect_realtime(self, tick: int, live: np.ndarray, deadline: float) -> None:
        """Wall-clock tick: take what has arrived by the deadline (zero-order hold of the latest command)."""
        # nothing is taken before the deadline, so no message wakes this thread (each one did: 402 wake-ups a tick
        # with 201 robots, each taking the GIL from the Zenoh thread that stamps the messages' arrival)
        self.wake_at = RAW_NEVER_WAKES
        try:
            while not self.stop.is_set():
                remaining = deadline - time.perf_counter()
                if remaining <= 0:
                    break
                self.wake.wait(min(remaining, 0.01))
                self.wake.clear()
        finally:
            self.wake_at = 1
        self.inbox.drain(tick)
        answered = self.inbox.answered(tick, live)
        late, expected = int((~answered)[live].sum()), int(live.sum())
        self.expected_cmds += expected
        self.late_cmds += late
        frac = self.late_window.add(late, expected)
        if frac is not None and frac > OVERLOAD_LATE_FRACTION and not self.overload_warned and not self.quiet:
            self.overload_warned = True
            print(f"world: realtime: {100 * frac:.0f} % of the commands of the last {OVERLOAD_WINDOW_TICKS} ticks "
                  f"missed their tick: this machine does not keep {self.n} robots at {1 / self.cfg.dt_s:g} Hz, so "
                  "they act on old frames and the run shows the machine's load as much as the controller "
                  "(--mode lockstep runs the same swarm deterministically)", file=sys.stderr, flush=True)
        self.latency.take(self.inbox.cmd, np.flatnonzero(live).tolist())


def join_hint(listen: list[str], robots: int, run_id: str, access: Access) -> str:
    """What to type to start this world's robots: on another machine if it listens beyond loopback (named by this
    host's name if it listens on every address), else on this one."""
    shared = [e for e in listen if not e.split("/", 1)[-1].startswith(("127.", "localhost:", "[::1]:"))]
    scheme, _, where = (shared or listen)[0].partition("/")
    host, _, port = where.rpartition(":")
    if host.strip("[]") in ("0.0.0.0", "::"):
        host = socket.gethostname()
    return (f"world: robots join with: vform robots 0-{robots - 1} -- --connect {scheme}/{host}:{port} --run-id "
            f"{shlex.quote(run_id)}" + "".join(f" {a}" for a in map(shlex.quote, access.args())))


PROG = "python -m world"  # vform world gives its own name


def build_parser(prog: str = PROG) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog=prog, description="The world process of a vformation run: embedded Zenoh "
                                 "router, physics, field-of-view-limited sensing and broadcast relay.")
    ap.add_argument("scenario", help="built-in scenario name or path to a .toml file")
    ap.add_argument("--seed", type=non_negative_int, default=0,
                    help="random seed for the start layout and the robots, which take it from the world (default 0)")
    ap.add_argument("--radius", type=positive_metres, help="override the sensing radius R in metres")
    ap.add_argument("--duration", type=positive_seconds, help="stop after this many simulated seconds")
    ap.add_argument("--time-limit", type=positive_seconds, metavar="S",
                    help="end the run at S simulated seconds at the latest, not at the scenario's own time limit")
    ap.add_argument("--channel", action="append", default=[], metavar="KEY=VALUE",
                    help="channel fault, e.g. broadcast_loss=0.1 or bearing_noise_deg=1 (repeatable)")
    ap.add_argument("--variant", default="default", help="named algorithm variant (agent.params.VARIANTS)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="controller parameter, as in a scenario's [controller] section, set after the variant "
                    "(repeatable); the robots take their parameters from the world")
    ap.add_argument("--mode", choices=MODES, default="lockstep",
                    help="lockstep (deterministic, default) or realtime (wall-clock ticks)")
    ap.add_argument("--listen", action="append",
                    help=f"endpoint to listen on (repeatable; default {DEFAULT_ENDPOINT}, with --tls "
                    f"{DEFAULT_TLS_ENDPOINT})")
    ap.add_argument("--connect", action="append",
                    help="join Zenoh routers of your own (zenohd, vform router; repeatable) instead of hosting one: "
                    "the robots and loggers then connect to those routers too")
    ap.add_argument("--run-id", type=run_id_arg, default="default",
                    help="the run's id, the root of its keys: its robots and logger are given the same "
                    "(default 'default')")
    add_access_options(ap)
    ap.add_argument("--wait-robots", type=positive_seconds, default=60.0,
                    help="seconds to wait for every robot before tick 0")
    ap.add_argument("--wait-logger", action="store_true", help="also wait for the Rerun logger before tick 0")
    ap.add_argument("--own-logger", type=non_negative_int, metavar="INSTANCE",
                    help="the instance of the logger the launcher started (the logger's --instance): the one its "
                    "SIGUSR1 says has exited, so that another logger hung past the lease is still waited for")
    ap.add_argument("--tick-timeout", type=positive_seconds, default=TICK_TIMEOUT_S,
                    help="lockstep: seconds to wait for a live robot's command before holding it still "
                    f"(default {TICK_TIMEOUT_S:g}; a dead robot is not waited for: its token goes with its lease)")
    ap.add_argument("--summary-out", type=output_file, help="write the JSON summary to this file")
    ap.add_argument("--run-past-formation", action="store_true",
                    help="do not stop at the final formation (for fault experiments): run to the limit or duration")
    ap.add_argument("--status-out", type=output_file,
                    help="rewrite this file with the current tick and sim time every tick")
    ap.add_argument("--faults", metavar="JSON", help="lockstep: the launcher's fault schedule; at each, the clock "
                    "holds until the robots' liveliness shows it done (requests go in the --status-out file)")
    ap.add_argument("--trail-out", type=output_file,
                    help="write the trajectories (every 1 s) and final roles/targets to this .npz")
    ap.add_argument("--csv-out", type=output_file, metavar="FILE.csv",
                    help="write every robot's pose, speeds, role, state and target at every tick to this CSV")
    add_trace_option(ap)
    ap.add_argument("--json", action="store_true", help="print the JSON summary on stdout")
    ap.add_argument("--quiet", action="store_true", help="no progress or warnings on stderr, only errors")
    ap.add_argument("--no-join-hint", action="store_true",
                    help="no 'robots join with' line, the command that starts this world's robots (vform run starts "
                    "them itself)")
    return ap


def main(argv: list[str] | None = None, prog: str = PROG) -> int:
    with stderr_behind():  # a terminal that takes no output (Ctrl-S) does not hold the clock
        return profiled(lambda: _main(argv, prog), "world")


def _main(argv: list[str] | None, prog: str = PROG) -> int:
    ap = build_parser(prog)
    args = ap.parse_args(argv)
    if args.listen and args.connect:
        ap.error("--listen or --connect: the world hosts a router, or joins routers of your own")
    if args.connect:
        listen, access = endpoints_and_access(ap, args, args.connect, "--connect")
    else:
        listen, access = endpoints_and_access(ap, args, args.listen, "--listen")
    if access.tls_dir and (problems := tls_problems(access.tls_dir)):
        print("\n".join(f"world: error: {p}" for p in problems), file=sys.stderr)
        return EXIT_USAGE
    try:
        s = load_scenario(args.scenario)
        if args.radius is not None:
            s = s.with_radius(args.radius)
        if args.channel:
            s = s.with_channel(args.channel)
        s = s.with_variant(args.variant).with_settings(args.set)
        if args.time_limit is not None:
            s = replace(s, time_limit_s=args.time_limit)
        faults = faults_from_json(args.faults) if args.faults else []
    except ScenarioError as exc:
        print(f"world: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    try:
        world = World(s, args.seed, args.run_id, listen, args.mode, args.tick_timeout, args.quiet, access,
                      connect=args.connect or ())
    except zenoh.ZError as exc:
        print(f"world: error: cannot {'reach the routers at' if args.connect else 'listen on'} {', '.join(listen)}: "
              f"{zenoh_reason(exc)}{unreached_hint(listen, access) if args.connect else ''}",
              file=sys.stderr)
        return EXIT_USAGE

    code = EXIT_ERROR  # a traceback's
    try:
        code = _serve(world, args, s, listen, access, faults)
        return code
    finally:
        world.close(code)


def _serve(world: World, args: argparse.Namespace, s: Scenario, listen: list[str], access: Access,
           faults: list) -> int:
    """The run, from the world's signals set to its summary printed; its exit code."""
    def on_signal(signum, frame):
        world.stop.set()
        world.wake.set()

    on_ending_signals(on_signal)
    # for a world that does not end: it waits up to 5 s for a logger not done, and a Zenoh close can hang
    second_signal_ends("world: a second signal: ended at once, waiting for nothing and closing nothing",
                       EXIT_INTERRUPTED)
    signal.signal(signal.SIGUSR1, lambda signum, frame: world.logger_gone.set())  # from the launcher
    bar = Progress(f"world {s.name} seed {args.seed}", args.duration or s.time_limit_s,
                   enabled=sys.stderr.isatty() and not args.quiet, plain=not args.quiet)
    world.status_path = Path(args.status_out) if args.status_out else None
    world.provenance = provenance(args.scenario, processes=True)
    for f in access.unsafe_files():
        print(f"world: warning: {f} can be read by others than its owner (chmod 600 it)", file=sys.stderr)
    world.run_past_formation = args.run_past_formation
    world.own_logger = args.own_logger
    world.faults = faults if args.mode == "lockstep" else []
    if args.csv_out:
        from viz.trajectory_csv import TrajectoryCsv

        world.csv = TrajectoryCsv(args.csv_out)
    try:
        world.open()
        if not (args.quiet or args.no_join_hint):
            print(join_hint(listen, s.robots, args.run_id, access), file=sys.stderr, flush=True)
        if not (args.quiet or args.connect) and (said := identities_said(access)):
            print(f"world: {said}", file=sys.stderr, flush=True)
        t_open = time.monotonic()
        missing = world.wait_for_robots(args.wait_robots, logger=args.wait_logger)
        robots_up_s = time.monotonic() - t_open
        if missing and not world.stop.is_set():
            shown = ", ".join(map(str, missing[:20])) + (" ..." if len(missing) > 20 else "")
            print(f"world: error: robots did not come up within {args.wait_robots:g} s: missing ids {shown}",
                  file=sys.stderr)
            return EXIT_NO_ROBOTS
        if world.stop.is_set():
            return EXIT_INTERRUPTED
        bar.start()
        summary = world.run(args.duration, lambda m, st: bar.update(st.time_s, f"in slot {m.last.in_slot}/"
                                                                             f"{m.last.followers}"),
                            on_tick=tracer(args.trace, s.params.dt_s, bar.note) if args.trace else None)
        summary.update(robots_up_s=round(robots_up_s, 3), **world.provenance)
        note_ending(summary, s.time_limit_s, args.duration, world.run_past_formation)
        bar.close()
        if args.summary_out:
            write_text(Path(args.summary_out), json.dumps(summary, indent=1))
        if args.trail_out:
            m = world.monitor
            np.savez_compressed(args.trail_out, trail=np.array(m.trail), roles=m.final_roles,
                                targets=m.final_targets, alive=world.final_alive)
        world.see_the_logger_off()  # interrupted too: a Ctrl-C'd run's recording lost its last ticks
    except OSError as exc:
        if exc.errno not in DISK_ERRORS:
            raise
        # its status, summary, trail or CSV: a full disk (a long run's recording beside them) was a traceback
        print(f"world: error: cannot write {exc.filename or 'a file of the run'}: {exc.strerror}; the run stops here",
              file=sys.stderr)
        return EXIT_ERROR
    finally:
        # from here a late SIGUSR1 is ignored: at exit Python puts the handlers it set back to the default, which for
        # SIGUSR1 kills (a world that had finished was killed by the launcher's word that its logger had died)
        signal.signal(signal.SIGUSR1, signal.SIG_IGN)
        bar.close()
        if world.csv is not None:
            world.csv.close()
    if args.json:
        print(json.dumps(summary))
    return EXIT_INTERRUPTED if summary["interrupted"] else EXIT_OK

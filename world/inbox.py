"""Validation of everything robots send the world: reject or clip, count per kind, warn once."""

from __future__ import annotations

import math
import sys
from collections import Counter, deque

import numpy as np

from agent.codec import WireError, unpack_broadcast, unpack_command
from agent.transport import id_from_key
from agent.wire import Broadcast, Command


class Inbox:
    """Messages from the Zenoh threads land in deques (no Zenoh calls, no blocking there);
    the world thread drains and validates them."""

    def __init__(self, n: int, run_root: str, v_max_mps: float, omega_max_radps: float, quiet: bool = False):
        self.n = n
        self.root = run_root
        self.v_max = v_max_mps
        self.omega_max = omega_max_radps
        self.raw: deque = deque()  # (kind, key, payload, arrival_s)
        self.bad: Counter = Counter()
        self.quiet = quiet
        self.instance: dict[int, int] = {}  # robot id -> the process instance holding its token
        self.cmd: dict[int, tuple[Command, float]] = {}  # latest per robot, with arrival time
        self.bcast: dict[int, tuple[int, Broadcast]] = {}
        self.touched: set[int] = set()  # robots with a message accepted since answered_since last looked
        self.answers = 0  # commands taken that answer a frame (a watchdog stop answers none)

    def count(self, kind: str, detail: str) -> None:
        self.bad[kind] += 1
        if self.bad[kind] == 1 and not self.quiet:
            print(f"world: rejected a message ({kind}): {detail} [further ones are counted, not shown]",
                  file=sys.stderr, flush=True)

    def drain(self, tick: int) -> None:
        """Validate every queued message against the current tick."""
        while self.raw:
            kind, key, payload, arrival = self.raw.popleft()
            rid = id_from_key(key, self.root)
            if rid is None or not 0 <= rid < self.n:
                self.count("unknown_id", f"{key}")
                continue
            try:
                if kind == "cmd":
                    self._cmd(rid, payload, tick, arrival)
                else:
                    self._bcast(rid, payload, tick)
            except WireError as exc:
                self.count(f"malformed_{kind}", f"{key}: {exc}")

    def claim(self, rid: int, instance: int) -> None:
        """The process instance that declared robot rid's liveliness token while the id was free: from now on
        the only one whose messages for rid are taken."""
        self.instance[rid] = instance

    def _not_holder(self, rid: int, instance: int, key: str) -> bool:
        """A message from another process than the one holding this id by its liveliness token (or for an id
        no token holds): refused and counted."""
        known = self.instance.get(rid)
        if known is None:
            self.count("no_token", f"{key}: no process holds robot {rid}'s liveliness token")
            return True
        if known != instance:
            self.count("duplicate_id", f"{key}: a second process claims robot {rid}")
            return True
        return False

    def release(self, rid: int) -> None:
        """A robot died: the next process to declare its token takes its id."""
        self.instance.pop(rid, None)
        self.cmd.pop(rid, None)
        self.bcast.pop(rid, None)

    def _cmd(self, rid: int, payload: bytes, tick: int, arrival: float) -> None:
        cmd, instance = unpack_command(payload)
        if self._not_holder(rid, instance, f"agent/{rid}/cmd"):
            return
        if cmd.tick > tick:
            self.count("future_tick", f"agent/{rid}/cmd tick {cmd.tick} > {tick}")
            return
        if 0 <= cmd.tick < tick and rid in self.cmd and self.cmd[rid][0].tick >= cmd.tick:
            self.count("stale_tick", f"agent/{rid}/cmd tick {cmd.tick} < {tick}")
            return
        if cmd.tick < 0 and rid in self.cmd and self.cmd[rid][0].tick == tick:
            # a watchdog stop sent while the world stalled after this robot answered the tick: the robot
            # is waiting for the next frame, and its answer stands (in lockstep, losing it holds the robot
            # still a tick the in-process run moves it)
            return
        v = min(max(cmd.v_mps, 0.0), self.v_max)
        w = min(max(cmd.omega_radps, -self.omega_max), self.omega_max)
        if v != cmd.v_mps or w != cmd.omega_radps:
            self.count("clipped_cmd", f"agent/{rid}/cmd v={cmd.v_mps} omega={cmd.omega_radps}")
            cmd = Command(cmd.tick, v, w)
        self.cmd[rid] = (cmd, arrival)
        self.answers += cmd.tick >= 0
        self.touched.add(rid)

    def _bcast(self, rid: int, payload: bytes, tick: int) -> None:
        btick, b, instance = unpack_broadcast(payload)
        if self._not_holder(rid, instance, f"agent/{rid}/bcast"):
            return
        if b.sender_id != rid:
            self.count("id_mismatch", f"agent/{rid}/bcast claims sender {b.sender_id}")
            return
        if btick > tick or btick < 0:
            self.count("future_tick" if btick > tick else "stale_tick", f"agent/{rid}/bcast tick {btick}")
            return
        if rid in self.bcast and self.bcast[rid][0] > btick:
            self.count("stale_tick", f"agent/{rid}/bcast tick {btick}")
            return
        if not (math.isfinite(b.heading_rad) and math.isfinite(b.v_mps) and math.isfinite(b.omega_radps)):
            self.count("malformed_bcast", f"agent/{rid}/bcast not finite")
            return
        if b.place < -1 or b.route_leg < -1:  # a place along the arm and a leg of the route, -1 unknown
            self.count("malformed_bcast", f"agent/{rid}/bcast place {b.place} route_leg {b.route_leg}")
            return
        if b.place >= self.n:  # relayed as n - 1 (world.step.BroadcastTable.put), as in-process
            self.count("clipped_bcast", f"agent/{rid}/bcast place {b.place} >= {self.n} robots")
        self.bcast[rid] = (btick, b)
        self.touched.add(rid)

    def _has_answered(self, i: int, tick: int) -> bool:
        c, b = self.cmd.get(i), self.bcast.get(i)
        return c is not None and c[0].tick == tick and b is not None and b[0] == tick

    def answered_since(self, tick: int) -> set[int]:
        """The robots that have sent both their tick-`tick` command and broadcast, among those heard from
        since the last call: the lockstep wait looks at each message once, not at every robot per message."""
        done = {i for i in self.touched if self._has_answered(i, tick)}
        self.touched.clear()
        return done

    def answered(self, tick: int, live: np.ndarray) -> np.ndarray:
        """Which live robots have sent both their tick-`tick` command and broadcast."""
        out = np.zeros(self.n, bool)
        for i in np.flatnonzero(live):
            out[i] = self._has_answered(int(i), tick)
        return out

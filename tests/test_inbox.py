"""The world's inbox: which robots have answered a lockstep tick, looking at each message once; the lockstep wait."""

import numpy as np

from agent.codec import pack_broadcast, pack_command
from agent.wire import Broadcast, Command
from world.inbox import Inbox
from world.step import BroadcastTable

ROOT = "vform/t"


def _inbox(n: int) -> Inbox:
    """An inbox whose robots 0..n-1 hold their tokens, as instances 100 + id."""
    inbox = Inbox(n, ROOT, 2.0, 1.0, quiet=True)
    for rid in range(n):
        inbox.claim(rid, 100 + rid)
    return inbox


def _send(inbox: Inbox, rid: int, tick: int, cmd: bool = True, bcast: bool = True) -> None:
    if cmd:
        inbox.raw.append(("cmd", f"{ROOT}/agent/{rid}/cmd", pack_command(Command(tick, 1.0, 0.0), 100 + rid), 0.0))
    if bcast:
        b = Broadcast(rid, 0.0, 1, 0.0, 1, 1.0, 0.0, 3, -1)
        inbox.raw.append(("bcast", f"{ROOT}/agent/{rid}/bcast", pack_broadcast(tick, b, 100 + rid), 0.0))


def test_answered_since_needs_both_messages_of_this_tick_and_reports_each_robot_once():
    inbox = _inbox(4)
    _send(inbox, 0, 5)
    _send(inbox, 1, 5, bcast=False)  # command only: not yet
    _send(inbox, 2, 4)  # last tick's answer
    inbox.drain(5)
    assert inbox.answered_since(5) == {0}
    assert inbox.answered_since(5) == set()  # nothing new since
    _send(inbox, 1, 5, cmd=False)
    inbox.drain(5)
    assert inbox.answered_since(5) == {1}
    assert inbox.answered(5, np.ones(4, bool)).tolist() == [True, True, False, False]


def test_a_place_below_unknown_is_rejected_and_one_past_the_last_is_relayed_as_the_last():
    """A place is -1 (unknown) up to n - 1. Below -1 is garbage; n or more (a rank counted from stale sightings)
    is kept and counted, and the table relays it as n - 1, as the in-process engine's table does. A route leg
    below -1 is garbage too."""
    inbox = _inbox(4)
    for rid, place, leg in ((0, 3, 0), (1, 4, -1), (2, -2, -1), (3, 1, -2)):
        b = Broadcast(rid, 0.0, 1, 0.0, 1, 1.0, 0.0, 3, -1, place=place, route_leg=leg)
        inbox.raw.append(("bcast", f"{ROOT}/agent/{rid}/bcast", pack_broadcast(5, b, 100 + rid), 0.0))
    inbox.drain(5)
    assert sorted(inbox.bcast) == [0, 1] and inbox.bad["malformed_bcast"] == 2 and inbox.bad["clipped_bcast"] == 1
    table = BroadcastTable(4)
    for rid in (0, 1):
        table.put(inbox.bcast[rid][1])
    assert table.batch.place[:2].tolist() == [3, 3]


def test_only_the_process_holding_an_ids_token_is_heard_and_a_released_id_is_nobodys():
    """An id is held by the process whose liveliness token the world took for it (instance 101 for robot 1):
    a message from another process (7) is refused as a second claimant, one for an id nobody holds as
    tokenless, and once robot 1 is released (its token gone) even its own late messages are refused."""
    inbox = Inbox(4, ROOT, 2.0, 1.0, quiet=True)
    inbox.claim(1, 101)
    key = f"{ROOT}/agent/1/cmd"
    inbox.raw.append(("cmd", key, pack_command(Command(0, 2.0, 0.0), 7), 0.0))
    _send(inbox, 1, 0)  # the real robot 1, instance 101
    _send(inbox, 2, 0)  # robot 2: no process holds its token
    inbox.drain(0)
    assert inbox.bad["duplicate_id"] == 1 and inbox.bad["no_token"] == 2
    assert inbox.answered_since(0) == {1} and inbox.cmd[1][0].v_mps == 1.0
    inbox.release(1)
    _send(inbox, 1, 1)
    inbox.drain(1)
    assert inbox.bad["no_token"] == 4 and inbox.answered_since(1) == set() and 1 not in inbox.cmd


def test_a_watchdog_stop_keeps_this_ticks_answer_and_replaces_an_older_one():
    """A robot that answered tick 5 and then heard nothing for its watchdog period sends a stop (tick -1):
    the world stalled, not the robot, so the tick-5 answer stands; a stop after an older answer is held."""
    from agent.process import STOP

    inbox = _inbox(2)
    _send(inbox, 0, 5)
    _send(inbox, 1, 4)
    for rid in (0, 1):
        inbox.raw.append(("cmd", f"{ROOT}/agent/{rid}/cmd", pack_command(STOP, 100 + rid), 0.0))
    inbox.drain(5)
    assert inbox.cmd[0][0] == Command(5, 1.0, 0.0)
    assert inbox.cmd[1][0] == STOP
    assert inbox.answered(5, np.ones(2, bool)).tolist() == [True, False] and not inbox.bad


class _Sample:
    """What the callback reads of a Zenoh sample: its key and payload bytes."""

    def __init__(self, key: str, payload: bytes):
        self.key_expr, self.payload, self._bytes = key, self, payload

    def to_bytes(self) -> bytes:
        return self._bytes


def _world_shell(n: int):
    """The world's lockstep wait and message callback around a real inbox, without its Zenoh session."""
    import threading
    from collections import deque

    from world.process import World

    w = World.__new__(World)
    w.inbox, w.wake, w.stop, w.wake_at = _inbox(n), threading.Event(), threading.Event(), 1
    w.lively, w.changes, w.tokens = deque(), deque(), set()
    w.tick_timeout_s, w.missed_ticks, w.quiet = 5.0, 0, True
    return w


def test_the_lockstep_wait_wakes_for_half_the_owed_messages_then_resets():
    import threading
    import time

    w = _world_shell(4)
    cb = w._on_msg("cmd")

    def sample(rid):
        return _Sample(f"{ROOT}/agent/{rid}/cmd", pack_command(Command(7, 1.0, 0.0), 100 + rid))

    done = threading.Thread(target=w._collect_lockstep, args=(7, np.ones(4, bool)))
    done.start()
    deadline = time.monotonic() + 5
    while w.wake_at != 4 and time.monotonic() < deadline:  # four robots owe 8 messages: wake at 4 queued
        time.sleep(0.01)
    assert w.wake_at == 4
    w.wake.clear()
    for rid in range(3):
        cb(sample(rid))
    assert not w.wake.is_set()  # 3 queued: the world thread sleeps on
    cb(sample(3))
    assert w.wake.is_set()
    for rid in range(4):  # the broadcasts complete every answer
        _send(w.inbox, rid, 7, cmd=False)
    w.wake.set()
    done.join(5)
    assert not done.is_alive() and w.missed_ticks == 0
    assert w.wake_at == 1  # outside a lockstep wait every message wakes it

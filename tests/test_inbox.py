"""The world's inbox: which robots have answered a lockstep tick, looking at each message once."""

import numpy as np

from agent.wire import Broadcast, Command, pack_broadcast, pack_command
from world.inbox import Inbox

ROOT = "vform/t"


def _send(inbox: Inbox, rid: int, tick: int, cmd: bool = True, bcast: bool = True) -> None:
    if cmd:
        inbox.raw.append(("cmd", f"{ROOT}/agent/{rid}/cmd", pack_command(Command(tick, 1.0, 0.0), 100 + rid), 0.0))
    if bcast:
        b = Broadcast(rid, 0.0, 1, 0.0, 1, 1.0, 0.0, 3, -1)
        inbox.raw.append(("bcast", f"{ROOT}/agent/{rid}/bcast", pack_broadcast(tick, b, 100 + rid), 0.0))


def test_answered_since_needs_both_messages_of_this_tick_and_reports_each_robot_once():
    inbox = Inbox(4, ROOT, 2.0, 1.0, quiet=True)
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


def test_a_place_no_chain_of_these_robots_can_have_is_rejected():
    """A place is hops to the leader along the targets: -1 (unknown) up to n - 1. Any other is garbage."""
    inbox = Inbox(4, ROOT, 2.0, 1.0, quiet=True)
    for rid, place in ((0, 3), (1, 4), (2, -2)):
        b = Broadcast(rid, 0.0, 1, 0.0, 1, 1.0, 0.0, 3, -1, place=place)
        inbox.raw.append(("bcast", f"{ROOT}/agent/{rid}/bcast", pack_broadcast(5, b, 100 + rid), 0.0))
    inbox.drain(5)
    assert sorted(inbox.bcast) == [0] and inbox.bad["malformed_bcast"] == 2

"""What a client of the world (a robot, the logger) knows of it: there, ended, or out of reach.

The world says that it ends (a notice on world/end) before its token goes. A token gone without that
notice is a link that dropped: this process was hung past the router's lease, or the network between
went down, or the world died. Zenoh's client reconnects by itself (its token and subscriptions with it:
10 ms after a process SIGSTOPped past the lease was let go, measured here), and the world's token comes
back; a client waits a while for that before it gives the world up. Pure: the Zenoh callbacks feed it.
"""

from __future__ import annotations

import json


def notice(**values: int) -> bytes:
    """A JSON notice of numbers: world/end {"last_tick": N}, logger/done {"ticks": N, "instance": I}."""
    return json.dumps({k: int(v) for k, v in values.items()}).encode()


def notice_value(payload: bytes, key: str) -> int | None:
    """The number a notice gives under key; None for anything else (garbage on the key is no notice)."""
    try:
        return int(json.loads(payload)[key])
    except (ValueError, KeyError, TypeError):
        return None


def end_notice(last_tick: int) -> bytes:
    """The world's world/end payload: the last tick it served (-1 if it ended before tick 0)."""
    return notice(last_tick=last_tick)


def hold_notice(served_tick: int) -> bytes:
    """The world's world/hold payload: it holds its clock (lockstep) with the frames of served_tick the last out."""
    return notice(tick=served_tick)


class WorldLink:
    def __init__(self) -> None:
        self.ended = False
        self.last_tick: int | None = None
        self.lost_since: float | None = None  # when the world's token went without its end notice
        self.held_tick: int | None = None  # the world said it holds its clock after this tick's frames
        self.drops = 0  # times the token went without the end notice: a drop and its return can both come
        # between two looks of the robot's loop (a robot let go after a hang), and the return is still told
        self._returns_told = 0

    def hold(self, payload: bytes) -> None:
        """A world/hold message; garbage on the key is no notice."""
        tick = notice_value(payload, "tick")
        if tick is not None:
            self.held_tick = tick

    def holds_after(self, tick: int) -> bool:
        """The world holds its clock with this tick's frames the last it served: frames stop, and nothing moves."""
        return self.held_tick == tick

    def token(self, up: bool, now: float) -> None:
        if up:
            self.lost_since = None
        elif not self.ended and self.lost_since is None:
            self.lost_since = now
            self.drops += 1

    def end(self, payload: bytes) -> None:
        """A world/end message; garbage on the key is no notice (one stray message would end every robot)."""
        last_tick = notice_value(payload, "last_tick")
        if last_tick is not None:
            if self.lost_since is not None and not self.ended:
                self.drops -= 1  # the token went a moment before this notice: the world ending, no drop
            self.ended, self.last_tick, self.lost_since = True, last_tick, None

    def untold_return(self) -> bool:
        """True once for each drop whose return is not yet told: the token back, or the world's end notice come
        over the link. A robot's loop can look only once both have come: in CI a robot let go after a hang said only
        that the world ended."""
        if self.lost_since is not None or self.drops <= self._returns_told:
            return False
        self._returns_told = self.drops
        return True

    def lost_for(self, now: float) -> float:
        """Seconds out of reach of a world that has not ended; 0 while in reach."""
        return 0.0 if self.lost_since is None else now - self.lost_since

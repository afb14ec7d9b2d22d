"""Wire types exchanged between robots and the world (their msgpack forms: agent/codec.py)."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

# roles
NO_ROLE, LEFT, RIGHT, LEADER = 0, 1, 2, 3
ROLE_NAMES = {NO_ROLE: "none", LEFT: "left", RIGHT: "right", LEADER: "leader"}
# FSM states of Fig. 3
S1_SEARCH, S2_AVOID, S3_FORM = 1, 2, 3
STATE_NAMES = {S1_SEARCH: "search", S2_AVOID: "avoid", S3_FORM: "form"}
NO_TARGET = -1


@dataclass(frozen=True)
class Command:
    tick: int
    v_mps: float
    omega_radps: float


@dataclass(frozen=True)
class Broadcast:
    """What a robot tells the members that can see it."""

    sender_id: int
    heading_rad: float
    role: int
    leader_heading_rad: float  # nan when unknown
    leader_age_ticks: int  # 0 for the leader, -1 when unknown
    v_mps: float
    omega_radps: float
    state: int
    target_id: int
    # the sender's estimate of the vector from itself to the leader, compass frame (east, north);
    # nan when unknown. Chained from range, bearing and compass alone: no GPS.
    leader_dx_m: float = math.nan
    leader_dy_m: float = math.nan
    place: int = -1  # hops to the leader along the targets (the leader 0, its followers 1); -1 unknown
    # a leader's progress along its route (its odometry, and the leg under way), so that an heir carries the route
    # on: nan and -1 from followers and when unknown
    route_m: float = math.nan
    route_leg: int = -1


BROADCAST_FIELDS = tuple(f.name for f in fields(Broadcast))
INT_FIELDS = ("sender_id", "role", "leader_age_ticks", "state", "target_id", "place", "route_leg")
FLOAT_FIELDS = tuple(n for n in BROADCAST_FIELDS if n not in INT_FIELDS)


@dataclass(frozen=True)
class BroadcastBatch:
    """Several broadcasts as aligned arrays (one entry per sender)."""

    sender_id: np.ndarray
    heading_rad: np.ndarray
    role: np.ndarray
    leader_heading_rad: np.ndarray
    leader_age_ticks: np.ndarray
    v_mps: np.ndarray
    omega_radps: np.ndarray
    state: np.ndarray
    target_id: np.ndarray
    leader_dx_m: np.ndarray
    leader_dy_m: np.ndarray
    place: np.ndarray
    route_m: np.ndarray
    route_leg: np.ndarray

    @staticmethod
    def empty() -> BroadcastBatch:
        return BroadcastBatch(**{n: np.zeros(0, np.int64 if n in INT_FIELDS else float) for n in BROADCAST_FIELDS})

    @staticmethod
    def from_broadcasts(items: list[Broadcast]) -> BroadcastBatch:
        if not items:
            return BroadcastBatch.empty()
        return BroadcastBatch(
            **{
                n: np.array([getattr(b, n) for b in items], dtype=np.int64 if n in INT_FIELDS else float)
                for n in BROADCAST_FIELDS
            }
        )

    @staticmethod
    def from_blocks(ints: np.ndarray, floats: np.ndarray) -> BroadcastBatch:
        """Over an int64 and a float64 block of shape (fields, n), rows in INT_FIELDS and FLOAT_FIELDS order:
        the fields are row views, no copy. One fancy index of each block takes several senders' broadcasts,
        where a batch of separate arrays needs one per field."""
        new = object.__new__(BroadcastBatch)  # filled in directly, as take() is
        new.__dict__.update(zip(INT_FIELDS, ints, strict=True))
        new.__dict__.update(zip(FLOAT_FIELDS, floats, strict=True))
        return new

    def __len__(self) -> int:
        return len(self.sender_id)

    def take(self, index: np.ndarray) -> BroadcastBatch:
        # filled in directly: the frozen dataclass's __init__ sets its fields one object.__setattr__ at a time,
        # and the world takes one batch per robot per tick
        new = object.__new__(BroadcastBatch)
        new.__dict__.update({n: v[index] for n, v in self.__dict__.items()})
        return new


@dataclass(frozen=True)
class Observation:
    """One robot's sensor frame: what a real robot would have, in its own frame."""

    tick: int
    time_s: float
    heading_rad: float  # own compass heading
    seen_id: np.ndarray  # members inside the v-TVCS (Eq. 5)
    seen_range_m: np.ndarray
    seen_bearing_rad: np.ndarray
    inbox: BroadcastBatch  # broadcasts of members it can see
    rangers_m: np.ndarray  # nine range sensors, right to left

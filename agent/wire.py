"""Wire types exchanged between robots and the world, and their msgpack forms.

Every message decoder validates shape, types and finiteness and raises WireError
naming the field, so the world can count and reject garbage instead of crashing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import msgpack
import numpy as np

# roles
NO_ROLE, LEFT, RIGHT, LEADER = 0, 1, 2, 3
ROLE_NAMES = {NO_ROLE: "none", LEFT: "left", RIGHT: "right", LEADER: "leader"}
# FSM states of Fig. 3
S1_SEARCH, S2_AVOID, S3_FORM = 1, 2, 3
STATE_NAMES = {S1_SEARCH: "search", S2_AVOID: "avoid", S3_FORM: "form"}
NO_TARGET = -1


class WireError(ValueError):
    """A message that cannot be used; the text names the field."""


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


BROADCAST_FIELDS = tuple(f.name for f in fields(Broadcast))
INT_FIELDS = ("sender_id", "role", "leader_age_ticks", "state", "target_id", "place")
FLOAT_FIELDS = tuple(n for n in BROADCAST_FIELDS if n not in INT_FIELDS)
_NAN_FIELDS = ("leader_heading_rad", "leader_dx_m", "leader_dy_m")  # nan = unknown; never infinite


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


# ---------------------------------------------------------------- packing


def pack(obj: dict) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def _unpack_map(payload: bytes, what: str) -> dict:
    try:
        obj = msgpack.unpackb(payload, raw=False, strict_map_key=False)
    except Exception as exc:  # msgpack raises several types on garbage
        raise WireError(f"{what}: not msgpack ({type(exc).__name__})") from None
    if not isinstance(obj, dict):
        raise WireError(f"{what}: expected a map, got {type(obj).__name__}")
    return obj


def _number(obj: dict, key: str, what: str, *, integer: bool = False, finite: bool = True):
    if key not in obj:
        raise WireError(f"{what}: missing field {key!r}")
    val = obj[key]
    if isinstance(val, bool) or not isinstance(val, (int, float)):
        raise WireError(f"{what}: field {key!r} must be a number, got {type(val).__name__}")
    if integer:
        if not isinstance(val, int) or not -(2**62) < val < 2**62:
            raise WireError(f"{what}: field {key!r} must be an integer")
        return val
    val = float(val)
    if finite and not math.isfinite(val):
        raise WireError(f"{what}: field {key!r} is not finite")
    return val


def pack_command(c: Command, instance: int) -> bytes:
    return pack({"tick": c.tick, "v_mps": c.v_mps, "omega_radps": c.omega_radps, "instance": instance})


def unpack_command(payload: bytes) -> tuple[Command, int]:
    """The command and the sender's process instance number (tells two processes with one id apart)."""
    obj = _unpack_map(payload, "cmd")
    tick, v, omega, instance = obj.get("tick"), obj.get("v_mps"), obj.get("omega_radps"), obj.get("instance")
    if (type(tick) is int and type(instance) is int and type(v) is float and type(omega) is float
            and math.isfinite(v) and math.isfinite(omega) and -(2**62) < tick < 2**62 and -(2**62) < instance < 2**62):
        return Command(tick, v, omega), instance  # the usual command, checked inline (one per robot a tick)
    cmd = Command(
        tick=_number(obj, "tick", "cmd", integer=True),
        v_mps=_number(obj, "v_mps", "cmd"),
        omega_radps=_number(obj, "omega_radps", "cmd"),
    )
    return cmd, _number(obj, "instance", "cmd", integer=True)


def broadcast_to_dict(b: Broadcast) -> dict:
    return {n: getattr(b, n) for n in BROADCAST_FIELDS}


def pack_broadcast(tick: int, b: Broadcast, instance: int) -> bytes:
    return pack({"tick": tick, "instance": instance, **broadcast_to_dict(b)})


_FIELD_KINDS = tuple((n, n in INT_FIELDS, n not in _NAN_FIELDS) for n in BROADCAST_FIELDS)


def broadcast_from_dict(obj: dict, what: str = "bcast") -> Broadcast:
    vals = {}
    for n, integer, finite in _FIELD_KINDS:
        val = obj.get(n)
        kind = type(val)
        # the usual values checked inline (the world reads one per robot per tick); anything else
        # goes through _number, which says what is wrong
        if kind is float and not integer and (math.isfinite(val) or (not finite and val != val)):
            vals[n] = val
        elif kind is int and -(2**62) < val < 2**62:
            vals[n] = val if integer else float(val)
        else:
            vals[n] = _number(obj, n, what, integer=integer, finite=finite)
            if math.isinf(vals[n]):
                raise WireError(f"{what}: field {n!r} is infinite")
    if vals["role"] not in ROLE_NAMES or vals["state"] not in STATE_NAMES:
        raise WireError(f"{what}: role or state out of range")
    return Broadcast(**vals)


def unpack_broadcast(payload: bytes) -> tuple[int, Broadcast, int]:
    """(tick, broadcast, sender's process instance number)."""
    obj = _unpack_map(payload, "bcast")
    return (_number(obj, "tick", "bcast", integer=True), broadcast_from_dict(obj),
            _number(obj, "instance", "bcast", integer=True))


_FINITE_COLUMNS = [i for i, n in enumerate(FLOAT_FIELDS) if n not in _NAN_FIELDS]


def _block(columns: list[np.ndarray], integer: bool) -> bytes:
    """Aligned arrays as one field-major block of raw little-endian 8-byte values."""
    dtype = "<i8" if integer else "<f8"
    return b"".join(np.asarray(c, dtype=dtype).tobytes() for c in columns)  # np.stack made packing twice as slow


def _unblock(b, fields: int, integer: bool, what: str) -> np.ndarray:
    """(fields, n) array over a _block's bytes (no copy: rows are contiguous, read-only views)."""
    if not isinstance(b, bytes) or len(b) % (8 * fields):
        raise WireError(f"sense: field {what!r} must be bytes of {fields} x n 8-byte values")
    return np.frombuffer(b, dtype="<i8" if integer else "<f8").reshape(fields, -1)


def pack_observation(o: Observation) -> bytes:
    """Arrays travel as raw little-endian bytes, one block per type: exact, no Python object per value,
    and few arrays to decode (a robot process spent a third of its time decoding 15 of them)."""
    ib = o.inbox
    return pack(
        {
            "tick": o.tick,
            "time_s": o.time_s,
            "heading_rad": o.heading_rad,
            "seen_id": _block([o.seen_id], True),
            "seen": _block([o.seen_range_m, o.seen_bearing_rad], False),
            "inbox_int": _block([getattr(ib, n) for n in INT_FIELDS], True),
            "inbox_float": _block([getattr(ib, n) for n in FLOAT_FIELDS], False),
            "rangers_m": _block([o.rangers_m], False),
        }
    )


def unpack_observation(payload: bytes) -> Observation:
    obj = _unpack_map(payload, "sense")
    try:
        seen_id = _unblock(obj["seen_id"], 1, True, "seen_id")[0]
        seen = _unblock(obj["seen"], 2, False, "seen")
        ints = _unblock(obj["inbox_int"], len(INT_FIELDS), True, "inbox_int")
        floats = _unblock(obj["inbox_float"], len(FLOAT_FIELDS), False, "inbox_float")
        rangers = _unblock(obj["rangers_m"], 1, False, "rangers_m")[0]
        tick, time_s, heading = obj["tick"], float(obj["time_s"]), float(obj["heading_rad"])
    except KeyError as exc:
        raise WireError(f"sense: missing field {exc}") from None
    except (TypeError, ValueError) as exc:
        raise WireError(f"sense: malformed frame ({type(exc).__name__})") from None
    if isinstance(tick, bool) or not isinstance(tick, int):
        raise WireError("sense: field 'tick' must be an integer")
    if len(seen_id) != seen.shape[1] or ints.shape[1] != floats.shape[1]:
        raise WireError("sense: seen or inbox arrays differ in length")
    if not (math.isfinite(time_s) and math.isfinite(heading) and np.isfinite(seen).all()
            and np.isfinite(rangers).all() and not np.isinf(floats).any()
            and not np.isnan(floats[_FINITE_COLUMNS]).any()):
        raise WireError("sense: a value is not finite")
    if len(rangers) == 0 or (seen[0] < 0).any():
        raise WireError("sense: no rangers, or a negative range")
    inbox = BroadcastBatch.from_blocks(ints, floats)
    return Observation(tick, time_s, heading, seen_id, seen[0], seen[1], inbox, rangers)

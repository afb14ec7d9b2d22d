"""The msgpack forms of the wire types (agent/wire.py), for the robot and world processes.

Every message decoder validates shape, types and finiteness and raises WireError
naming the field, so the world can count and reject garbage instead of crashing.
The in-process engine does not use it: it is not part of a sweep's code fingerprint.
"""

from __future__ import annotations

import math

import msgpack
import numpy as np

from agent.wire import (
    BROADCAST_FIELDS,
    FLOAT_FIELDS,
    INT_FIELDS,
    ROLE_NAMES,
    STATE_NAMES,
    Broadcast,
    BroadcastBatch,
    Command,
    Observation,
)

_NAN_FIELDS = ("leader_heading_rad", "leader_dx_m", "leader_dy_m")  # nan = unknown; never infinite


class WireError(ValueError):
    """A message that cannot be used; the text names the field."""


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
    if len(columns) == 1:
        return np.asarray(columns[0], dtype=dtype).tobytes()
    # one copy of all rows: an inbox's rows are strided views (sense takes them by a fancy index of a block), and
    # a tobytes of each made packing twice as slow (np.stack too)
    return np.concatenate(columns, dtype=dtype, casting="unsafe").tobytes()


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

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

_NAN_FIELDS = ("leader_heading_rad", "leader_dx_m", "leader_dy_m", "route_m")  # nan = unknown; never infinite


# the message layout: the broadcast's fields as sense frames carry them, frames addressed to a process (`to`), states
# naming their world, loggers naming themselves. The world's setup reply names it, and a robot or logger of another
# vformation version (another layout) refuses to run rather than have every broadcast it sends rejected, every frame
# it is sent ignored, or its recording cut short
WIRE_LAYOUT = f"bcast ints {','.join(INT_FIELDS)}; floats {','.join(FLOAT_FIELDS)}; sense to; state world; loggers"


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


# a frame's floats: seen ranges, seen bearings, rangers, then the inbox's rows, those that must be finite first and
# those where NaN means unknown last, so that two reductions over two slices check every value
_INBOX_FLOAT_WIRE = (*(n for n in FLOAT_FIELDS if n not in _NAN_FIELDS), *_NAN_FIELDS)
_TO_FIELD_ORDER = np.array([_INBOX_FLOAT_WIRE.index(n) for n in FLOAT_FIELDS])
_INBOX_FINITE_ROWS = len(FLOAT_FIELDS) - len(_NAN_FIELDS)
_NI, _NF = len(INT_FIELDS), len(FLOAT_FIELDS)


def pack_observation(o: Observation, stamp: tuple[float, float] | None = None, to: int | None = None) -> bytes:
    """All numbers in two blocks of raw little-endian 8-byte values, one per type, each made by one
    concatenate: exact, no Python object per value, two buffers to decode and check (a robot process spent
    a third of its time decoding 15 arrays, and later more than a quarter checking and viewing five).
    stamp: (sent_s, due_s), the world's clock as the frame goes out and its tick's deadline (realtime: a robot
    skips a frame that comes too late to be answered in time, agent/freshness.py).
    to: the instance of the robot process the frame is for, the one its token names: a robot answers no other."""
    ib = o.inbox.__dict__
    clock = {} if stamp is None else {"sent_s": stamp[0], "due_s": stamp[1]}
    return pack(
        {
            **clock,
            **({} if to is None else {"to": to}),
            "tick": o.tick,
            "time_s": o.time_s,
            "heading_rad": o.heading_rad,
            "seen": len(o.seen_id),
            "heard": len(o.inbox),
            "ints": np.concatenate([o.seen_id, *(ib[n] for n in INT_FIELDS)], dtype="<i8", casting="unsafe").tobytes(),
            "floats": np.concatenate([o.seen_range_m, o.seen_bearing_rad, o.rangers_m,
                                      *(ib[n] for n in _INBOX_FLOAT_WIRE)], dtype="<f8").tobytes(),
        }
    )


def _count(obj: dict, key: str) -> int:
    val = obj[key]
    if type(val) is not int or not 0 <= val < 2**31:
        raise WireError(f"sense: field {key!r} must be a count")
    return val


def unpack_observation(payload: bytes) -> Observation:
    return unpack_frame(payload)[0]


def unpack_frame(payload: bytes) -> tuple[Observation, tuple[float, float] | None, int | None]:
    """A sense frame's observation, its stamp (sent_s, due_s) on the world's clock (None: not stamped, as in
    lockstep), and the instance of the process it is for (None: not addressed)."""
    obj = _unpack_map(payload, "sense")
    to = obj.get("to")
    if "to" in obj and (type(to) is not int or not 0 <= to < 2**63):
        raise WireError("sense: field 'to' must be a process instance (an integer >= 0)")
    stamp = None
    if "sent_s" in obj or "due_s" in obj:
        stamp = obj.get("sent_s"), obj.get("due_s")
        if not all(type(t) is float and math.isfinite(t) for t in stamp):
            raise WireError("sense: fields 'sent_s' and 'due_s' must both be finite numbers of seconds")
    try:
        n, m = _count(obj, "seen"), _count(obj, "heard")
        ints, floats = obj["ints"], obj["floats"]
        tick, time_s, heading = obj["tick"], float(obj["time_s"]), float(obj["heading_rad"])
    except KeyError as exc:
        raise WireError(f"sense: missing field {exc}") from None
    except WireError:
        raise
    except (TypeError, ValueError) as exc:
        raise WireError(f"sense: malformed frame ({type(exc).__name__})") from None
    if type(tick) is not int:
        raise WireError("sense: field 'tick' must be an integer")
    if type(ints) is not bytes or type(floats) is not bytes or len(floats) % 8:
        raise WireError("sense: fields 'ints' and 'floats' must be bytes of 8-byte values")
    r = len(floats) // 8 - 2 * n - _NF * m  # rangers
    if len(ints) != 8 * (n + _NI * m) or r < 1:
        raise WireError(f"sense: 'ints' or 'floats' do not hold {n} seen, {m} heard and the rangers")
    i = np.frombuffer(ints, "<i8")
    f = np.frombuffer(floats, "<f8")
    finite_end = 2 * n + r + _INBOX_FINITE_ROWS * m
    if not (math.isfinite(time_s) and math.isfinite(heading) and np.isfinite(f[:finite_end]).all()
            and not np.isinf(f[finite_end:]).any()):
        raise WireError("sense: a value is not finite")
    if n and f[:n].min() < 0:
        raise WireError("sense: a negative range")
    inbox = BroadcastBatch.from_blocks(i[n:].reshape(_NI, m), f[2 * n + r:].reshape(_NF, m)[_TO_FIELD_ORDER])
    return Observation(tick, time_s, heading, i[:n], f[:n], f[n:2 * n], inbox, f[2 * n:2 * n + r]), stamp, to

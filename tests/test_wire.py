"""Wire types: exact round trips, and garbage rejected with the field named."""

import math

import msgpack
import numpy as np
import pytest

from agent.codec import (
    WireError,
    pack_broadcast,
    pack_command,
    pack_observation,
    unpack_broadcast,
    unpack_command,
    unpack_frame,
    unpack_observation,
)
from agent.wire import BROADCAST_FIELDS, FLOAT_FIELDS, INT_FIELDS, Broadcast, BroadcastBatch, Command, Observation


def _obs():
    b = [Broadcast(3, 0.1, 1, 1.5, 2, 1.0, -0.2, 3, 0, 4.5, -6.25, place=4, route_m=30.5, route_leg=0),
         Broadcast(7, -2.0, 2, math.nan, -1, 0.5, 0.0, 1, -1)]
    return Observation(12, 1.2, 0.3, np.array([3, 7]), np.array([5.5, 12.25]), np.array([0.1, -3.0]),
                       BroadcastBatch.from_broadcasts(b), np.linspace(1, 10, 9))


def test_observation_round_trip_is_exact():
    o = _obs()
    back = unpack_observation(pack_observation(o))
    assert back.tick == 12 and back.heading_rad == 0.3
    for a, b in ((o.seen_id, back.seen_id), (o.seen_range_m, back.seen_range_m), (o.rangers_m, back.rangers_m),
                 *((getattr(o.inbox, n), getattr(back.inbox, n)) for n in BROADCAST_FIELDS)):  # every field, in place
        assert np.array_equal(a, b, equal_nan=True) and a.dtype.kind == b.dtype.kind
    assert math.isnan(back.inbox.leader_heading_rad[1])  # unknown leader heading travels as NaN


def test_a_realtime_frame_carries_its_stamp_and_a_lockstep_one_none():
    o = _obs()
    assert unpack_frame(pack_observation(o))[1] is None
    back, stamp, to = unpack_frame(pack_observation(o, (1234.5, 1234.5625), to=2**62 - 1))
    assert stamp == (1234.5, 1234.5625) and back.tick == 12 and np.array_equal(back.rangers_m, o.rangers_m)
    assert to == 2**62 - 1 and unpack_frame(pack_observation(o))[2] is None  # the instance it is for, if any


@pytest.mark.parametrize("to", [-1, 1.0, "7", None, 2**64 - 1])
def test_a_frame_addressed_to_no_instance_is_refused_naming_the_field(to):
    d = msgpack.unpackb(pack_observation(_obs()), raw=False)
    with pytest.raises(WireError, match="'to'"):
        unpack_frame(msgpack.packb({**d, "to": to}, use_bin_type=True))


@pytest.mark.parametrize("clock", [{"sent_s": 1.0}, {"due_s": 1.0}, {"sent_s": math.nan, "due_s": 1.0},
                                   {"sent_s": 1.0, "due_s": "soon"}, {"sent_s": 1, "due_s": 2.0}])
def test_a_bad_stamp_is_refused_naming_its_fields(clock):
    d = msgpack.unpackb(pack_observation(_obs()), raw=False)
    with pytest.raises(WireError, match="'sent_s' and 'due_s'"):
        unpack_frame(msgpack.packb({**d, **clock}, use_bin_type=True))


def test_an_inbox_taken_from_the_worlds_blocks_round_trips_field_for_field():
    """As sense builds it: each inbox row a strided view of one fancy index of the int and float blocks."""
    rng = np.random.default_rng(3)
    ints, floats = rng.integers(-1, 200, (len(INT_FIELDS), 30)), rng.normal(size=(len(FLOAT_FIELDS), 30))
    idx = np.array([29, 2, 17, 5])
    o = Observation(1, 0.1, 0.0, idx, np.ones(4), np.zeros(4), BroadcastBatch.from_blocks(ints[:, idx], floats[:, idx]),
                    np.ones(9))
    back = unpack_observation(pack_observation(o)).inbox
    for row, n in enumerate(INT_FIELDS):
        assert np.array_equal(getattr(back, n), ints[row, idx]), n
    for row, n in enumerate(FLOAT_FIELDS):
        assert np.array_equal(getattr(back, n), floats[row, idx]), n


def test_command_and_broadcast_round_trip():
    cmd, inst = unpack_command(pack_command(Command(5, 1.25, -0.5), 99))
    assert cmd == Command(5, 1.25, -0.5) and inst == 99
    b = Broadcast(3, 0.1, 1, 1.5, 2, 1.0, -0.2, 3, 0, 4.5, -12.0, 2, 612.25, 1)
    tick, back, inst = unpack_broadcast(pack_broadcast(7, b, 42))
    assert (tick, back, inst) == (7, b, 42)
    _, back, _ = unpack_broadcast(pack_broadcast(7, Broadcast(3, 0.1, 1, 1.5, 2, 1.0, -0.2, 3, 0), 42))
    assert math.isnan(back.leader_dx_m) and math.isnan(back.leader_dy_m)  # unknown leader vector: NaN
    assert math.isnan(back.route_m) and back.route_leg == -1  # a follower's: no route


def test_an_infinite_leader_vector_is_rejected_by_name():
    b = Broadcast(3, 0.1, 1, 1.5, 2, 1.0, -0.2, 3, 0, math.inf, 0.0)
    with pytest.raises(WireError, match="'leader_dx_m' is infinite"):
        unpack_broadcast(pack_broadcast(7, b, 42))
    o = _obs()
    o.inbox.leader_dy_m[1] = -math.inf  # leader_dy_m may be NaN (unknown), never infinite
    with pytest.raises(WireError, match="not finite"):
        unpack_observation(pack_observation(o))


@pytest.mark.parametrize("field", FLOAT_FIELDS)
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_every_inbox_float_is_checked_where_it_travels(field, value):
    """The frame checks its floats by slices: each inbox field must land in the slice its rule is checked
    on (NaN means unknown only for the leader's heading, vector and route; nothing may be infinite)."""
    o = _obs()
    getattr(o.inbox, field)[0] = value
    if math.isnan(value) and field in ("leader_heading_rad", "leader_dx_m", "leader_dy_m", "route_m"):
        assert math.isnan(getattr(unpack_observation(pack_observation(o)).inbox, field)[0])
    else:
        with pytest.raises(WireError, match="not finite"):
            unpack_observation(pack_observation(o))


@pytest.mark.parametrize("payload,needle", [
    (b"\xc1\xff", "not msgpack"),
    (msgpack.packb([1, 2]), "expected a map"),
    (msgpack.packb({"tick": 1, "v_mps": 1.0, "omega_radps": 0.0}), "'instance'"),
    (msgpack.packb({"tick": 1, "v_mps": float("nan"), "omega_radps": 0.0, "instance": 1}), "'v_mps' is not finite"),
    (msgpack.packb({"tick": "1", "v_mps": 1.0, "omega_radps": 0.0, "instance": 1}), "'tick' must be a number"),
    (msgpack.packb({"tick": True, "v_mps": 1.0, "omega_radps": 0.0, "instance": 1}), "'tick' must be a number"),
])
def test_bad_commands_name_the_problem(payload, needle):
    with pytest.raises(WireError, match=needle):
        unpack_command(payload)


def test_bad_sense_frames_are_rejected():
    good = msgpack.unpackb(pack_observation(_obs()), raw=False)
    nan_range = _obs()
    nan_range.seen_range_m[1] = math.nan
    for mutate, needle in (
        (lambda d: d.pop("floats"), "missing field 'floats'"),
        (lambda d: d.__setitem__("floats", d["floats"][:-3]), "8-byte values"),
        (lambda d: d.__setitem__("floats", d["floats"][:-8 * 9]), "the rangers"),  # no rangers
        (lambda d: d.__setitem__("ints", d["ints"][:-8]), "the rangers"),  # an inbox row short
        (lambda d: d.__setitem__("heard", 3), "the rangers"),
        (lambda d: d.__setitem__("seen", -1), "'seen' must be a count"),
        (lambda d: d.__setitem__("ints", [1, 2]), "must be bytes"),
        (lambda d: d.__setitem__("tick", 1.5), "'tick' must be an integer"),
        (lambda d: d.__setitem__("heading_rad", float("inf")), "not finite"),
        (lambda d: d.__setitem__("floats", msgpack.unpackb(pack_observation(nan_range))["floats"]), "not finite"),
        (lambda d: d.__setitem__("floats", np.r_[-1.0, np.frombuffer(d["floats"])[1:]].tobytes()), "negative"),
    ):
        d = msgpack.unpackb(pack_observation(_obs()), raw=False)
        mutate(d)
        with pytest.raises(WireError, match=needle):
            unpack_observation(msgpack.packb(d, use_bin_type=True))
    assert unpack_observation(msgpack.packb(good, use_bin_type=True)).tick == 12


def test_a_secret_file_is_read_as_zenohs_dictionary_and_its_faults_named(tmp_path):
    from agent.access import read_secret

    f = tmp_path / "s"
    f.write_text("\nswarm:a=b;c:d\nother:x\n")
    assert read_secret(str(f)) == ("swarm", "a=b;c:d")  # the first line signs in; ':' past the first is password
    for text, says in (("", "no user:password line"), ("swarm:ok\nnocolon\n", "s:2: expected user:password"),
                       ("swarm: pw\n", "s:1: no spaces around"), (":pw\n", "s:1: expected")):
        f.write_text(text)
        with pytest.raises(ValueError, match=says):
            read_secret(str(f))
    with pytest.raises(ValueError, match="missing"):
        read_secret(str(tmp_path / "missing"))

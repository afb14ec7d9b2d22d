"""Property tests for geometry, sensing and relay."""

import math

import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st

from agent.control_law import relative_to_target
from agent.geometry import polar_to_local, rotate, wrap_angle
from agent.wire import Broadcast
from world.scenario import load_scenario
from world.sensing import rangers, relative_geometry
from world.shapes import ObstacleArrays, Rect
from world.step import BroadcastTable, WorldConfig, WorldState, sense

angles = st.floats(-50.0, 50.0, allow_nan=False)
coords = st.floats(-80.0, 80.0, allow_nan=False)


@given(angles)
def test_wrap_lands_in_half_open_interval(a):
    w = wrap_angle(a)
    assert -math.pi < w <= math.pi
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9) and math.isclose(math.sin(w), math.sin(a),
                                                                                 abs_tol=1e-9)


@given(coords, coords, angles)
def test_rotation_round_trips(x, y, a):
    x2, y2 = rotate(*rotate(x, y, a), -a)
    assert math.isclose(x2, x, abs_tol=1e-9) and math.isclose(y2, y, abs_tol=1e-9)


@given(st.floats(0.01, 100.0), st.floats(-math.pi + 1e-9, math.pi))
def test_polar_round_trips(r, b):
    x, y = polar_to_local(r, b)
    assert math.isclose(math.hypot(x, y), r, rel_tol=1e-9)
    assert math.isclose(float(wrap_angle(math.atan2(y, x) - b)), 0.0, abs_tol=1e-9)


@given(coords, coords, angles, coords, coords, angles, st.floats(0.0, 1.0))
def test_relative_to_target_matches_world_geometry(fx, fy, fa, tx, ty, ta, d):
    """What the follower computes from its own sensing equals the ground-truth geometry."""
    if math.hypot(tx - fx, ty - fy) < 0.1:
        return
    rng = math.hypot(tx - fx, ty - fy)
    brg = float(wrap_angle(math.atan2(ty - fy, tx - fx) - fa))
    rel = relative_to_target(rng, brg, float(wrap_angle(ta - fa)), d)
    cx, cy = fx + d * math.cos(fa), fy + d * math.sin(fa)
    assert math.isclose(rel.range_m, math.hypot(cx - tx, cy - ty), abs_tol=1e-7)
    if rel.range_m > 1e-6:
        want = float(wrap_angle(math.atan2(cy - ty, cx - tx) - ta))
        assert abs(float(wrap_angle(rel.phi_rad - want))) < 1e-7


poses = st.lists(st.tuples(coords, coords, angles), min_size=2, max_size=12)


@settings(max_examples=60, deadline=None)
@given(poses, st.floats(5.0, 60.0), st.lists(st.booleans(), min_size=12, max_size=12), st.integers(0, 2**31))
def test_sensing_is_exactly_the_v_tvcs_and_relay_needs_sight(pose_list, radius, heard, seed):
    s = load_scenario("turn").with_radius(radius)
    pose = np.array(pose_list, float)
    pose[:, 2] = wrap_angle(pose[:, 2])
    n = len(pose)
    cfg = WorldConfig.from_scenario(s)
    cfg = WorldConfig(**{**cfg.__dict__, "n": n})
    state = WorldState(0, 0.0, pose, np.ones(n, bool), np.zeros(n, bool), 0, math.inf)
    table = BroadcastTable(n)
    for i in range(n):
        if heard[i]:
            table.put(Broadcast(i, float(pose[i, 2]), 1, 0.0, 1, 1.0, 0.0, 3, -1))
    frames = sense(state, table, cfg)
    for i, obs in frames.items():
        expect = set()
        for j in range(n):
            if j == i:
                continue
            dist = math.hypot(pose[j, 0] - pose[i, 0], pose[j, 1] - pose[i, 1])
            b = float(wrap_angle(math.atan2(pose[j, 1] - pose[i, 1], pose[j, 0] - pose[i, 0]) - pose[i, 2]))
            if dist <= radius and abs(b) <= math.radians(125):
                expect.add(j)
        assert set(obs.seen_id.tolist()) == expect  # nobody outside the FOV or beyond R, nobody missed
        assert all(-math.pi < b <= math.pi for b in obs.seen_bearing_rad)
        senders = set(obs.inbox.sender_id.tolist())
        assert senders <= expect  # the relay never delivers from a sender the receiver cannot see
        assert senders == {j for j in expect if heard[j]}


@settings(max_examples=25, deadline=None)
@given(st.floats(-15, 15), st.floats(-15, 15), angles, st.floats(-8, 8), st.floats(-8, 8), st.floats(0.3, 5.0))
@example(px=-4.752473926877851e-86, py=0.0, a=0.0, cx=1.0, cy=0.0, r=1.0)  # on a rectangle's edge, just outside
def test_rangers_equal_a_dense_ray_cast(px, py, a, cx, cy, r):
    """The exact wedge distance equals a brute-force cast of many rays, for circles and rectangles."""
    pose = np.array([[px, py, a]])
    centers = np.radians(np.linspace(-110, 110, 9))
    width = math.radians(30)
    rect = Rect(cx - r, cx + r, cy - 0.5 * r, cy + 0.5 * r)
    for shape in ("circle", "rect"):
        if shape == "circle":
            got = rangers(pose, np.array([[cx, cy]]), np.array([r]), ObstacleArrays.build([]), centers, width, 10.0)
            inside = math.hypot(cx - px, cy - py) <= r
        else:
            got = rangers(pose, np.zeros((0, 2)), np.zeros(0), ObstacleArrays.build([rect]), centers, width, 10.0)
            inside = rect.x_min_m <= px <= rect.x_max_m and rect.y_min_m <= py <= rect.y_max_m
        if inside:
            assert np.all(got == 0.0)
            continue
        ts = np.linspace(0, 10, 4001)  # every ray's points, 2.5 mm apart
        for s, c in enumerate(centers):
            ang = (a + c + np.linspace(-width / 2, width / 2, 361))[:, None]  # 361 rays, one a row
            if shape == "circle":
                dx, dy = ts * np.cos(ang) + (px - cx), ts * np.sin(ang) + (py - cy)  # from its centre, as inside
                hit = dx * dx + dy * dy <= r * r
            else:  # against its edges, as inside: from its middle, px - cx rounded a robot 5e-86 m outside it in
                x, y = px + ts * np.cos(ang), py + ts * np.sin(ang)
                hit = (rect.x_min_m <= x) & (x <= rect.x_max_m) & (rect.y_min_m <= y) & (y <= rect.y_max_m)
            first = ts[np.argmax(hit, axis=1)][hit.any(axis=1)]  # each ray's nearest point inside
            best = first.min(initial=10.0)
            assert got[0, s] <= best + 1e-9  # never further than any ray hit
            assert got[0, s] >= best - 0.05  # and the rays confirm it (grid resolution)


def test_relative_geometry_is_antisymmetric_in_distance():
    pose = np.array([[0, 0, 0], [3, 4, 1.0], [-2, 1, -2.0]], float)
    d, b = relative_geometry(pose)
    assert np.allclose(d, d.T) and d[0, 1] == 5.0
    assert math.isclose(b[0, 1], math.atan2(4, 3))

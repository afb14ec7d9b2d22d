"""The pure controller's rules beyond the paper's equations, each on a hand-built sensor frame."""

import math
from dataclasses import replace

import numpy as np
import pytest

from agent.avoidance import avoidance_command
from agent.controller import (
    _evolve,
    _held_rank,
    arm_rank,
    count_missed_ticks,
    decide,
    initial_memory,
    join_seen_and_heard,
    remember_broadcasts,
)
from agent.params import ControllerParams, RouteLeg, check_params, variant_overrides
from agent.wire import (
    LEADER,
    LEFT,
    NO_ROLE,
    NO_TARGET,
    RIGHT,
    S1_SEARCH,
    S2_AVOID,
    S3_FORM,
    Broadcast,
    BroadcastBatch,
    Observation,
)

P = ControllerParams()
CLASSIC = replace(P, **variant_overrides("classic"))  # the default until the twelfth session
NORTH = math.pi / 2


def frame(heading_rad: float, members: list[tuple[int, float, float]], broadcasts: list[Broadcast],
          rangers_m=None, tick: int = 0) -> Observation:
    """A sensor frame: members as (id, range_m, bearing_rad), their broadcasts, nine rangers (clear by default)."""
    ids = np.array([m[0] for m in members], dtype=np.int64)
    return Observation(
        tick=tick, time_s=tick * P.dt_s, heading_rad=heading_rad,
        seen_id=ids,
        seen_range_m=np.array([m[1] for m in members], float),
        seen_bearing_rad=np.array([m[2] for m in members], float),
        inbox=BroadcastBatch.from_broadcasts(broadcasts),
        rangers_m=np.full(P.ranger_count, P.ranger_max_m) if rangers_m is None else np.asarray(rangers_m, float),
    )


def member(i, role=LEFT, age=2, target=NO_TARGET, heading=NORTH, leader_dx=math.nan, leader_dy=math.nan):
    return Broadcast(i, heading, role, NORTH if age >= 0 else math.nan, age, 1.0, 0.0, 3, target,
                     leader_dx, leader_dy)


def test_touching_in_front_turns_in_place_away():
    """A body 0.3 m off the right-front sector: any move forward is refused, so stand and turn left."""
    rangers = np.full(9, 10.0)
    rangers[3] = 0.3  # sector -1: 27.5 deg to the right
    v, w, _ = avoidance_command(rangers, 0, 5.0, 1, P.ranger_step_rad, 2.0, 1.0, touch_m=1.0)
    assert (v, w) == (0.0, 1.0)
    rangers[3], rangers[6] = 10.0, 0.3  # sector +2, to the left: turn right
    v, w, _ = avoidance_command(rangers, 0, 5.0, 1, P.ranger_step_rad, 2.0, 1.0, touch_m=1.0)
    assert (v, w) == (0.0, -1.0)
    rangers[6], rangers[0] = 10.0, 0.3  # behind the right shoulder (-110 deg): moving on opens the gap
    v, w, _ = avoidance_command(rangers, 0, 5.0, 1, P.ranger_step_rad, 2.0, 1.0, touch_m=1.0)
    assert v > 0


def test_a_newcomer_follows_the_tail_of_its_arm_not_a_member_already_followed():
    """Members 1 and 2 ahead on the left; 2 follows 1. The newcomer takes 2 although 1 is nearer."""
    obs = frame(NORTH, [(1, 7.0, 0.2), (2, 9.0, -0.3)],
                [member(1, target=0), member(2, target=1)])
    mem = _evolve(initial_memory(5, False, 0), {"role": LEFT})
    _, bc, _ = decide(obs, mem, P)
    assert bc.target_id == 2


def test_of_two_followers_abreast_one_follows_the_other_not_both_the_tail():
    """`obstacles` seed 0 with parts taken evenly: 5 and 3 of the left arm side by side, 3 a few cm ahead
    (in the leader's frame), both behind the arm's tail 2. Counting only members 0.5 m ahead as ahead, both
    followed 2, each in S2 from the other, to the run's end. Now 5 follows 3 and 3 follows 2: a chain."""
    bearing_rad = math.acos(0.15)  # 3 is 2 m to my left and 0.3 m ahead of me
    tail = member(2, target=0)
    mine = frame(NORTH, [(2, 8.0, 0.1), (3, 2.0, bearing_rad)], [tail, member(3, target=2)])
    my_memory = _evolve(initial_memory(5, False, 0), {"role": LEFT})
    _, bc, _ = decide(mine, my_memory, P)
    assert bc.target_id == 3
    # as 3 sees it: 5 is 0.3 m behind, so 3 keeps the tail; nobody follows someone behind them
    _, bc, _ = decide(frame(NORTH, [(2, 8.0, 0.05), (5, 2.0, math.pi - bearing_rad)], [tail, member(5, target=3)]),
                      _evolve(initial_memory(3, False, 0), {"role": LEFT}), P)
    assert bc.target_id == 2
    abreast = replace(P, **variant_overrides("abreast"))  # the rule before: 3 is abreast, and 2 not taken
    _, bc, _ = decide(mine, my_memory, abreast)
    assert bc.target_id == 2


def test_a_never_informed_robot_does_not_follow_one_as_lost_as_itself():
    """Three lost robots following each other circle for ever; with only such members in sight it searches."""
    lost = Broadcast(1, 0.0, NO_ROLE, math.nan, -1, 1.0, 0.0, 3, 2)
    _, bc, mem = decide(frame(NORTH, [(1, 6.0, 0.1)], [lost]), initial_memory(5, False, 0), P)
    assert bc.target_id == NO_TARGET and mem.state == S1_SEARCH
    sided = Broadcast(1, 0.0, LEFT, math.nan, -1, 1.0, 0.0, 3, 2)  # it had a part once: a guide
    _, bc, _ = decide(frame(NORTH, [(1, 6.0, 0.1)], [sided]), initial_memory(5, False, 0), P)
    assert bc.target_id == 1


def test_the_leader_vector_is_chained_through_the_member_fewest_hops_from_the_leader():
    """Member 1 (age 4) 10 m due east says the leader is 3 m north of it; member 2 (age 9) says otherwise.
    Facing north, due east is bearing -90 deg, so the leader is at (10, 3) from me."""
    obs = frame(NORTH, [(1, 10.0, -math.pi / 2), (2, 8.0, 0.0)],
                [member(1, age=4, leader_dx=0.0, leader_dy=3.0), member(2, age=9, leader_dx=50.0, leader_dy=0.0)])
    _, bc, mem = decide(obs, _evolve(initial_memory(5, False, 0), {"role": LEFT}), P)
    assert math.isclose(mem.leader_dx_m, 10.0, abs_tol=1e-9) and math.isclose(mem.leader_dy_m, 3.0, abs_tol=1e-9)
    assert (bc.leader_dx_m, bc.leader_dy_m) == (mem.leader_dx_m, mem.leader_dy_m)  # and passed on


def test_the_leader_vector_is_dead_reckoned_out_of_sight():
    """Nobody in sight: the leader moves on at its speed along its heading, I move by my odometry."""
    mem = _evolve(initial_memory(5, False, 0), {
        "role": LEFT, "leader_dx_m": 0.0, "leader_dy_m": 20.0, "last_leader_heading_rad": NORTH,
        "last_v_mps": 1.5, "stale_ticks": 10})
    _, _, new = decide(frame(0.0, [], []), mem, P)  # facing east, moved 0.15 m east last tick
    assert math.isclose(new.leader_dx_m, -0.15, abs_tol=1e-9)
    assert math.isclose(new.leader_dy_m, 20.0 + P.leader_speed_mps * P.dt_s, abs_tol=1e-9)


def test_a_chasing_robot_reckons_the_leader_on_for_good_and_drives_at_v_max():
    """Stale for 100 s: with the variant classic the reckoned leader stopped 40 s ago (it may have turned),
    and the robot catches up at 1.6 m/s; by default (chasing) it is still moving on, and the robot drives
    at v_max. Facing north, the leader 300 m north: the catch-up heads straight for it."""
    mem = _evolve(initial_memory(5, False, 0), {
        "role": LEFT, "leader_dx_m": 0.0, "leader_dy_m": 300.0, "last_leader_heading_rad": NORTH,
        "last_v_mps": 0.0, "stale_ticks": 1000})
    cmd, _, new = decide(frame(NORTH, [], []), mem, CLASSIC)
    assert new.leader_dy_m == 300.0 and cmd.v_mps == pytest.approx(1.6)
    assert replace(CLASSIC, **variant_overrides("chasing")) == replace(P, rendezvous="apex", search="scan_dash",
                                                                     **variant_overrides("chained"))
    cmd, _, new = decide(frame(NORTH, [], []), mem, P)
    assert math.isclose(new.leader_dy_m, 300.0 + P.leader_speed_mps * P.dt_s) and cmd.v_mps == P.v_max_mps


def test_a_flanking_robot_catches_up_to_the_nearest_point_of_its_arm_not_to_the_apex():
    """Left part, facing north, the leader 200 m north (reckoned still: stale 100 s). Its arm runs from
    the leader at compass 90 + 130 = 220 deg, a = (-0.766, -0.643). With the variant classic the goal is
    the slot l_d along it, (-4.60, 196.14) from me: v_fwd = 1 + 0.1 * 196.14, v_lat = 0.1 * 4.60, a turn
    of 1.28 deg to the left. Flanking (the default's), the goal is the foot of my position on the arm,
    200 * 0.643 = 128.56 m out, 20 m nearer the apex: 108.56 a + (0, 200) = (-83.16, 130.22); v_fwd =
    14.02, v_lat = 8.32, 30.68 deg. (Classic's catch-up, 1.6 m/s, for both.)"""
    mem = _evolve(initial_memory(5, False, 0), {
        "role": LEFT, "leader_dx_m": 0.0, "leader_dy_m": 200.0, "last_leader_heading_rad": NORTH,
        "last_v_mps": 0.0, "stale_ticks": 1000})
    assert P.rendezvous == "arm"
    for p, turn_deg in ((CLASSIC, 1.28), (replace(CLASSIC, **variant_overrides("flanking")), 30.68)):
        cmd, _, _ = decide(frame(NORTH, [], []), mem, p)
        assert cmd.v_mps == pytest.approx(1.6)
        assert math.degrees(cmd.omega_radps / P.heading_gain_per_s) == pytest.approx(turn_deg, abs=0.01)


def test_the_leaders_broadcast_puts_the_leader_at_zero():
    _, bc, _ = decide(frame(NORTH, [], []), initial_memory(0, True, 0), P)
    assert bc.role == LEADER and (bc.leader_dx_m, bc.leader_dy_m) == (0.0, 0.0) and bc.leader_age_ticks == 0


def test_an_heir_does_not_claim_while_the_leader_is_still_heard_of():
    """The heir lost sight of the leader (say behind an obstacle) but a member beside it is still fresh."""
    heir = _evolve(initial_memory(5, False, 0), {"role": LEFT, "heir": True, "leader_silent_ticks": 100,
                                                  "last_leader_heading_rad": NORTH})
    _, bc, mem = decide(frame(NORTH, [(1, 7.0, 2.0)], [member(1, age=3)]), heir, P)
    assert not mem.is_leader and bc.role == LEFT
    # nobody fresh in sight and the relayed heading expired: the leader is gone, the heir takes over
    stale = _evolve(heir, {"leader_age_ticks": -1})
    _, bc, mem = decide(frame(NORTH, [(1, 7.0, 2.0)], [member(1, age=-1)]), stale, P)
    assert mem.is_leader and bc.role == LEADER


def test_join_carries_the_new_broadcast_fields():
    obs = frame(NORTH, [(4, 6.0, 0.0)], [member(4, target=1, leader_dx=1.0, leader_dy=2.0)])
    nb = join_seen_and_heard(obs)
    assert nb.target_id.tolist() == [1] and nb.leader_dx_m.tolist() == [1.0] and nb.leader_dy_m.tolist() == [2.0]



def test_a_member_seen_but_not_heard_is_taken_at_its_last_word_for_a_while():
    """Broadcast loss: member 1 heard at tick 10 (relay age 2), seen but not heard at tick 12."""
    mem = _evolve(initial_memory(5, False, 0), {"role": LEFT})
    _, bc, mem = decide(frame(NORTH, [(1, 7.0, 0.2)], [member(1, age=2)], tick=10), mem, P)
    assert bc.target_id == 1 and bc.leader_age_ticks == 3
    _, bc, _ = decide(frame(NORTH, [(1, 7.0, 0.2)], [], tick=12), mem, P)
    assert bc.target_id == 1  # still followed
    inbox, _ = remember_broadcasts(frame(NORTH, [(1, 7.0, 0.2)], [], tick=12), mem, P.broadcast_memory_ticks)
    assert inbox.sender_id.tolist() == [1] and inbox.leader_age_ticks.tolist() == [4]  # its word, 2 ticks older
    _, bc, _ = decide(frame(NORTH, [(1, 7.0, 0.2)], [], tick=10 + P.broadcast_memory_ticks + 1), mem, P)
    assert bc.target_id == NO_TARGET  # forgotten: a member long silent is no guide
    _, bc, _ = decide(frame(NORTH, [], [], tick=12), mem, P)
    assert bc.target_id == NO_TARGET  # and never for a member not seen now


def test_the_remembered_word_is_the_newest_and_the_memory_stays_short():
    """Member 2 heard at ticks 0..3 (relay age 2 x tick), then silent: at tick 5 its tick-3 word is
    used (age 6 + 2; an older word would say 5 to 7); member 1, heard every tick, is never made up.
    The memory holds only the inboxes young enough to be used."""
    mem = _evolve(initial_memory(5, False, 0), {"role": LEFT})
    seen = [(1, 7.0, 0.2), (2, 9.0, -0.3)]
    for tick in range(4):
        _, _, mem = decide(frame(NORTH, seen, [member(1, age=1), member(2, age=2 * tick)], tick=tick), mem, P)
    for tick in range(4, 40):
        obs = frame(NORTH, seen, [member(1, age=1)], tick=tick)
        if tick == 5:
            inbox, _ = remember_broadcasts(obs, mem, P.broadcast_memory_ticks)
            assert inbox.sender_id.tolist() == [1, 2] and inbox.leader_age_ticks.tolist() == [1, 8]
        _, _, mem = decide(obs, mem, P)
        assert len(mem.heard) <= P.broadcast_memory_ticks + 1
    inbox, _ = remember_broadcasts(frame(NORTH, seen, [member(1, age=1)], tick=40), mem, P.broadcast_memory_ticks)
    assert inbox.sender_id.tolist() == [1]  # member 2 silent too long: forgotten


def test_member_of_agrees_with_isin():
    from agent.controller import _member_of

    rng = np.random.default_rng(3)
    for _ in range(200):
        v = rng.integers(0, 40, rng.integers(0, 12))  # ids; the pool may hold -1 (no target)
        pool = rng.integers(-1, 40, rng.integers(0, 12))
        assert _member_of(v, pool).tolist() == np.isin(v, pool).tolist()


def test_a_follower_short_of_its_slot_stays_in_s3_its_target_is_not_an_obstacle():
    """Target 5.1 m dead ahead reads 4.8 m on the middle ranger (< d_s): Eq. (11) holds the distance, no S2.
    Anything else inside d_s, or the target closer than d_s / 2, still means S2."""
    rangers = np.full(9, 10.0)
    rangers[4] = 4.8
    mem = _evolve(initial_memory(5, False, 0), {"role": LEFT})
    ahead = [(1, 5.1, 0.0)]
    _, bc, _ = decide(frame(NORTH, ahead, [member(1)], rangers), mem, P)
    assert bc.target_id == 1 and bc.state == 3
    rangers[7] = 3.0  # something else on the left
    _, bc, _ = decide(frame(NORTH, ahead, [member(1)], rangers), mem, P)
    assert bc.state == 2
    close = np.full(9, 10.0)
    close[4] = 1.7
    _, bc, _ = decide(frame(NORTH, [(1, 2.0, 0.0)], [member(1)], close), mem, P)
    assert bc.state == 2


def test_a_lost_robot_turns_away_from_a_wall_instead_of_sliding_along_it():
    rangers = np.full(9, 10.0)
    rangers[0:2] = 3.0  # a wall along the right side (-110 and -82.5 deg): straight on is free
    cmd, bc, _ = decide(frame(NORTH, [], [], rangers), initial_memory(5, False, 0), P)
    assert bc.state == 2 and cmd.omega_radps > 0  # turns left, away
    cmd, _, _ = decide(frame(NORTH, [], [], rangers[::-1].copy()), initial_memory(5, False, 0), P)
    assert cmd.omega_radps < 0  # mirrored


def test_search_dashes_grow_the_longer_nobody_is_found():
    from agent.controller import _search

    obs = frame(NORTH, [], [])
    after_scan = _evolve(initial_memory(5, False, 0), {"search_omega_radps": 1.0})
    _, _, fresh = _search(obs, after_scan, CLASSIC)  # scan_dash
    _, _, long_lost = _search(obs, _evolve(after_scan, {"lost_ticks": 1200}), CLASSIC)  # 120 s alone
    assert fresh["search_omega_radps"] == 0.0 and fresh["search_v_mps"] == P.v_max_mps
    assert abs((long_lost["search_ticks_left"] + 1) / (fresh["search_ticks_left"] + 1) - 3.0) < 0.02
    _, _, longest = _search(obs, _evolve(after_scan, {"lost_ticks": 100_000}), CLASSIC)
    assert abs((longest["search_ticks_left"] + 1) / (fresh["search_ticks_left"] + 1) - 4.0) < 0.02  # capped


def test_the_spiral_search_sweeps_everything_near_where_it_started():
    """search = "spiral": alone for good, a robot drives a square spiral with legs L, L, 2L, 2L, 3L,
    3L, and every point within 1.5 L of its start comes within L (= R here) of its path. The
    default random dashes leave a 60 m hole in the same time."""
    P = replace(globals()["P"], search="spiral")
    mem, x, y, h = initial_memory(5, False, 0), 0.0, 0.0, 0.3
    path, legs, run = [], [], 0.0
    for tick in range(2000):
        cmd, _, mem = decide(frame(h, [], [], tick=tick), mem, P)
        if cmd.v_mps >= P.v_max_mps:
            run += cmd.v_mps * P.dt_s
        elif run:
            legs.append(run)
            run = 0.0
        h += cmd.omega_radps * P.dt_s
        x += cmd.v_mps * math.cos(h) * P.dt_s
        y += cmd.v_mps * math.sin(h) * P.dt_s
        path.append((x, y))
    L = P.search_spacing_m
    assert np.allclose(legs[:6], [L, L, 2 * L, 2 * L, 3 * L, 3 * L], atol=0.5)
    pts = np.array(path)
    axis = np.linspace(-1.5 * L, 1.5 * L, 13)
    grid = np.stack(np.meshgrid(axis, axis), -1).reshape(-1, 2)
    gaps = np.min(np.hypot(grid[:, None, 0] - pts[None, :, 0], grid[:, None, 1] - pts[None, :, 1]), axis=1)
    assert gaps.max() <= L


def test_the_drifting_spiral_sweeps_everything_near_the_swarm_as_it_moves_on():
    """search = "drifting": the square spiral drawn in the frame moving with the swarm (north, the
    route's first heading, at the leader's speed). Seen from that frame every point within 1.5 L of
    the start comes within L of the path, at v_max on the ground. The ground spiral of "spiral" leaves
    a hole in that frame: by then the swarm has moved on from the area it sweeps."""
    L = P.search_spacing_m
    axis = np.linspace(-1.5 * L, 1.5 * L, 13)
    grid = np.stack(np.meshgrid(axis, axis), -1).reshape(-1, 2)
    worst_gap_m = {}
    for search in ("drifting", "spiral"):
        p = replace(P, search=search)
        mem, x, y, h = initial_memory(5, False, 0), 0.0, 0.0, 0.3
        path, speeds = [], []
        for tick in range(3000):
            cmd, _, mem = decide(frame(h, [], [], tick=tick), mem, p)
            if search == "drifting" and mem.search_leg >= 2:
                speeds.append(cmd.v_mps)
            h += cmd.omega_radps * p.dt_s
            x += cmd.v_mps * math.cos(h) * p.dt_s
            y += cmd.v_mps * math.sin(h) * p.dt_s
            path.append((x, y - p.leader_speed_mps * (tick + 1) * p.dt_s))  # in the swarm's frame
        pts = np.array(path)
        gaps = np.min(np.hypot(grid[:, None, 0] - pts[None, :, 0], grid[:, None, 1] - pts[None, :, 1]), axis=1)
        worst_gap_m[search] = gaps.max()
        if search == "drifting":
            assert min(speeds) == P.v_max_mps
    assert worst_gap_m["drifting"] <= L < worst_gap_m["spiral"]


def test_drifting_legs_take_the_time_their_length_takes_in_the_moving_frame():
    """|s u + v_l h| = v_max: with the swarm (north) s = v_max - v_l = 1 m/s, against it v_max + v_l = 3 m/s,
    across it sqrt(v_max^2 - v_l^2) = 1.73 m/s (v_max 2, v_l 1)."""
    from agent.controller import _drift_speeds

    mem = initial_memory(5, False, 0)
    for rel, s in ((NORTH, 1.0), (-NORTH, 3.0), (0.0, math.sqrt(3.0))):
        speed, drift = _drift_speeds(rel, mem, P)
        assert abs(speed - s) < 1e-12 and drift == P.route_heading_rad
    west = _evolve(mem, {"last_leader_heading_rad": math.pi})  # once informed, the swarm's last heading
    assert abs(_drift_speeds(math.pi, west, P)[0] - 1.0) < 1e-12
    # a swarm as fast as the robot cannot be searched round
    assert check_params(replace(P, search="drifting")) == []
    assert any("drifting" in e for e in check_params(replace(P, search="drifting", leader_speed_mps=P.v_max_mps)))


def test_a_briefed_robot_with_nothing_to_go_on_sets_off_along_the_route():
    """mission_brief: never informed and alone, it first scans its blind zone as every searcher does,
    then heads for the route's first heading (north, to its left) at catch-up speed; unbriefed, the
    same robot dashes off after the scan instead."""
    east = 0.0
    for p, after_scan in ((replace(P, mission_brief=True), P.catchup_speed_factor * P.leader_speed_mps),
                          (P, P.v_max_mps)):
        mem = initial_memory(5, False, 0)
        cmd, _, mem = decide(frame(east, [], []), mem, p)
        assert cmd.v_mps < 0.5 * P.leader_speed_mps and cmd.omega_radps == P.omega_max_radps  # scanning
        for tick in range(1, 200):
            cmd, _, mem = decide(frame(east, [], [], tick=tick), mem, p)
            if cmd.v_mps >= P.leader_speed_mps:
                break
        scan_s = (2 * math.pi - P.fov_rad) / P.omega_max_radps  # the blind zone, plus a random part of a turn
        assert cmd.v_mps == after_scan and scan_s <= tick * P.dt_s <= scan_s + 2 * math.pi / P.omega_max_radps


def test_a_stale_robot_keeps_catching_up_long_after_its_relay_expired():
    """200 s after it was last informed, a robot (alone, or at the head of a group it sees beside it)
    still chases along the last leader heading faster than the leader. With a 90 s give-up a group
    cut off at `turn`'s corner drifted at half speed and fell 400 m behind for good (seeds 16, 20)."""
    stale = _evolve(initial_memory(5, False, 0), {"role": LEFT, "last_leader_heading_rad": NORTH,
                                                  "stale_ticks": 2000})
    for members, broadcasts in (([], []), ([(7, 7.0, -math.pi / 2)], [member(7, age=-1)])):
        cmd, _, mem = decide(frame(NORTH, members, broadcasts), stale, P)
        assert mem.target_id == NO_TARGET
        assert cmd.v_mps == P.catchup_speed_factor * P.leader_speed_mps and cmd.omega_radps == 0.0


def test_the_slot_frame_turns_toward_a_new_leader_heading_at_a_limited_rate():
    """The leader heading relayed this tick says west; the follower's slots were placed facing north. Its
    slot frame turns toward west by slot_frame_rate_radps * dt only: turned at once, the frame swings a
    whole arm about the apex faster than its tail can drive (`turn` seeds 11, 16, 20 broke up at the
    corner). A robot informed for the first time takes the heading at once."""
    west = math.pi
    leader = Broadcast(0, west, LEADER, west, 0, 1.0, 0.0, 3, NO_TARGET, 0.0, 0.0)
    seen = frame(west, [(0, 6.0, 0.9 * math.pi)], [leader])
    placed = _evolve(initial_memory(5, False, 0), {"role": LEFT, "slot_frame_rad": NORTH})
    _, _, mem = decide(seen, placed, P)
    assert mem.slot_frame_rad == pytest.approx(NORTH + P.slot_frame_rate_radps * P.dt_s, abs=1e-12)
    _, _, mem = decide(seen, initial_memory(5, False, 0), P)
    assert mem.slot_frame_rad == west


def test_nobody_ahead_drifts_only_when_the_leader_vector_does_not_put_the_leader_ahead():
    """Informed, nobody ahead to follow: with the leader reckoned behind, the robot is the front of its
    group and drifts at half speed for the leader to come by; with it reckoned 120 m ahead, it catches up."""
    mem = _evolve(initial_memory(5, False, 0), {"role": LEFT})
    for leader_dy, fast in ((-20.0, False), (120.0, True)):
        beside = frame(NORTH, [(7, 7.0, -math.pi / 2)], [member(7, age=2, leader_dx=0.0, leader_dy=leader_dy)])
        cmd, _, out = decide(beside, mem, P)
        assert out.target_id == NO_TARGET and out.leader_age_ticks == 3
        assert (cmd.v_mps > P.leader_speed_mps) if fast else cmd.v_mps == P.wait_speed_factor * P.leader_speed_mps


def test_a_briefed_robot_sets_off_along_the_route_for_a_while_only():
    """After mission_brief_s with nothing found it searches again: briefed robots that started ahead
    of the swarm raced north for good, and `turn` fell from 28/30 to 25/30 while the brief had no end."""
    briefed = replace(CLASSIC, mission_brief=True)
    scanned = _evolve(initial_memory(5, False, 0), {"search_omega_radps": P.omega_max_radps, "search_ticks_left": 0})
    for stale_s, v in ((10.0, CLASSIC.catchup_speed_factor * P.leader_speed_mps), (100.0, P.v_max_mps)):
        mem = _evolve(scanned, {"stale_ticks": round(stale_s / P.dt_s)})
        cmd, _, _ = decide(frame(NORTH, [], []), mem, briefed)
        assert cmd.v_mps == v and cmd.omega_radps == 0.0


def test_balanced_takes_the_side_of_the_leader_track_not_the_nearest_members_part():
    """Member 1, 8 m due west, is on the right and says the leader is 20 m east of it: the leader is
    12 m east of me, so I am left of its northward track. "copy" takes RIGHT; "track" takes LEFT."""
    obs = frame(NORTH, [(1, 8.0, math.pi / 2)], [member(1, role=RIGHT, leader_dx=20.0, leader_dy=0.0)])
    _, bc, _ = decide(obs, initial_memory(5, False, 0), P)
    assert bc.role == RIGHT
    _, bc, _ = decide(obs, initial_memory(5, False, 0), replace(P, role_rule="track"))
    assert bc.role == LEFT


def test_even_takes_the_part_fewer_of_the_members_it_knows_have():
    """The leader is 10 m ahead and to my right, both facing north: I am on its left, and by default take
    LEFT. Two members on the left and one on the right are in sight: "even" takes RIGHT. With one of each
    it takes the leader's side as by default; and a part once taken is kept."""
    lead = Broadcast(0, NORTH, LEADER, NORTH, 0, 1.0, 0.0, 3, NO_TARGET, 0.0, 0.0)
    seen = [(0, 10.0, -math.pi / 4), (1, 8.0, math.pi / 2), (2, 12.0, math.pi / 2), (3, 9.0, -math.pi / 2)]
    heard = [lead, member(1, role=LEFT), member(2, role=LEFT), member(3, role=RIGHT)]
    even = replace(P, role_rule="even")
    assert decide(frame(NORTH, seen, heard), initial_memory(5, False, 0), P)[1].role == LEFT
    assert decide(frame(NORTH, seen, heard), initial_memory(5, False, 0), even)[1].role == RIGHT
    assert decide(frame(NORTH, seen[:2] + seen[3:], heard[:2] + heard[3:]), initial_memory(5, False, 0),
                  even)[1].role == LEFT
    taken = _evolve(initial_memory(5, False, 0), {"role": LEFT})
    assert decide(frame(NORTH, seen, heard), taken, even)[1].role == LEFT


def test_a_yielding_leader_slows_for_a_member_dead_ahead_but_steers_round_the_rest():
    """A member 3 m dead ahead (middle ranger): going round it is a 55 deg turn (k_s = -2), so the
    swerving leader (leader_yields off) turns; the yielding one (the default) holds its route and slows to
    (3 - 1) / (5 - 1) = half its speed. A member 27.5 deg to the side takes a 27.5 deg swerve, which the
    yielding leader keeps; and the same dead-ahead reading with nobody seen there is an obstacle, steered
    round either way."""
    leader, yielding, swerving = initial_memory(0, True, 0), P, replace(P, leader_yields=False)
    assert yielding.leader_yields

    def ahead(sector: int, seen: bool) -> Observation:
        rangers = np.full(P.ranger_count, P.ranger_max_m)
        rangers[P.ranger_count // 2 + sector] = 3.0
        bearing = P.ranger_centers_rad[P.ranger_count // 2 + sector]
        return frame(NORTH, [(4, 3.0, bearing)] if seen else [], [member(4)] if seen else [], rangers_m=rangers)

    cmd, bc, _ = decide(ahead(0, True), leader, swerving)
    assert bc.state == S2_AVOID and cmd.omega_radps < -0.9
    cmd, bc, _ = decide(ahead(0, True), leader, yielding)
    assert bc.state == S3_FORM and cmd.v_mps == pytest.approx(0.5 * P.leader_speed_mps) and cmd.omega_radps == 0.0
    assert decide(ahead(1, True), leader, yielding)[:2] == decide(ahead(1, True), leader, swerving)[:2]
    assert decide(ahead(0, False), leader, yielding)[1].state == S2_AVOID


def test_a_leader_goes_round_a_block_dead_ahead_on_its_open_side():
    """A block 4 m dead ahead that reaches out to the right (5.5 m there, clear on the left): the leader turns
    left, round its near end (sector 2: omega = 2 beta). The paper variant's leader takes the tie's right-hand
    sector and turns right."""
    rangers = np.array([5.5, 5.5, 5.5, 5.5, 4.0, 10.0, 10.0, 10.0, 10.0])
    leader = initial_memory(0, True, 0)
    cmd, bc, _ = decide(frame(NORTH, [], [], rangers_m=rangers), leader, P)
    assert bc.state == S2_AVOID and cmd.omega_radps == pytest.approx(2 * P.ranger_step_rad)
    cmd, bc, _ = decide(frame(NORTH, [], [], rangers_m=rangers), leader, replace(P, leader_open_side=False))
    assert bc.state == S2_AVOID and cmd.omega_radps == pytest.approx(-2 * P.ranger_step_rad)


def test_a_passing_leader_waits_only_for_members_that_can_see_it():
    """Member 4, 3 m dead ahead, faces north as the leader does: the leader is in its blind zone and the
    "passing" leader goes round it. Turned 50 deg left, the leader is 130 deg off its heading: still blind
    (the field of view is +-125 deg). Turned 60 deg, it is at 120 deg, in view, and the leader yields as
    by default; facing west too."""
    leader, passing = initial_memory(0, True, 0), replace(P, yield_to="seeing")
    rangers = np.full(P.ranger_count, P.ranger_max_m)
    rangers[P.ranger_count // 2] = 3.0

    def facing(heading_rad: float):
        return decide(frame(NORTH, [(4, 3.0, 0.0)], [member(4, heading=heading_rad)], rangers_m=rangers), leader,
                      passing)

    assert facing(NORTH)[1].state == S2_AVOID and facing(NORTH)[0].omega_radps != 0.0
    assert facing(NORTH + math.radians(50.0))[1].state == S2_AVOID
    assert facing(NORTH + math.radians(60.0))[1].state == S3_FORM
    cmd, bc, _ = facing(math.pi)
    assert bc.state == S3_FORM and cmd.v_mps == pytest.approx(0.5 * P.leader_speed_mps) and cmd.omega_radps == 0.0
    assert cmd == decide(frame(NORTH, [(4, 3.0, 0.0)], [member(4, heading=math.pi)], rangers_m=rangers), leader, P)[0]


def test_a_passing_leader_goes_by_the_remembered_broadcast_of_a_member_not_heard_this_tick():
    """Member 4, 3 m dead ahead and facing west (it sees the leader), is heard at tick 0 and only seen
    at tick 1 (its broadcast lost): the leader still yields to it, on what it said at tick 0."""
    passing = replace(P, yield_to="seeing")
    rangers = np.full(P.ranger_count, P.ranger_max_m)
    rangers[P.ranger_count // 2] = 3.0
    heard = frame(NORTH, [(4, 3.0, 0.0)], [member(4, heading=math.pi)], rangers_m=rangers, tick=0)
    cmd, bc, mem = decide(heard, initial_memory(0, True, 0), passing)
    assert bc.state == S3_FORM
    lost = frame(NORTH, [(4, 3.0, 0.0)], [], rangers_m=rangers, tick=1)
    cmd, bc, _ = decide(lost, mem, passing)
    assert bc.state == S3_FORM and cmd.v_mps == pytest.approx(0.5 * P.leader_speed_mps) and cmd.omega_radps == 0.0
    assert decide(lost, initial_memory(0, True, 0), passing)[1].state == S2_AVOID  # nothing remembered: go round


@pytest.mark.parametrize("far_goal, v_mps", [("target", 2.0 * math.cos(math.atan2(7.55, 5.70))),
                                             ("place", 2.0 * math.cos(math.atan2(9.19, 11.69)))])
def test_a_follower_far_from_its_slot_heads_for_its_place_in_the_arm_with_far_goal_place(far_goal, v_mps):
    """Leader 20 m dead ahead; my target (left, place 1) at 10 m, 0.3 rad left, out of its own slot. Its
    slot, 6 m behind it at 130 deg: (5.70, 7.55) in my frame. My place, 2: two links from the leader, each
    6 m at 130 deg less the 0.3 m offset d along north, (-9.19, 20 - 7.71 - 0.6) east/north, so 11.69 m
    ahead and 9.19 m left. Far from either, I go at v_max, slowed by
    the cosine of the bearing to the point I head for (hand-worked)."""
    lead = Broadcast(0, NORTH, LEADER, NORTH, 0, 1.0, 0.0, 3, NO_TARGET, 0.0, 0.0, 0)
    target = replace(member(1, target=0), place=1)
    obs = frame(NORTH, [(0, 20.0, 0.0), (1, 10.0, 0.3)], [lead, target])
    mem = _evolve(initial_memory(5, False, 0), {"role": LEFT, "place": 2, "place_ticks": 100})
    cmd, bc, _ = decide(obs, mem, replace(P, far_goal=far_goal))
    assert bc.target_id == 1 and bc.place == 2
    assert cmd.v_mps == pytest.approx(v_mps, abs=2e-3)


def test_a_place_counts_along_my_arm_only():
    """My place is one past my target's if it is of my part or the leader; through a member of the other
    part (the informed fallback) the chain is no arm, and my place is unknown."""
    lead = Broadcast(0, NORTH, LEADER, NORTH, 0, 1.0, 0.0, 3, NO_TARGET, 0.0, 0.0, 0)
    mem = _evolve(initial_memory(5, False, 0), {"role": LEFT})
    _, bc, _ = decide(frame(NORTH, [(0, 8.0, 0.9)], [lead]), mem, P)
    assert bc.target_id == 0 and bc.place == 1
    right = replace(member(1, role=RIGHT, target=0), place=1)
    _, bc, _ = decide(frame(NORTH, [(1, 8.0, 0.2)], [right]), mem, P)
    assert bc.target_id == 1 and bc.place == -1


@pytest.mark.parametrize("motion, expected", [(False, (0.0, 30.0)), (True, (-0.2, 30.1))])
def test_a_leader_vector_taken_from_a_member_allows_for_the_tick_since_it_was_sent(motion, expected):
    """Member 10 m north of me says the leader is 20 m north of it, a tick ago; since then it has driven
    0.2 m east (2 m/s, heading east) and the leader 0.1 m north (1 m/s): (0, 30) + (-0.2, 0.1) with
    leader_vector_motion (hand-worked)."""
    m = Broadcast(1, 0.0, LEFT, NORTH, 2, 2.0, 0.0, 3, 0, 0.0, 20.0, 1)
    mem = _evolve(initial_memory(5, False, 0), {"role": LEFT})
    _, _, new = decide(frame(NORTH, [(1, 10.0, 0.0)], [m]), mem, replace(P, leader_vector_motion=motion))
    assert (new.leader_dx_m, new.leader_dy_m) == pytest.approx(expected, abs=1e-9)


def test_a_rank_counts_the_members_of_my_part_nearer_the_apex_along_my_arm_or_one_past_their_highest():
    """Left arm, leader heading north: the arm runs out at compass 220 deg. I am 30 m out along it, facing
    north. Members of my part at 12 m out (and 5 m off the arm: only the distance along it counts) and at
    20 m are nearer the apex; one at 29 m is abreast (within the 2 m margin), one at 50 m further out, one
    of the right part at 5 m not of my arm. Two ahead: rank 3; the one at 20 m saying place 7: rank 8; the
    one at 12 m saying 7, with the one at 20 m between us: rank 9."""
    arm = NORTH + math.radians(130.0)
    u, n = np.array([math.cos(arm), math.sin(arm)]), np.array([-math.sin(arm), math.cos(arm)])
    me = 30.0 * u

    def seen(i, s_m, off_m=0.0):
        d = s_m * u + off_m * n - me
        return i, float(np.hypot(*d)), math.atan2(d[1], d[0]) - NORTH

    members = [seen(1, 12.0, 5.0), seen(2, 20.0), seen(3, 29.0), seen(4, 50.0), seen(6, 5.0)]

    def rank(place_of_2, place_of_1=-1):
        said = [replace(member(i, role=RIGHT if i == 6 else LEFT), place={1: place_of_1, 2: place_of_2}.get(i, -1))
                for i in (1, 2, 3, 4, 6)]
        nb = join_seen_and_heard(frame(NORTH, members, said))
        return arm_rank(nb, LEFT, -me[0], -me[1], NORTH, arm, 2.0)

    assert rank(-1) == 3
    assert rank(7) == 8
    assert rank(1) == 3
    assert rank(-1, 7) == 9


def test_a_lower_rank_waits_while_the_apex_is_in_my_blind_zone():
    """Rank 9 remembered, 3 counted now: with the apex in view I take 3 at once; with it behind me (those
    nearer it out of sight) I keep 9 until the lower count has held place_settle_s (100 ticks)."""
    mem = _evolve(initial_memory(5, False, 0), {"place": 9, "rank_ticks": 0})
    assert _held_rank(3, True, mem, P) == (3, 0)
    assert _held_rank(12, False, mem, P) == (12, 0)
    assert _held_rank(3, False, mem, P) == (9, 1)
    assert _held_rank(3, False, _evolve(mem, {"rank_ticks": 98}), P) == (9, 99)
    assert _held_rank(3, False, _evolve(mem, {"rank_ticks": 99}), P) == (3, 0)


def test_a_leader_out_of_action_longer_than_an_heir_waits_steps_down():
    """A leader that decides again after a gap in its frames (its process hung, or cut off) past the soonest an
    heir takes over (max(succession_s, the relay's age limit) = 5 s) follows instead, along its route heading;
    after a shorter gap it leads on."""
    from agent.controller import succession_after_s

    assert succession_after_s(P) == 5.0
    _, bc, mem = decide(frame(NORTH, [], [], tick=100), initial_memory(0, True, 0), P)
    assert bc.role == LEADER and mem.last_tick == 100
    _, bc, short = decide(frame(NORTH, [], [], tick=150), mem, P)  # 5 s later: nobody has taken over yet
    assert bc.role == LEADER and short.is_leader
    _, bc, long = decide(frame(NORTH, [], [], tick=151), mem, P)  # 5.1 s
    assert bc.role == NO_ROLE and not long.is_leader and long.last_leader_heading_rad == mem.route_heading_rad


def test_a_robot_back_from_a_gap_in_its_frames_ages_what_it_knew_by_the_ticks_missed():
    """Relay age 3 at tick 100; the next frame is tick 130 (hung 3 s): what it knew is 33 ticks old, not 4 (it
    would be relayed as the freshest heading in sight); past the 50-tick limit it is forgotten."""
    mem = _evolve(initial_memory(5, False, 0), {"role": LEFT, "leader_heading_rad": NORTH, "leader_age_ticks": 3,
                                                "last_leader_heading_rad": NORTH, "last_tick": 100})
    _, bc, _ = decide(frame(NORTH, [], [], tick=101), mem, P)
    assert bc.leader_age_ticks == 4
    _, bc, _ = decide(frame(NORTH, [], [], tick=130), mem, P)
    assert bc.leader_age_ticks == 33 and bc.leader_heading_rad == NORTH
    _, bc, _ = decide(frame(NORTH, [], [], tick=160), mem, P)
    assert bc.leader_age_ticks == -1 and math.isnan(bc.leader_heading_rad)


def test_a_leader_that_skipped_frames_counts_the_ticks_its_last_command_ran():
    """Realtime, a robot behind skips to the newest frame; the world held its last command meanwhile. A leader at
    0.5 m/s deciding at ticks 100 and 104 went 0.2 m (it counted 0.05: one tick), and its route heading, past the
    leg's mark, turns 0.1 rad/s x 0.4 s = 0.04 rad."""
    p = replace(P, route=(RouteLeg(after_m=10.0, heading_rad=math.pi, turn_rate_radps=0.1),))
    mem = _evolve(initial_memory(0, True, 0), {"last_tick": 100, "last_v_mps": 0.5, "odometry_m": 20.0,
                                               "route_heading_rad": NORTH})
    _, _, one = decide(frame(NORTH, [], [], tick=101), mem, p)
    _, _, four = decide(frame(NORTH, [], [], tick=104), mem, p)
    assert one.odometry_m == pytest.approx(20.05) and four.odometry_m == pytest.approx(20.2)
    assert (one.route_heading_rad, four.route_heading_rad) == pytest.approx((NORTH + 0.01, NORTH + 0.04))
    assert four.step_ticks == 4 and one.step_ticks == 1


def test_a_robot_back_from_a_gap_runs_its_clocks_on_by_the_ticks_missed():
    """count_missed_ticks by hand, then through decide: a follower that last heard a leader 10 ticks before a 45-tick
    hang has not heard it for 55 ticks (counted by decisions: 11), and the relayed heading it had, 5 s old,
    is as stale as if it had decided on every tick."""
    mem = _evolve(initial_memory(5, False, 0), {"stale_ticks": 3, "leader_silent_ticks": 10, "lost_ticks": 0,
                                                "place_ticks": 7, "rank_ticks": 0, "rendezvous_ticks": 2,
                                                "avoid_side_ticks": 5, "search_ticks_left": 4})
    aged = count_missed_ticks(mem, 44)
    assert (aged.stale_ticks, aged.leader_silent_ticks, aged.lost_ticks, aged.place_ticks) == (47, 54, 44, 51)
    assert (aged.rank_ticks, aged.rendezvous_ticks, aged.avoid_side_ticks, aged.search_ticks_left) == (0, 46, 0, -40)
    assert count_missed_ticks(mem, 0) is mem
    mem = _evolve(mem, {"role": LEFT, "last_tick": 100, "last_leader_heading_rad": NORTH})
    _, _, next_tick = decide(frame(NORTH, [], [], tick=101), mem, P)
    _, _, woken = decide(frame(NORTH, [], [], tick=145), mem, P)
    assert (next_tick.leader_silent_ticks, next_tick.stale_ticks) == (11, 4)
    assert (woken.leader_silent_ticks, woken.stale_ticks, woken.lost_ticks) == (55, 48, 45)


def test_an_heir_carries_the_leaders_route_on_from_its_last_word():
    """Route: after 90 m turn to west at 0.1 rad/s. The leader says how far along it is; a follower that hears it
    keeps that, and while the leader is unheard carries it on by its own progress along the leader heading (1 m/s
    for 0.1 s at 60 deg off it: 0.05 m). An heir that takes over at 95 m, past the mark, turns west (started
    afresh, the legs skipped, a swarm whose leader died before the turn never turned)."""
    p = replace(P, route=(RouteLeg(after_m=90.0, heading_rad=math.pi, turn_rate_radps=0.1),))
    leader = _evolve(initial_memory(0, True, 0), {"odometry_m": 30.0, "last_v_mps": 1.0, "route_heading_rad": NORTH})
    _, bc, _ = decide(frame(NORTH, [], []), leader, p)
    assert (bc.route_m, bc.route_leg) == (pytest.approx(30.1), 0)
    said = Broadcast(0, NORTH, LEADER, NORTH, 0, 1.0, 0.0, S3_FORM, NO_TARGET, 0.0, 0.0, 0, 88.0, 0)
    follower = _evolve(initial_memory(5, False, 0), {"role": LEFT})
    _, bc, heard = decide(frame(NORTH, [(0, 6.0, 0.7)], [said]), follower, p)
    assert (heard.route_m, heard.route_leg) == (88.0, 0)
    assert math.isnan(bc.route_m) and bc.route_leg == -1  # a follower does not pass it on
    _, _, on = decide(frame(NORTH - math.pi / 3, [], [], tick=1), _evolve(heard, {"last_v_mps": 1.0}), p)
    assert (on.route_m, on.route_leg) == (pytest.approx(88.05), 0)

    heir = _evolve(initial_memory(5, False, 0), {"role": LEFT, "heir": True, "leader_silent_ticks": 100,
                                                  "last_leader_heading_rad": NORTH, "last_v_mps": 1.0,
                                                  "route_m": 95.0, "route_leg": 0})
    _, bc, mem = decide(frame(NORTH, [(1, 7.0, 2.0)], [member(1, age=-1)]), heir, p)
    assert mem.is_leader and (bc.route_m, bc.route_leg) == (pytest.approx(95.1), 0)
    assert bc.leader_heading_rad == pytest.approx(NORTH + 0.01)  # turning west
    never = _evolve(heir, {"route_m": math.nan, "route_leg": -1})  # it never heard the route: straight on
    _, bc, mem = decide(frame(NORTH, [(1, 7.0, 2.0)], [member(1, age=-1)]), never, p)
    assert mem.is_leader and bc.route_leg == 1 and bc.leader_heading_rad == NORTH

"""The robot's whole decision logic as one pure function (DESIGN section 3).

decide(observation, memory, params) -> (command, broadcast, memory). The in-process
engine and the robot process both call it; nothing here knows about transport,
positions or the world.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from agent.avoidance import avoidance_command, sector_of
from agent.control_law import l_phi_command, relative_to_target
from agent.geometry import rotate, wrap_angle
from agent.params import ControllerParams
from agent.wire import (
    BROADCAST_FIELDS,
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
    Command,
    Observation,
)

NAN = float("nan")
_MASK64 = (1 << 64) - 1

# FSM inputs of Eq. (6)
I1_NOBODY, I2_TOO_CLOSE, I3_OTHERS = 1, 2, 3


@dataclass(frozen=True)
class Memory:
    """Everything a robot carries from one tick to the next."""

    robot_id: int
    is_leader: bool
    role: int = NO_ROLE
    state: int = S1_SEARCH
    leader_heading_rad: float = NAN  # freshest relayed leader (route) heading
    leader_age_ticks: int = -1  # its age; -1 when unknown
    last_leader_heading_rad: float = NAN  # kept after the relay expires, for catch-up
    lost_ticks: int = 0  # consecutive ticks with nobody visible
    stale_ticks: int = 0  # ticks since the relayed leader heading was last fresh
    rng_state: int = 0
    search_v_mps: float = 0.0
    search_omega_radps: float = 0.0
    search_ticks_left: int = 0
    search_leg: int = 0  # "spiral": the segment under way (0 the opening scan, odd a leg, even a turn)
    search_heading_rad: float = NAN  # "drifting": the leg's compass direction in the frame moving with the swarm
    odometry_m: float = 0.0  # leader: distance travelled, drives the route
    route_heading_rad: float = NAN
    leg_index: int = 0
    # follower: the leader's odometry and leg as last heard from it, the odometry carried on by this robot's own
    # progress along the leader heading while it is not heard; an heir takes the route on from there (nan, -1:
    # never heard)
    route_m: float = NAN
    route_leg: int = -1
    target_id: int = NO_TARGET
    last_v_mps: float = 0.0
    # vector (compass frame) from this robot to the leader: chained through the members in sight
    # (their range, bearing and broadcast vector), dead-reckoned while nobody informed is in sight
    # (the leader moving at its speed along its heading, this robot by its own odometry). No GPS.
    leader_dx_m: float = NAN
    leader_dy_m: float = NAN
    # leader succession (not in the paper): an heir is a follower whose target was the leader
    heir: bool = False
    leader_silent_ticks: int = 0  # ticks since a leader's broadcast was last heard
    side_role: int = NO_ROLE  # a claimed leader's old part, to return to if it steps down
    avoid_side: int = 0  # +1 / -1: the side S2 goes round on; kept a while after leaving S2
    avoid_side_ticks: int = 0
    # the inboxes of the last broadcast_memory_ticks ticks, (tick, inbox) newest first: a member seen but
    # not heard this tick (a lost message) is taken at its word of a moment ago instead of dropping out
    heard: tuple[tuple[int, BroadcastBatch], ...] = ()
    rendezvous_ticks: int = 0  # ticks spent scanning where the leader is reckoned to be
    slot_frame_rad: float = NAN  # the compass heading slots are placed in: the leader heading, turned rate-limited
    place: int = -1  # hops to the leader along the targets, from my target's broadcast ("rank": my rank); -1 unknown
    place_ticks: int = 0  # how long it has been the same
    rank_ticks: int = 0  # far_goal "rank": how long a lower count has held (those nearer the apex out of sight)
    last_tick: int = -1  # the tick of the last frame decided on: a jump says this robot was out of action
    # ticks since the decision before this one: 1, unless the robot hung or (realtime) fell behind and skipped
    # frames. Its last command ran that long (the world holds it), so odometry and rate limits integrate over it
    step_ticks: int = 1


def _nz(mask: np.ndarray) -> np.ndarray:
    return mask.nonzero()[0]


def _same_ids(a: np.ndarray, b: np.ndarray) -> bool:
    """The same ids in the same order (np.array_equal, without its checks: it runs twice a tick)."""
    if a.dtype == b.dtype:
        return a.tobytes() == b.tobytes()  # a C comparison, no temporary array
    return len(a) == len(b) and bool(np.logical_and.reduce(a == b))


def initial_memory(robot_id: int, is_leader: bool, seed: int) -> Memory:
    """A robot's memory at power-on; its random generator is seeded by run seed and id."""
    return Memory(
        robot_id=robot_id,
        is_leader=is_leader,
        role=LEADER if is_leader else NO_ROLE,
        rng_state=(seed * 1_000_003 + robot_id * 7919 + 1) & _MASK64,
    )


def _uniform(state: int) -> tuple[float, int]:
    """splitmix64: a pure, portable generator whose state lives in Memory."""
    state = (state + 0x9E3779B97F4A7C15) & _MASK64
    z = state
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK64
    z ^= z >> 31
    return z / 2.0**64, state


@dataclass(frozen=True)
class Neighbours:
    """Members both seen (geometry) and heard (broadcast), aligned arrays."""

    id: np.ndarray
    range_m: np.ndarray
    bearing_rad: np.ndarray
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
    lead: np.ndarray  # indices of the members whose role is LEADER (asked several times a tick)
    informed: np.ndarray  # leader_age_ticks >= 0: they know the leader heading


def _member_of(values: np.ndarray, pool: np.ndarray) -> np.ndarray:
    """np.isin for ids, by a set: isin sorts, and for the few dozen ids a robot sees a set's lookups
    cost less than the numpy calls of a lookup table or a sort."""
    if len(values) == 0 or len(pool) == 0:
        return np.zeros(len(values), bool)
    pool_set = set(pool.tolist())
    return np.array([v in pool_set for v in values.tolist()], bool)


def remember_broadcasts(obs: Observation, mem: Memory, keep_ticks: int
                        ) -> tuple[BroadcastBatch, tuple[tuple[int, BroadcastBatch], ...]]:
    """(inbox to use, inboxes to remember): this tick's inbox plus, for members seen now but not
    heard, the newest thing they said within the last keep_ticks, its relay age grown by the ticks
    since (so a remembered heading is never fresher than it is).

    The memory is the recent inboxes themselves, newest first: keeping them costs nothing, and
    they are searched only on a tick when someone seen was not heard."""
    inbox = obs.inbox
    if keep_ticks <= 0:
        return inbox, ()
    tick = obs.tick
    older = tuple([e for e in mem.heard if 0 < tick - e[0] <= keep_ticks])
    ring = ((obs.tick, inbox), *older)
    seen = obs.seen_id
    if not older or _same_ids(inbox.sender_id, seen):
        return inbox, ring  # the usual tick: everyone seen was heard
    missing = seen[~_member_of(seen, inbox.sender_id)]
    parts = [inbox]
    for tick, batch in older:
        if not len(missing):
            break
        found = _member_of(batch.sender_id, missing)
        if found.any():
            use = batch.take(_nz(found))
            la = use.leader_age_ticks
            parts.append(replace(use, leader_age_ticks=np.where(la >= 0, la + (obs.tick - tick), la)))
            missing = missing[~_member_of(missing, use.sender_id)]
    if len(parts) == 1:
        return inbox, ring
    return BroadcastBatch(**{n: np.concatenate([getattr(b, n) for b in parts]) for n in BROADCAST_FIELDS}), ring


_HEARD_FIELDS = tuple(n for n in BROADCAST_FIELDS if n != "sender_id")  # the seen ids are nb.id


def join_seen_and_heard(obs: Observation, inbox: BroadcastBatch | None = None) -> Neighbours:
    inbox = obs.inbox if inbox is None else inbox
    if len(inbox) == 0 or len(obs.seen_id) == 0:
        seen = np.zeros(0, dtype=np.int64)
        heard = seen
    elif _same_ids(inbox.sender_id, obs.seen_id):
        seen = heard = None  # the usual frame: everyone seen was heard, in the same order
    else:
        order = np.argsort(inbox.sender_id, kind="stable")
        ids_sorted = inbox.sender_id[order]
        pos = np.minimum(np.searchsorted(ids_sorted, obs.seen_id), len(ids_sorted) - 1)
        ok = ids_sorted[pos] == obs.seen_id
        seen = _nz(ok)
        heard = order[pos[ok]]
    nb = object.__new__(Neighbours)  # filled in directly, as _evolve does: this runs every tick
    d, ib = nb.__dict__, inbox.__dict__
    if seen is None:  # the arrays themselves: nothing in here writes to them
        d.update(id=obs.seen_id, range_m=obs.seen_range_m, bearing_rad=obs.seen_bearing_rad)
        d.update({n: ib[n] for n in _HEARD_FIELDS})
    else:
        d.update(id=obs.seen_id[seen], range_m=obs.seen_range_m[seen], bearing_rad=obs.seen_bearing_rad[seen])
        d.update({n: ib[n][heard] for n in _HEARD_FIELDS})
    d["lead"] = (d["role"] == LEADER).nonzero()[0]
    d["informed"] = d["leader_age_ticks"] >= 0
    return nb


def fsm_input(rangers_m: np.ndarray, seen_count: int, safe_distance_m: float) -> int:
    """Eq. (6): I2 (something inside d_s) has priority, then I1 (nobody visible), else I3."""
    if len(rangers_m) and float(rangers_m.min()) < safe_distance_m:
        return I2_TOO_CLOSE
    if seen_count == 0:
        return I1_NOBODY
    return I3_OTHERS


def relay_leader_heading(mem: Memory, nb: Neighbours, max_age_ticks: int, ticks_since: int = 1) -> tuple[float, int]:
    """DESIGN 3.4: take the freshest heard leader heading, one tick older; forget it past max age. What this robot
    knew ages by the ticks since its last decision: after a hang it is no fresher than it is (aged by one, it
    would be passed on as the swarm's freshest)."""
    heading, age = mem.leader_heading_rad, (mem.leader_age_ticks + ticks_since if mem.leader_age_ticks >= 0 else -1)
    known = _nz(nb.informed & np.isfinite(nb.leader_heading_rad))
    if len(known):
        k = known[nb.leader_age_ticks[known].argmin()]
        cand = int(nb.leader_age_ticks[k]) + 1
        if age < 0 or cand < age:
            heading, age = float(nb.leader_heading_rad[k]), cand
    if age > max_age_ticks:
        return NAN, -1
    return heading, age


def choose_role(role: int, own_heading_rad: float, nb: Neighbours) -> int:
    """DESIGN 3.5: from the leader's bearing minus heading error, else copy the nearest; kept once taken."""
    if role != NO_ROLE:
        return role
    lead = nb.lead
    if len(lead):
        k = lead[0]
        side = wrap_angle(nb.bearing_rad[k] - (nb.heading_rad[k] - own_heading_rad))
        return LEFT if side < 0 else RIGHT
    sided = _nz((nb.role == LEFT) | (nb.role == RIGHT))
    if len(sided):
        return int(nb.role[sided[nb.range_m[sided].argmin()]])
    return NO_ROLE


def even_part(role: int, nb: Neighbours) -> int:
    """The part fewer of the members I see or hear have taken, else role (the rule's own choice)."""
    left, right = int(np.sum(nb.role == LEFT)), int(np.sum(nb.role == RIGHT))
    if left == right:
        return role
    return LEFT if left < right else RIGHT


def side_of_track(leader_dx_m: float, leader_dy_m: float, leader_heading_rad: float) -> int:
    """The part of the V on the side of the leader's track where I am (leader vector, compass frame)."""
    leader_to_my_left = -leader_dx_m * math.sin(leader_heading_rad) + leader_dy_m * math.cos(leader_heading_rad)
    return RIGHT if leader_to_my_left > 0 else LEFT


def choose_target(
    nb: Neighbours, role: int, own_heading_rad: float, leader_heading_rad: float, ahead_margin_m: float
) -> int | None:
    """DESIGN 3.6 cascade: index into nb of the member to follow, or None.

    Nearest same-role member ahead (in the leader-aligned frame), else the leader if
    visible, else the nearest informed member ahead. Targets always lie ahead, so no
    cycle of robots following each other can form. Among same-role members ahead, one that
    another of them already follows is passed over: a newcomer goes to the arm's tail.
    """
    if len(nb.id) == 0:
        return None
    forward = nb.range_m * np.cos(nb.bearing_rad + own_heading_rad - leader_heading_rad)
    ahead = forward > ahead_margin_m
    lead = nb.lead
    if len(lead):
        # the arms trail the apex: a member in front of the leader is nobody's target
        ahead &= forward < forward[lead[0]] - ahead_margin_m
    if role in (LEFT, RIGHT):
        same = _nz(ahead & (nb.role == role))
        # the arm's tail among them: a member already followed by another one ahead of me is not
        # mine to follow (two followers of one target fight over one slot)
        taken = _member_of(nb.id[same], nb.target_id[same])
        if len(same) and not taken.all():
            same = same[~taken]
        if len(same):
            return int(same[nb.range_m[same].argmin()])
    if len(lead):
        return int(lead[0])
    informed = _nz(ahead & nb.informed)
    if len(informed):
        return int(informed[nb.range_m[informed].argmin()])
    return None


def side_of_target(nb: Neighbours, k: int, own_heading_rad: float, leader_heading_rad: float) -> int:
    """The part a roleless robot joins: the side of its target it already is on."""
    lateral = nb.range_m[k] * math.sin(nb.bearing_rad[k] + own_heading_rad - leader_heading_rad)
    return LEFT if lateral < 0 else RIGHT  # target to my right -> I am on the left


def _slot_frame(nb: Neighbours, k: int, ref: float, p: ControllerParams) -> tuple[float, float]:
    """(heading, turn rate) of the frame a follower's slot is placed in.

    The leader-aligned frame (Eq. 9's "heading error with the leader") keeps one wobbling
    target from swinging every slot behind it, which made long chains unstable; but a
    target that is avoiding (going round an obstacle, its broadcast says S2) is followed in its
    own frame, since Eq. (11) assumes the target moves along the frame's axis.
    """
    own_h = float(nb.heading_rad[k])
    if p.slot_frame == "leader" and math.isfinite(ref) and nb.state[k] != S2_AVOID:
        return ref, 0.0
    return own_h, float(nb.omega_radps[k]) * p.omega_feedforward


def _turn_toward(heading_rad: float, goal_rad: float, max_step_rad: float) -> float:
    """heading_rad turned toward goal_rad by at most max_step_rad; exactly goal_rad once within it."""
    step = wrap_angle(goal_rad - heading_rad)
    if abs(step) <= max_step_rad:
        return goal_rad
    return float(wrap_angle(heading_rad + math.copysign(max_step_rad, step)))


def _turn_frame(frame_rad: float, ref: float, p: ControllerParams, step_ticks: int) -> float:
    """The slot frame turned toward the leader heading ref by at most slot_frame_rate_radps (over step_ticks)."""
    if not (math.isfinite(frame_rad) and math.isfinite(ref)):
        return ref
    return _turn_toward(frame_rad, ref, p.slot_frame_rate_radps * p.dt_s * step_ticks)


def _slot_position(nb: Neighbours, k: int, own_heading_rad: float, desired_phi_rad: float,
                   l_d: float, frame_heading_rad: float) -> tuple[float, float]:
    """The follower's slot in its own frame: target position plus l_d at phi_d in a frame at the
    target with the given compass heading."""
    tx, ty = nb.range_m[k] * math.cos(nb.bearing_rad[k]), nb.range_m[k] * math.sin(nb.bearing_rad[k])
    sx, sy = rotate(l_d * math.cos(desired_phi_rad), l_d * math.sin(desired_phi_rad),
                    frame_heading_rad - own_heading_rad)
    return float(tx + sx), float(ty + sy)


def arm_link(desired_phi_rad: float, frame_rad: float, p: ControllerParams) -> tuple[float, float]:
    """One link of a straight arm, compass frame: from a target to its follower's centre, the follower in
    its slot and heading along the frame. Eq. (11) holds the control point, d ahead of the centre, at l_d
    and phi_d: each link reaches d further back along the frame, 24 m over `large`'s 80 links."""
    a = frame_rad + desired_phi_rad
    return (p.desired_distance_m * math.cos(a) - p.offset_d_m * math.cos(frame_rad),
            p.desired_distance_m * math.sin(a) - p.offset_d_m * math.sin(frame_rad))


def _placed_slot(leader_dx_m: float, leader_dy_m: float, place: int, desired_phi_rad: float, frame_rad: float,
                 own_heading_rad: float, p: ControllerParams) -> tuple[float, float]:
    """Where my place in the arm puts me, in my own frame: place links out from the leader along my arm,
    by the leader vector. The slot behind a target still out of its own slot is out of place too, and a
    chain that only follows straightens from the apex one robot at a time; headed for this point, the
    robots of a bent arm all close in on the V at once."""
    lx, ly = arm_link(desired_phi_rad, frame_rad, p)
    return rotate(leader_dx_m + place * lx, leader_dy_m + place * ly, -own_heading_rad)


def arm_rank(nb: Neighbours, role: int, leader_dx_m: float, leader_dy_m: float, own_heading_rad: float,
             arm_rad: float, margin_m: float) -> int:
    """My place in my arm were it sorted by how near the apex its robots are along it (the ray at compass
    heading arm_rad from the leader), from the members of my part in sight nearer it by margin_m than I:
    one past the place any of them gives plus the members in sight between it and me, or one past their
    count, whichever is more (the count alone stops at those in sight; a place alone loses one for each
    pair abreast, who give the same). Unlike the place along the targets it is known from the start's crowd
    on. The margin keeps two robots abreast from each counting the other ahead: their places would climb
    without end."""
    same = (nb.role == role).nonzero()[0]
    ux, uy = math.cos(arm_rad), math.sin(arm_rad)
    a = nb.bearing_rad[same] + own_heading_rad
    mine = -(leader_dx_m * ux + leader_dy_m * uy)
    out = mine + nb.range_m[same] * (np.cos(a) * ux + np.sin(a) * uy)
    ahead = (out < mine - margin_m).nonzero()[0]
    if not len(ahead):
        return 1
    nearest_me_first = ahead[np.argsort(-out[ahead], kind="stable")]
    relayed = nb.place[same[nearest_me_first]] + np.arange(len(ahead))
    return 1 + max(len(relayed), int(relayed.max()))


def _held_rank(count: int, apex_in_view: bool, mem: Memory, p: ControllerParams) -> tuple[int, int]:
    """(rank, rank_ticks), the rank held as mem.place: a higher count at once, and a lower one while the apex
    is in my field of view; with the apex in my blind zone (turned back along my arm) those nearer it are out
    of sight too, and a lower count is taken only once it has held place_settle_s. Held whatever the heading,
    one robot's passing another left both high, and each robot behind them in turn: the arms grew a third
    too long."""
    if count >= mem.place or apex_in_view or (mem.rank_ticks + 1) * p.dt_s >= p.place_settle_s:
        return count, 0
    return mem.place, mem.rank_ticks + 1


def _steer(heading_error_rad: float, speed_mps: float, p: ControllerParams) -> tuple[float, float]:
    return speed_mps, p.heading_gain_per_s * heading_error_rad


def _readings_of(obs: Observation, range_m: np.ndarray, bearing_rad: np.ndarray, p: ControllerParams) -> np.ndarray:
    """Which ranger readings are those members (range, bearing): a reading within 1 m of a member's
    range, on a ranger whose cone takes in its bearing."""
    centres = np.asarray(p.ranger_centers_rad)
    near_bearing = np.abs(wrap_angle(centres[:, None] - bearing_rad[None, :])) <= 0.5 * p.ranger_width_rad + 0.1
    its_reading = np.abs(obs.rangers_m[:, None] - range_m[None, :]) < 1.0
    return (near_bearing & its_reading).any(axis=1)


def _without_target(obs: Observation, nb: Neighbours, target: int | None, p: ControllerParams) -> np.ndarray:
    """The rangers as I2 reads them for a follower: the reading that is its own target is left out
    while the target is further than half d_s. Eq. (11) already holds the follower at l_d from its
    target, and l_d = 1.2 d_s leaves only 0.7 m of surface distance before I2 fires: a follower
    a little short of its slot otherwise drops into S2 and out again for tens of seconds."""
    if target is None or nb.range_m[target] < 0.5 * p.safe_distance_m or obs.rangers_m.min() >= p.safe_distance_m:
        return obs.rangers_m
    mask = _readings_of(obs, nb.range_m[target:target + 1], nb.bearing_rad[target:target + 1], p)
    return np.where(mask, p.ranger_max_m, obs.rangers_m) if mask.any() else obs.rangers_m


def _clip(v: float, omega: float, p: ControllerParams) -> tuple[float, float]:
    v = 0.0 if not math.isfinite(v) else min(max(v, 0.0), p.v_max_mps)
    omega = 0.0 if not math.isfinite(omega) else min(max(omega, -p.omega_max_radps), p.omega_max_radps)
    return v, omega


def _avoid(obs: Observation, mem: Memory, desired_bearing_rad: float, v_cap_mps: float,
           p: ControllerParams) -> tuple[float, float, dict, int]:
    """S2: (v, omega, memory updates, the sector k_s chosen)."""
    half = (p.ranger_count - 1) // 2
    side = mem.avoid_side if mem.avoid_side_ticks > 0 and mem.is_leader else 0
    v, omega, k_s = avoidance_command(
        obs.rangers_m, sector_of(desired_bearing_rad, p.ranger_step_rad, half), p.safe_distance_m,
        p.vfh_window, p.ranger_step_rad, v_cap_mps, p.omega_max_radps, side, p.touch_distance_m,
        open_side=mem.is_leader and p.leader_open_side,
    )
    if k_s:
        side = 1 if k_s > 0 else -1
    return v, omega, {"avoid_side": side, "avoid_side_ticks": round(p.avoid_side_hold_s / p.dt_s)}, k_s


def _evolve(mem: Memory, updates: dict) -> Memory:
    """A new Memory with updates applied. Filled in directly: the frozen dataclass's __init__ sets its
    30 fields one object.__setattr__ at a time (15 % of decide under cProfile)."""
    new = object.__new__(Memory)
    new.__dict__.update(mem.__dict__)
    new.__dict__.update(updates)
    return new


def _rendezvous(mem: Memory, ref: float, role: int, p: ControllerParams) -> tuple[float, float]:
    """(compass heading, speed) toward this robot's side of the leader with no target in sight:
    move with the leader (its speed along its heading) plus a pull toward the point l_d behind
    it on this robot's side (or, with rendezvous "arm", toward its arm). A point behind is waited
    for at a slow forward speed rather than met head-on: turned round, the robot would see the
    swarm as "behind" and have nobody to follow."""
    if not math.isfinite(mem.leader_dx_m):
        return ref, p.catchup_speed_factor * p.leader_speed_mps
    phi = p.desired_bearing_rad(role) if role in (LEFT, RIGHT) else math.pi
    ax, ay = math.cos(ref + phi), math.sin(ref + phi)  # along the arm, away from the leader
    along_m = p.desired_distance_m
    if p.rendezvous == "arm" and role in (LEFT, RIGHT):
        along_m = max(along_m, -(mem.leader_dx_m * ax + mem.leader_dy_m * ay) - p.arm_inward_m)
    gx, gy = mem.leader_dx_m + along_m * ax, mem.leader_dy_m + along_m * ay
    c, s = math.cos(ref), math.sin(ref)
    v_fwd = max(p.wait_speed_factor * p.leader_speed_mps, p.leader_speed_mps + p.catchup_gain_per_s * (gx * c + gy * s))
    v_lat = p.catchup_gain_per_s * (-gx * s + gy * c)
    speed = min(math.hypot(v_fwd, v_lat), p.catchup_speed_factor * p.leader_speed_mps)
    return ref + math.atan2(v_lat, v_fwd), speed


def _search(obs: Observation, mem: Memory, p: ControllerParams) -> tuple[float, float, dict]:
    """S1 (Eq. 8 and DESIGN 3.7): catch up along the last leader heading, else random search."""
    ref = mem.last_leader_heading_rad
    if (not math.isfinite(ref) and p.mission_brief and _scanned(mem)
            and mem.stale_ticks * p.dt_s < p.mission_brief_s):
        # never informed, but told at deployment which way the swarm sets off; after the opening scan,
        # which shows anyone in the blind zone (setting off at once left members just behind unseen),
        # and for a while only: a robot that started ahead of the swarm otherwise races off for good
        ref = p.route_heading_rad
    if math.isfinite(ref) and mem.stale_ticks * p.dt_s < p.catchup_give_up_s:
        scan_ticks = round(2 * math.pi / p.omega_max_radps / p.dt_s)  # a full turn shows the blind zone
        if math.isfinite(mem.leader_dx_m) and math.hypot(mem.leader_dx_m, mem.leader_dy_m) < p.rendezvous_radius_m:
            if mem.rendezvous_ticks + 1 >= scan_ticks:
                # turned full circle where the leader should be and nobody is there: the estimate
                # was wrong; catch up along the leader heading
                return 0.2 * p.leader_speed_mps, p.omega_max_radps, {
                    "leader_dx_m": NAN, "leader_dy_m": NAN, "rendezvous_ticks": 0}
            return 0.2 * p.leader_speed_mps, p.omega_max_radps, {"rendezvous_ticks": mem.rendezvous_ticks + 1}
        period = round(p.catchup_scan_period_s / p.dt_s)
        if mem.stale_ticks % period >= period - scan_ticks:
            return 0.2 * p.leader_speed_mps, p.omega_max_radps, {}
        goal, speed = _rendezvous(mem, ref, mem.role, p)
        v, w = _steer(float(wrap_angle(goal - obs.heading_rad)), speed, p)
        return v, w, {"rendezvous_ticks": 0}
    if p.search == "spiral":
        return _spiral(mem, p)
    if p.search == "drifting":
        return _drifting_spiral(obs, mem, p)
    ticks_left = mem.search_ticks_left
    if ticks_left <= 0:
        u1, rng = _uniform(mem.rng_state)
        u2, rng = _uniform(rng)
        if p.search == "paper":  # Eq. (8) as printed: a random forward and turn speed, held a while
            v, w, hold_s = u1 * p.search_speed_fraction * p.v_max_mps, u2 * p.omega_max_radps, p.search_hold_s
        elif mem.search_omega_radps == 0.0:
            v, w, hold_s = _scan(u2, p)
        else:
            # then dash: Eq. (8)'s turning alone never leaves the spot. Dashes grow the longer
            # nobody is found (up to 4x): the swarm may be far, and short dashes only dither
            grow = min(4.0, 1.0 + mem.lost_ticks * p.dt_s / 60.0)
            v, w, hold_s = p.v_max_mps, 0.0, p.search_dash_s * (0.5 + u1) * grow
        ticks_left = max(1, round(hold_s / p.dt_s))
        return v, w, {"rng_state": rng, "search_v_mps": v, "search_omega_radps": w, "search_ticks_left": ticks_left - 1}
    return mem.search_v_mps, mem.search_omega_radps, {"search_ticks_left": ticks_left - 1}


def _scanned(mem: Memory) -> bool:
    """The search's opening scan (its first segment, dash or spiral alike) is over."""
    return (mem.search_leg >= 1 or mem.search_omega_radps != 0.0) and mem.search_ticks_left <= 0


def _scan(u: float, p: ControllerParams) -> tuple[float, float, float]:
    """(v, omega, hold_s) of a search's opening scan: turning slowly through the blind zone shows
    everything within R; a random further turn (u in [0, 1) of a full one) points what follows
    (a dash, or the spiral's first leg) in a random direction."""
    turn_rad = 2 * math.pi - p.fov_rad + 2 * math.pi * u
    return 0.1 * p.v_max_mps, p.omega_max_radps, turn_rad / p.omega_max_radps


def _spiral(mem: Memory, p: ControllerParams) -> tuple[float, float, dict]:
    """S1 with nothing to go on: a scan through the blind zone, then a square spiral out from where
    the search began (legs L, L, 2L, 2L, 3L, ... with quarter turns left between them), timed by
    the robot's own clock at a known speed. Random dashes wander off (one carried a robot that
    started out of everyone's reach 435 m from the swarm); the spiral sweeps every point near its
    start before it goes further."""
    if mem.search_ticks_left > 0:
        return mem.search_v_mps, mem.search_omega_radps, {"search_ticks_left": mem.search_ticks_left - 1}
    seg, rng = mem.search_leg, mem.rng_state
    if seg == 0:
        u, rng = _uniform(rng)
        v, w, hold_s = _scan(u, p)
    elif seg % 2:
        leg = (seg + 1) // 2  # 1, 2, 3, ...: lengths 1, 1, 2, 2, 3, ... times L
        v, w, hold_s = p.v_max_mps, 0.0, p.search_spacing_m * ((leg + 1) // 2) / p.v_max_mps
    else:
        v, w, hold_s = 0.0, p.omega_max_radps, 0.5 * math.pi / p.omega_max_radps
    ticks = max(1, round(hold_s / p.dt_s))
    return v, w, {"rng_state": rng, "search_v_mps": v, "search_omega_radps": w,
                  "search_ticks_left": ticks - 1, "search_leg": seg + 1}


def _drifting_spiral(obs: Observation, mem: Memory, p: ControllerParams) -> tuple[float, float, dict]:
    """S1 with nothing to go on, told at deployment the swarm's first heading and speed: a scan, then
    the square spiral of "spiral" (legs L, L, 2L, 2L, ... with quarter turns left) drawn in the frame
    that moves with the swarm (along the route's first heading, or the last leader heading known, at
    the leader's speed). A spiral on the ground sweeps the start area while the swarm drives off;
    this one sweeps the swarm's surroundings wherever it has got to. Each leg is a straight line on
    the ground at v_max: direction u in the moving frame, at the speed s there that |s u + v_l h| = v_max."""
    rel = mem.search_heading_rad
    if not math.isfinite(rel) and (mem.search_leg == 0 or mem.search_ticks_left > 0):
        return _spiral(mem, p)  # the opening scan, as the ground spiral's; its random part points the first leg
    new_leg = mem.search_ticks_left <= 0
    if new_leg:  # straight on from the scan, then a quarter turn left each
        rel = float(wrap_angle(obs.heading_rad if not math.isfinite(rel) else rel + 0.5 * math.pi))
    s, drift = _drift_speeds(rel, mem, p)
    upd: dict = {"search_ticks_left": mem.search_ticks_left - 1}
    if new_leg:
        length_m = p.search_spacing_m * ((mem.search_leg + 1) // 2)
        upd = {"search_heading_rad": rel, "search_leg": mem.search_leg + 1,
               "search_ticks_left": max(1, round(length_m / s / p.dt_s)) - 1}
    gx = s * math.cos(rel) + p.leader_speed_mps * math.cos(drift)
    gy = s * math.sin(rel) + p.leader_speed_mps * math.sin(drift)
    v, w = _steer(float(wrap_angle(math.atan2(gy, gx) - obs.heading_rad)), p.v_max_mps, p)
    return v, w, upd


def _drift_speeds(rel_rad: float, mem: Memory, p: ControllerParams) -> tuple[float, float]:
    """(the speed along rel_rad in the frame moving with the swarm that makes the ground speed v_max,
    the swarm's compass heading)."""
    drift = mem.last_leader_heading_rad if math.isfinite(mem.last_leader_heading_rad) else p.route_heading_rad
    a = rel_rad - drift
    vl = p.leader_speed_mps
    return -vl * math.cos(a) + math.sqrt(p.v_max_mps ** 2 - (vl * math.sin(a)) ** 2), drift


def _leader_ahead(mem: Memory, ref: float, p: ControllerParams) -> bool:
    """The leader vector puts the leader more than rendezvous_radius_m ahead along ref."""
    return (math.isfinite(mem.leader_dx_m)
            and mem.leader_dx_m * math.cos(ref) + mem.leader_dy_m * math.sin(ref) > p.rendezvous_radius_m)


def _leader_estimate(obs: Observation, mem: Memory, nb: Neighbours, ref: float,
                     p: ControllerParams) -> tuple[float, float]:
    """The vector from me to the leader, compass frame: through the informed member in sight that
    is fewest relay hops from the leader (its range and bearing plus its own vector: the leader
    itself says 0), else my last estimate dead-reckoned, else any member's vector."""
    known = np.isfinite(nb.leader_dx_m)
    fresh = _nz(known & nb.informed)
    if len(fresh):
        k = int(fresh[nb.leader_age_ticks[fresh].argmin()])
    elif math.isfinite(mem.leader_dx_m) and math.isfinite(ref):
        # the leader is assumed to go on straight only for a while: it may have turned since
        elapsed_s = mem.step_ticks * p.dt_s
        step = p.leader_speed_mps * elapsed_s if mem.stale_ticks * p.dt_s < p.catchup_predict_s else 0.0
        own = mem.last_v_mps * elapsed_s
        return (mem.leader_dx_m + step * math.cos(ref) - own * math.cos(obs.heading_rad),
                mem.leader_dy_m + step * math.sin(ref) - own * math.sin(obs.heading_rad))
    elif known.any():
        k = int(_nz(known)[nb.range_m[known].argmin()])
    else:
        return NAN, NAN
    a = float(nb.bearing_rad[k]) + obs.heading_rad
    dx, dy = 0.0, 0.0
    if p.leader_vector_motion and nb.role[k] != LEADER and math.isfinite(ref):
        # its vector is a tick old: it has moved since (v, heading of its broadcast), and so has the leader
        step, own = p.leader_speed_mps * p.dt_s, float(nb.v_mps[k]) * p.dt_s
        dx = step * math.cos(ref) - own * math.cos(float(nb.heading_rad[k]))
        dy = step * math.sin(ref) - own * math.sin(float(nb.heading_rad[k]))
    return (float(nb.range_m[k]) * math.cos(a) + float(nb.leader_dx_m[k]) + dx,
            float(nb.range_m[k]) * math.sin(a) + float(nb.leader_dy_m[k]) + dy)


def _yielded_to(obs: Observation, inbox: BroadcastBatch, p: ControllerParams) -> tuple[np.ndarray, np.ndarray]:
    """(range, bearing) of the members a yielding leader waits for: all it sees, or with yield_to
    "seeing" only those whose field of view takes the leader in (their broadcast heading, or the one
    remembered from a moment ago, says so).
    One that cannot see it will not move aside: waited for, a few robots drifting ahead of the
    leader in `large` held it to their half speed and never joined."""
    if p.yield_to == "all":
        return obs.seen_range_m, obs.seen_bearing_rad
    nb = join_seen_and_heard(obs, inbox)
    leader_from_them = wrap_angle(nb.bearing_rad + obs.heading_rad + math.pi - nb.heading_rad)
    sees = np.abs(leader_from_them) <= 0.5 * p.fov_rad
    return nb.range_m[sees], nb.bearing_rad[sees]


def _lead(obs: Observation, mem: Memory, inbox: BroadcastBatch, p: ControllerParams
          ) -> tuple[Command, Broadcast, Memory]:
    """DESIGN 3.9: drive the route (legs by own odometry), avoid like everyone else."""
    elapsed_s = mem.step_ticks * p.dt_s  # its last command ran that long
    odometry = mem.odometry_m + mem.last_v_mps * elapsed_s
    route_h = mem.route_heading_rad if math.isfinite(mem.route_heading_rad) else p.route_heading_rad
    leg = mem.leg_index
    if leg < len(p.route) and odometry >= p.route[leg].after_m:
        goal = p.route[leg].heading_rad
        route_h = _turn_toward(route_h, goal, p.route[leg].turn_rate_radps * elapsed_s)
        if route_h == goal:
            leg += 1
    err = float(wrap_angle(route_h - obs.heading_rad))
    upd = {"avoid_side_ticks": mem.avoid_side_ticks - 1} if mem.avoid_side_ticks > 0 else {}
    # the leader keeps away from what lies ahead of it only: members beside and behind it are its V
    # (driving on opens the gap to them), and shying from them let followers herd it off its route
    centres = np.abs(np.asarray(p.ranger_centers_rad))
    rangers = np.where(centres < 0.5 * math.pi, obs.rangers_m, p.ranger_max_m)
    state, speed = S3_FORM, p.leader_speed_mps
    if fsm_input(rangers, 1, p.safe_distance_m) == I2_TOO_CLOSE:
        v, omega, more, k_s = _avoid(replace(obs, rangers_m=rangers), mem, err, p.leader_speed_mps, p)
        sharp = p.leader_yields and abs(k_s * p.ranger_step_rad) > p.yield_turn_rad
        members = _readings_of(obs, *_yielded_to(obs, inbox, p), p) if sharp else None
        if members is not None and fsm_input(np.where(members, p.ranger_max_m, rangers), 1,
                                             p.safe_distance_m) != I2_TOO_CLOSE:
            # yielding: only members in the way, and going round them is a sharp turn off the route:
            # hold the route and slow for those in front instead (the members avoid the leader on their
            # own). Turning from every follower that came near, the leader wound about in `large`'s crowd
            ahead = members & (centres <= p.yield_turn_rad)
            if ahead.any():
                gap = (float(rangers[ahead].min()) - p.touch_distance_m) / (p.safe_distance_m - p.touch_distance_m)
                speed *= min(1.0, max(0.0, gap))
        else:
            state = S2_AVOID
            upd.update(more)
    if state == S3_FORM:
        v, omega = _steer(err, speed, p)
    v, omega = _clip(v, omega, p)
    mem = _evolve(mem, {**upd, "state": state, "odometry_m": odometry, "route_heading_rad": route_h,
                        "leg_index": leg, "last_v_mps": v})
    bc = Broadcast(mem.robot_id, obs.heading_rad, LEADER, route_h, 0, v, omega, state, NO_TARGET, 0.0, 0.0, 0,
                   odometry, leg)
    return Command(obs.tick, v, omega), bc, mem


def route_heard(mem: Memory, nb: Neighbours, heading_rad: float, ref_rad: float, p: ControllerParams
                ) -> tuple[float, int]:
    """(odometry m, leg) of the leader's route as this follower knows it: the leader's word when it is heard (the
    lowest id, as when two heirs claimed), else what it knew carried on by its own progress along the leader
    heading since (a robot searching in circles has not moved the swarm on)."""
    if len(nb.lead):
        k = nb.lead[nb.id[nb.lead].argmin()] if len(nb.lead) > 1 else nb.lead[0]
        if math.isfinite(nb.route_m[k]) and nb.route_leg[k] >= 0:
            return float(nb.route_m[k]), int(nb.route_leg[k])
    if not math.isfinite(mem.route_m):
        return NAN, -1
    along = math.cos(heading_rad - ref_rad) if math.isfinite(ref_rad) else 1.0
    return mem.route_m + mem.last_v_mps * mem.step_ticks * p.dt_s * along, mem.route_leg


def succession_after_s(p: ControllerParams) -> float:
    """The soonest an heir takes over from a silent leader: once it has not heard it for succession_s and
    the leader heading relayed through the swarm has aged out too."""
    return max(p.succession_s, p.leader_heading_max_age_ticks * p.dt_s)


def count_missed_ticks(mem: Memory, missed: int) -> Memory:
    """The clocks in mem run on by the ticks this robot did not decide on (it hung, or fell behind in realtime
    and skipped frames): as if it had decided on each and seen nothing new. Times since something was seen or
    heard grow, holds and legs run down. Counted by decisions, a robot woken from a hang took a relayed
    heading, a silent leader and a search leg from before it as fresh."""
    if missed <= 0:
        return mem
    return _evolve(mem, {
        "stale_ticks": mem.stale_ticks + missed,
        "leader_silent_ticks": mem.leader_silent_ticks + missed,
        "lost_ticks": mem.lost_ticks + missed,
        "place_ticks": mem.place_ticks + missed,
        "rank_ticks": mem.rank_ticks + missed if mem.rank_ticks else 0,  # 0: no lower count being held out
        "rendezvous_ticks": mem.rendezvous_ticks + missed if mem.rendezvous_ticks else 0,
        "avoid_side_ticks": max(0, mem.avoid_side_ticks - missed),
        "search_ticks_left": mem.search_ticks_left - missed if mem.search_ticks_left > 0 else mem.search_ticks_left,
    })


def decide(obs: Observation, mem: Memory, p: ControllerParams) -> tuple[Command, Broadcast, Memory]:
    """Algorithm 1: one control step of one robot."""
    ticks_since = max(1, obs.tick - mem.last_tick) if mem.last_tick >= 0 else 1
    out_s = ticks_since * p.dt_s if mem.last_tick >= 0 else 0.0
    inbox, heard = remember_broadcasts(obs, mem, p.broadcast_memory_ticks)
    mem = _evolve(count_missed_ticks(mem, ticks_since - 1), {"heard": heard, "last_tick": obs.tick,
                                                             "step_ticks": ticks_since})
    nb = join_seen_and_heard(obs, inbox)
    if mem.is_leader:
        if out_s > succession_after_s(p):
            # out of action (hung, or cut off) for longer than an heir waits: the swarm may well have a new leader,
            # gone on ahead, which cannot see this one in its blind zone behind it. Leading on, the two split the
            # swarm for good (FIVE, leader hung from 30 s to 60 s: two leaders and none in slot at 200 s); as a
            # follower it catches up along its route heading. With no successor, an heir takes over soon after.
            mem = _evolve(mem, {"is_leader": False, "role": mem.side_role, "heir": False, "leader_silent_ticks": 0,
                                "last_leader_heading_rad": mem.route_heading_rad, "route_heading_rad": NAN,
                                "route_m": mem.odometry_m, "route_leg": mem.leg_index})
        elif mem.side_role != NO_ROLE and len(nb.lead) and int(nb.id[nb.lead].min()) < mem.robot_id:
            # two heirs claimed: the one that sees a leader with a lower id steps down
            mem = _evolve(mem, {"is_leader": False, "role": mem.side_role, "heir": False,
                                "leader_silent_ticks": 0, "route_heading_rad": NAN,
                                "route_m": mem.odometry_m, "route_leg": mem.leg_index})
        else:
            return _lead(obs, mem, inbox, p)
    lh, lage = relay_leader_heading(mem, nb, p.leader_heading_max_age_ticks, ticks_since)
    informed = lage >= 0
    stale_ticks = 0 if informed else mem.stale_ticks + 1

    # the frame that defines "ahead": the relayed leader heading, else the last one known
    # (stale, but common to the group, so no cycle of followers can form)
    ref = lh if informed else mem.last_leader_heading_rad
    ldx, ldy = _leader_estimate(obs, mem, nb, ref, p)
    role = choose_role(mem.role, obs.heading_rad, nb)
    if (p.role_rule == "track" and mem.role == NO_ROLE and informed and math.isfinite(ldx)
            and not len(nb.lead)):
        role = side_of_track(ldx, ldy, lh)
    if p.role_rule == "even" and mem.role == NO_ROLE:
        role = even_part(role, nb)
    frame = _turn_frame(mem.slot_frame_rad, ref, p, ticks_since)
    target = None
    desired_phi = math.pi  # never informed: fall in directly behind
    if math.isfinite(ref):
        target = choose_target(nb, role, obs.heading_rad, ref, p.ahead_margin_m)
        if target is not None and role == NO_ROLE:
            role = side_of_target(nb, target, obs.heading_rad, ref)
        if role != NO_ROLE:
            desired_phi = p.desired_bearing_rad(role)
    else:
        # never informed: fall in behind a member that was (it has a part in the V), front first.
        # Members as lost as this robot are no guide: three of them following each other circle for ever.
        sided = (nb.role == LEFT) | (nb.role == RIGHT)
        front = _nz(sided & (np.abs(nb.bearing_rad) < 0.5 * math.pi))
        pool = front if len(front) else _nz(sided)
        if len(pool):
            target = int(pool[nb.range_m[pool].argmin()])

    # leader succession: the heir that has not heard the leader for succession_s takes over its route,
    # once the relayed leader heading has expired too: a leader merely out of the heir's sight (say
    # behind an obstacle) is still heard of through the others, and a dead one's heading ages out
    silent = 0 if len(nb.lead) else mem.leader_silent_ticks + 1
    heir = bool(nb.role[target] == LEADER) if target is not None else mem.heir
    if (heir and not informed and role in (LEFT, RIGHT) and silent * p.dt_s >= p.succession_s
            and math.isfinite(ref)):
        # it carries the route on from where it reckons the leader was on it (_lead adds this step's progress);
        # with a fresh route (the legs skipped) a `turn` swarm whose leader died before the turn never turned
        known = mem.route_leg >= 0 and math.isfinite(mem.route_m)
        mem = _evolve(mem, {"is_leader": True, "side_role": role, "role": LEADER, "heir": False,
                            "route_heading_rad": ref, "leg_index": mem.route_leg if known else len(p.route),
                            "odometry_m": mem.route_m if known else 0.0,
                            "leader_silent_ticks": 0, "target_id": NO_TARGET})
        return _lead(obs, mem, inbox, p)
    route_m, route_leg = route_heard(mem, nb, obs.heading_rad, ref, p)

    inp = fsm_input(_without_target(obs, nb, target, p), len(obs.seen_id), p.safe_distance_m)
    place, rank_ticks = mem.place, mem.rank_ticks
    known = math.isfinite(ldx) and math.isfinite(frame)  # where the leader is, and the frame its arms lie in
    if p.far_goal != "rank":
        # my place in my arm: one past my target's, if it is of my arm or the leader (a chain through a member
        # of the other part, or one without a part, is no arm)
        place = (int(nb.place[target]) + 1 if target is not None and nb.place[target] >= 0
                 and nb.role[target] in (role, LEADER) else -1)
    elif role in (LEFT, RIGHT) and known:  # my place is my rank
        arm = math.atan2(*arm_link(p.desired_bearing_rad(role), frame, p)[::-1])
        apex_in_view = abs(wrap_angle(math.atan2(ldy, ldx) - obs.heading_rad)) <= 0.5 * p.fov_rad
        place, rank_ticks = _held_rank(arm_rank(nb, role, ldx, ldy, obs.heading_rad, arm, p.rank_margin_m),
                                       apex_in_view, mem, p)
    mem = _evolve(mem, {
        "rank_ticks": rank_ticks,
        "place": place,
        "place_ticks": mem.place_ticks + 1 if place == mem.place else 0,
        "avoid_side_ticks": max(0, mem.avoid_side_ticks - 1),
        "leader_dx_m": ldx,
        "leader_dy_m": ldy,
        "role": role,
        "leader_heading_rad": lh,
        "leader_age_ticks": lage,
        "last_leader_heading_rad": lh if informed else mem.last_leader_heading_rad,
        "lost_ticks": mem.lost_ticks + 1 if inp == I1_NOBODY else 0,
        "stale_ticks": stale_ticks,
        "heir": heir,
        "leader_silent_ticks": silent,
        "target_id": int(nb.id[target]) if target is not None else NO_TARGET,
        "slot_frame_rad": frame,
        "route_m": route_m,
        "route_leg": route_leg,
    })
    if (target is not None or informed) and mem.search_leg:  # found: a later search spirals from there
        mem = _evolve(mem, {"search_leg": 0, "search_ticks_left": 0, "search_heading_rad": NAN})
    upd = {}

    if inp == I1_NOBODY:
        state = S1_SEARCH
        v, omega, upd = _search(obs, mem, p)
    elif inp == I2_TOO_CLOSE:
        state = S2_AVOID
        if target is not None:
            frame_h = _slot_frame(nb, target, frame, p)[0]
            sx, sy = _slot_position(nb, target, obs.heading_rad, desired_phi, p.desired_distance_m, frame_h)
            desired = math.atan2(sy, sx)
        elif math.isfinite(mem.leader_dx_m):  # catching up along a wall: still head for the leader
            desired = float(wrap_angle(math.atan2(mem.leader_dy_m, mem.leader_dx_m) - obs.heading_rad))
        elif math.isfinite(ref):
            desired = float(wrap_angle(ref - obs.heading_rad))
        else:
            # searching: turn away from what is near rather than slide along it (a lost robot that
            # met a wall followed it the length of the arena)
            desired = float(wrap_angle(p.ranger_centers_rad[int(obs.rangers_m.argmin())] + math.pi))
        v, omega, upd, _ = _avoid(obs, mem, desired, p.v_max_mps, p)
    else:
        state = S3_FORM
        # the frame the slot is defined in: the leader's heading (Eq. 9's "heading error with the leader"),
        # so one wobbling target does not swing every slot behind it; the target's own as the option
        frame_h, frame_w = _slot_frame(nb, target, frame, p) if target is not None else (NAN, 0.0)
        slot = _slot_position(nb, target, obs.heading_rad, desired_phi, p.desired_distance_m, frame_h) \
            if target is not None else None
        if slot is not None and math.hypot(*slot) > p.capture_range_m:
            # far from the slot: Eq. (11) is a local law; with large errors its omega saturates and the
            # robot orbits on the spot. Head for the slot point instead, faster the further it is.
            if p.far_goal == "place" and mem.place > 0 and mem.place_ticks * p.dt_s >= p.place_settle_s and known:
                slot = _placed_slot(ldx, ldy, mem.place, desired_phi, frame, obs.heading_rad, p)
            elif p.far_goal == "rank" and mem.place > 0 and known:
                # near the point, the slot behind my target: two robots of one rank (or a gap) would each hold
                # a point not behind its target, and a robot in its slot counts its rank right
                ranked = _placed_slot(ldx, ldy, mem.place, desired_phi, frame, obs.heading_rad, p)
                slot = ranked if math.hypot(*ranked) > p.place_reach_m else slot
            bearing = math.atan2(slot[1], slot[0])
            speed = min(p.v_max_mps, float(nb.v_mps[target]) + p.k_l_per_s * math.hypot(*slot))
            v, omega = speed * max(0.0, math.cos(bearing)), p.heading_gain_per_s * 2.0 * bearing
        elif target is not None:
            rel = relative_to_target(
                float(nb.range_m[target]), float(nb.bearing_rad[target]),
                float(wrap_angle(frame_h - obs.heading_rad)), p.offset_d_m,
            )
            v, omega = l_phi_command(
                rel, p.desired_distance_m, desired_phi, float(nb.v_mps[target]), frame_w,
                p.k_l_per_s, p.k_phi_per_s, p.offset_d_m, p.law,
            )
        elif (math.isfinite(ref) and (informed or stale_ticks * p.dt_s >= p.catchup_give_up_s)
              and not _leader_ahead(mem, ref, p)):
            # nobody visible ahead: this robot leads its group and the leader is behind it (in its
            # blind zone); drift on slowly so the leader catches up. Racing ahead would drag the
            # whole group further from the leader. A leader vector that puts the leader well ahead
            # says otherwise: then it catches up (a robot inside the V, beside the arm it could not
            # join, drifted at half speed with the leader 128 m ahead and fell out of the run).
            v, omega = _steer(float(wrap_angle(ref - obs.heading_rad)), p.wait_speed_factor * p.leader_speed_mps, p)
        else:
            # the head of a group cut off from the relay finds the swarm as a lone robot would (a
            # group that only waits falls ever further behind a leader moving on); a never-informed
            # robot has nobody to follow yet
            state = S1_SEARCH
            v, omega, upd = _search(obs, mem, p)

    v, omega = _clip(v, omega, p)
    mem = _evolve(mem, {"rendezvous_ticks": 0, **upd, "state": state, "last_v_mps": v})
    bc = Broadcast(mem.robot_id, obs.heading_rad, role, lh, lage, v, omega, state, mem.target_id,
                   mem.leader_dx_m, mem.leader_dy_m, mem.place)
    return Command(obs.tick, v, omega), bc, mem

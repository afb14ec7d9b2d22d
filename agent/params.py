"""Controller parameters (paper Section 4 defaults) and the Eq. (18) safety check."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from functools import cached_property

from agent.wire import LEFT

LAWS = ("solved", "paper")
SEARCHES = ("scan_dash", "spiral", "drifting", "paper")

# Named variants of the algorithm: parameter overrides on top of each scenario's own (docs/algorithm.md).
# The default is the best measured (docs/results.jsonl): "ranked" with a 1 cm margin ahead since the twenty-eighth
# session, "abreast" (ranked, 0.5 m) from the sixteenth, "chained" before it, "classic" until the twelfth.
ABREAST = {"ahead_margin_m": 0.5}
CHAINED = {"far_goal": "target", "leader_vector_motion": False, **ABREAST}
CLASSIC = {"catchup_predict_s": 60.0, "catchup_speed_factor": 1.6, "rendezvous": "apex", "search": "scan_dash",
           **CHAINED}
VARIANTS = {
    "default": {},
    # a robot catching up reckons the leader on for 60 s and drives at 1.6 times its speed, for its slot
    # behind the leader; one with nothing to go on scans and dashes at random
    "classic": CLASSIC,
    # the paper read literally: Eq. (11) as printed, Eq. (8) search, slots in the target's own frame,
    # a leader that goes round members as round anything else, and on the right when both sides are free
    "paper": {**CLASSIC, "law": "paper", "search": "paper", "slot_frame": "target", "leader_yields": False,
              "leader_open_side": False},
    # a robot with nothing to go on sweeps a square spiral out from where it is, not round the swarm
    "spiral": {"search": "spiral"},
    # the default's parts, for "classic+...": a square spiral drawn in the frame moving with the swarm, told
    # at deployment the route's first heading and the leader's speed (not in the paper): it sweeps round
    # the swarm wherever it has got to
    "sweeping": {"search": "drifting"},
    # never-informed robots that find nobody scan, then head along the route's first heading (not in the paper)
    "briefed": {"mission_brief": True},
    # a robot takes the part of the side of the leader's track it is on, from the relayed leader vector,
    # instead of copying its nearest neighbour's: arms as even as the start (paper Section 5.2)
    "balanced": {"role_rule": "track"},
    # a robot takes the part fewer of the members it sees or hears have taken (not in the paper, whose
    # Section 5.2 names the uneven V as a weakness): in `obstacles` the one-sided Vs formed 20 s late
    "even": {"role_rule": "even"},
    # the default until the sixteenth session: a follower out of its slot heads for the slot behind its target
    # (the arm straightens from the apex one robot at a time)
    "chained": CHAINED,
    # the default until the twenty-eighth session: a member less than 0.5 m ahead is not ahead, so two followers
    # of one arm abreast both follow the arm's tail and fight over its slot for good (docs/findings.md)
    "abreast": ABREAST,
    # a follower out of its slot heads for the point its place in the arm puts it at, not for the slot
    # behind its target: a bent arm closes in at once
    "placed": {"far_goal": "place", "leader_vector_motion": True},
    # the default's: ...or for the point its rank among the members of its part it sees puts it at (sorted by
    # how near the apex they are along the arm), known from the start's crowd on
    "ranked": {"far_goal": "rank", "leader_vector_motion": True},
    # the old default (until b728540): the leader goes round members in its way as round obstacles,
    # however sharp the turn (the default yields to them instead: docs/algorithm.md item 11)
    "swerving": {"leader_yields": False},
    # the yielding leader waits only for members that can see it, and goes round those that cannot
    # (they will not move aside: in their blind zone it is nobody's to avoid)
    "passing": {"yield_to": "seeing"},
    # the default's: a robot catching up with a swarm out of sight reckons the leader going on along its
    # heading for as long as it takes, not for 60 s, and drives at v_max (docs/algorithm.md)
    "chasing": {"catchup_predict_s": math.inf, "catchup_speed_factor": 2.0},
    # the default's: a robot with a part catching up heads for the nearest point of its arm (the ray from the
    # leader at phi_d), not for the apex: a group cut off 200 m behind `large`'s leader drove up the hollow of
    # the V, 130 m from either arm, and crowded in at the apex
    "flanking": {"rendezvous": "arm"},
}
BASES = ("classic", "paper")  # may come first in a joined name, and the parts after it override it


def variant_overrides(name: str) -> dict:
    """The parameter overrides of a variant, or of variants joined by '+' (say "briefed+balanced", or
    "classic+chasing": a base first, which the parts after it override).

    Raises ValueError naming an unknown part, a base not first, or two parts that set one parameter
    differently."""
    parts = name.split("+")
    for n, part in enumerate(parts):
        if part not in VARIANTS:
            raise ValueError(f"unknown variant {part!r}: known variants are {', '.join(VARIANTS)} (join with '+')")
        if part in BASES and n > 0:
            raise ValueError(f"variant {name!r}: {part!r} is a base, and comes first or not at all")
    base = VARIANTS[parts[0]] if parts[0] in BASES else {}
    merged: dict = {}
    for part in parts[1:] if base else parts:
        for key, value in VARIANTS[part].items():
            if merged.get(key, value) != value:
                raise ValueError(f"variant {name!r}: its parts set {key} differently")
            merged[key] = value
    return {**base, **merged}


@dataclass(frozen=True)
class RouteLeg:
    """A leg of the leader's route, triggered by its own odometry (no GPS)."""

    after_m: float  # odometry at which the leg starts
    heading_rad: float  # compass heading the route turns to
    turn_rate_radps: float  # how fast the route heading turns


@dataclass(frozen=True)
class ControllerParams:
    safe_distance_m: float = 5.0  # d_s
    desired_distance_m: float = 6.0  # l_d = 1.2 d_s
    v_angle_rad: float = math.radians(100.0)  # gamma, the V's opening angle
    fov_rad: float = math.radians(250.0)
    v_max_mps: float = 2.0
    omega_max_radps: float = 1.0
    dt_s: float = 0.1  # update cycle T
    leader_speed_mps: float = 1.0
    k_l_per_s: float = 1.0  # Eq. (10) gain on distance
    k_phi_per_s: float = 0.5  # Eq. (10) gain on bearing
    offset_d_m: float = 0.3  # control-point offset d of Eq. (9)-(11)
    slot_frame: str = "leader"  # slot placed in the leader-aligned frame ("leader") or the target's ("target")
    # the slot frame follows the leader heading at most this fast: turned at once, it swung whole arms about
    # the apex faster than their tails could drive, and `turn` broke up at the corner (docs/algorithm.md)
    slot_frame_rate_radps: float = 0.01
    capture_range_m: float = 4.0  # within this of its slot a follower uses Eq. (11), further out it heads there
    # where a follower out of its slot heads: "target" (its slot behind its target) or "place" (the point
    # its place in the arm puts it at from the leader, by the leader vector) or "rank" (the point of its rank
    # along its arm, counted from the members in sight; docs/algorithm.md item 3)
    far_goal: str = "rank"
    place_settle_s: float = 10.0  # "place": only once my place has held this long ("rank": a lower one)
    place_reach_m: float = 12.0  # "rank": the point is headed for only while further than this
    rank_margin_m: float = 2.0  # "rank": a member counts as nearer the apex than I by at least this
    # a member's leader vector taken with its motion and the leader's over the tick since it was sent
    leader_vector_motion: bool = True
    omega_feedforward: float = 1.0  # weight of the target's broadcast omega_l in Eq. (11)
    # the part of a robot that cannot see the leader: "copy" the nearest member's with a part (DESIGN
    # 3.5), or "track": the side of the leader's track the relayed leader vector puts it on; or for any
    # robot, "even": the part fewer of the members it sees or hears have, on a tie as "copy"
    role_rule: str = "copy"
    law: str = "solved"  # "solved": Eq. (9)-(10) solved exactly; "paper": Eq. (11) as printed
    ranger_count: int = 9  # 2a + 1 sectors
    ranger_width_rad: float = math.radians(30.0)
    ranger_max_m: float = 10.0
    vfh_window: int = 1  # l of Eq. (14)
    touch_distance_m: float = 1.0  # S2: a ranger reading below this in front turns the robot in place
    avoid_side_hold_s: float = 3.0  # keep going round on the same side this long after S2
    leader_heading_max_age_ticks: int = 50
    broadcast_memory_ticks: int = 5  # a member seen but not heard is taken at its last word this long
    # S1 with nothing to go on: "scan_dash" (scans and random straight dashes), "spiral" (a scan, then
    # a square spiral out from where the search began), "drifting" (that spiral in the frame moving with
    # the swarm, along the route's first heading at the leader's speed: the default since the twelfth
    # session) or "paper" (Eq. 8 as printed)
    search: str = "drifting"
    # a never-informed robot that finds nobody catches up along the route's first heading, as if told
    # at deployment which way the swarm sets off (not in the paper: there a follower knows nothing)
    mission_brief: bool = False
    mission_brief_s: float = 90.0  # how long after power-on that brief holds; then the robot searches
    search_spacing_m: float = 30.0  # "spiral": the first leg, and how much each loop widens
    search_dash_s: float = 10.0  # mean length of a dash
    search_hold_s: float = 4.0  # "paper": hold a random (v, omega) this long
    search_speed_fraction: float = 0.5  # S1: v_r drawn in (0, fraction * v_max)
    catchup_speed_factor: float = 2.0  # S1 catch-up: this times the leader speed (v_max; "classic" 1.6)
    # stale this long: stop catching up (search if alone, else wait). Never, by default: a group cut off
    # at `turn`'s corner that gave up after 90 s drifted at half speed and never came back
    catchup_give_up_s: float = math.inf
    # the dead-reckoned swarm moves on along the leader heading this long: for good ("classic": 60 s, and a
    # group cut off 300 m behind `large`'s leader closed on a frozen point at 1.6 m/s and never came back)
    catchup_predict_s: float = math.inf
    catchup_gain_per_s: float = 0.1  # S1 catch-up: pull toward the dead-reckoned swarm, per metre away
    catchup_scan_period_s: float = 20.0  # a full scanning turn this often
    rendezvous_radius_m: float = 8.0  # catch-up: scan once the dead-reckoned swarm is this close
    # where a robot with a part catches up to: "apex" (its slot behind the leader) or "arm" (the point of its
    # arm nearest it, arm_inward_m nearer the apex: on the arm's line it goes on toward the apex to the tail)
    rendezvous: str = "arm"
    arm_inward_m: float = 20.0
    wait_speed_factor: float = 0.5  # informed but nobody ahead: drift at this times leader speed
    # the leader turns at most yield_turn_rad off its route for members; rather than turn further it
    # holds the route and slows for the members within yield_turn_rad of its heading (not in the paper:
    # turning from every follower that came near, `large`'s leader wound about in its crowd and stalled)
    leader_yields: bool = True
    yield_turn_rad: float = math.radians(45.0)
    yield_to: str = "all"  # the members it yields to: "all", or "seeing" (only those that can see it)
    # something dead ahead, free either side: the leader goes round on the more open side (the paper leaves
    # Eq. 17's tie open). Going right on a tie, `obstacles`' leader drove 11 m along a block whose near
    # corner was 0.2 m to its left and lost 9 s, and the V with it (docs/findings.md)
    leader_open_side: bool = True
    succession_s: float = 3.0  # an heir that has not heard the leader this long takes over
    # "ahead" means a forward coordinate above this: a hair, so that of two followers abreast one follows the
    # other (every target still strictly ahead: no cycle), not both the same tail (docs/algorithm.md item 7)
    ahead_margin_m: float = 0.01
    heading_gain_per_s: float = 1.0  # leader / catch-up steering gain
    route_heading_rad: float = math.pi / 2  # leader's initial route heading
    route: tuple[RouteLeg, ...] = field(default_factory=tuple)

    @cached_property  # read on the controller's hot path; the parameters never change
    def ranger_centers_rad(self) -> tuple[float, ...]:
        """Nine sector centres spread so the outer edges meet the FOV edges (+-125 deg)."""
        n = self.ranger_count
        span = self.fov_rad - self.ranger_width_rad
        return tuple(-0.5 * span + span * k / (n - 1) for k in range(n))

    @property
    def ranger_step_rad(self) -> float:
        """beta of Eq. (19)-(20): angular step between sector centres."""
        return (self.fov_rad - self.ranger_width_rad) / (self.ranger_count - 1)

    def desired_bearing_rad(self, role: int) -> float:
        """phi_d: where a follower sits in its target's frame (left part behind-left)."""
        phi = math.pi - 0.5 * self.v_angle_rad
        return phi if role == LEFT else -phi


def safety_coefficient(p: ControllerParams) -> float:
    """K_s of Eq. (18): d_s = K_s (v_max / omega_max + v_max T)."""
    return p.safe_distance_m / (p.v_max_mps / p.omega_max_radps + p.v_max_mps * p.dt_s)


def check_params(p: ControllerParams) -> list[str]:
    """Problems with a parameter set, each naming the parameter; empty when usable."""
    problems = []
    for name in ("safe_distance_m", "desired_distance_m", "v_max_mps", "omega_max_radps", "dt_s", "offset_d_m"):
        if not getattr(p, name) > 0:
            problems.append(f"{name} must be > 0 (got {getattr(p, name)})")
    for f in fields(ControllerParams):  # distances, durations, speeds, gains, counts: none is negative
        v = getattr(p, f.name)
        if f.name != "route_heading_rad" and isinstance(v, (int, float)) and not isinstance(v, bool) and v < 0:
            problems.append(f"{f.name} must be >= 0 (got {v})")
    if not 0 < p.v_angle_rad < math.pi:
        problems.append("v_angle must lie in (0, 180) degrees")
    if not 0 < p.fov_rad <= 2 * math.pi:
        problems.append("fov must lie in (0, 360] degrees")
    if p.search not in SEARCHES:
        problems.append(f"search must be one of {SEARCHES} (got {p.search!r})")
    if p.slot_frame not in ("leader", "target"):
        problems.append(f"slot_frame must be 'leader' or 'target' (got {p.slot_frame!r})")
    if p.role_rule not in ("copy", "track", "even"):
        problems.append(f"role_rule must be 'copy', 'track' or 'even' (got {p.role_rule!r})")
    if p.far_goal not in ("target", "place", "rank"):
        problems.append(f"far_goal must be 'target', 'place' or 'rank' (got {p.far_goal!r})")
    if p.rendezvous not in ("apex", "arm"):
        problems.append(f"rendezvous must be 'apex' or 'arm' (got {p.rendezvous!r})")
    if p.yield_to not in ("all", "seeing"):
        problems.append(f"yield_to must be 'all' or 'seeing' (got {p.yield_to!r})")
    if p.law not in LAWS:
        problems.append(f"law must be one of {LAWS} (got {p.law!r})")
    if p.ranger_count < 3 or p.ranger_count % 2 == 0:
        problems.append("ranger_count must be odd and >= 3")
    if p.leader_speed_mps > p.v_max_mps:
        problems.append("leader_speed_mps must not exceed v_max_mps")
    elif p.search == "drifting" and p.leader_speed_mps >= p.v_max_mps:
        problems.append("search 'drifting' needs leader_speed_mps < v_max_mps: a robot must outrun the swarm "
                        "to search round it")
    if not problems and safety_coefficient(p) <= 1.0:
        problems.append(
            f"Eq. (18) violated: K_s = {safety_coefficient(p):.2f} <= 1 for d_s = {p.safe_distance_m} m, "
            f"v_max = {p.v_max_mps} m/s, omega_max = {p.omega_max_radps} rad/s, T = {p.dt_s} s"
        )
    return problems


def params_to_dict(p: ControllerParams) -> dict:
    """The parameters as plain data (for the world/scenario queryable)."""
    out = {f.name: getattr(p, f.name) for f in fields(ControllerParams) if f.name != "route"}
    out["route"] = [[leg.after_m, leg.heading_rad, leg.turn_rate_radps] for leg in p.route]
    return out


def params_from_dict(d: dict) -> ControllerParams:
    """Inverse of params_to_dict; unknown or badly typed fields raise ValueError naming them."""
    names = {f.name: f for f in fields(ControllerParams)}
    kw = {}
    for k, v in d.items():
        if k not in names:
            raise ValueError(f"unknown parameter {k!r}")
        if k == "route":
            kw[k] = tuple(RouteLeg(float(a), float(h), float(r)) for a, h, r in v)
        else:
            kw[k] = type(getattr(ControllerParams(), k))(v)
    return ControllerParams(**kw)

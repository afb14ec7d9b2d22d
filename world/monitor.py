"""Watches a run from ground truth: formation windows, disturbances, events, the summary.

Used alike by the in-process engine and the world process, so both report the same.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from agent.wire import LEADER, LEFT, RIGHT, S1_SEARCH, S2_AVOID
from world.metrics import (
    FormationSample,
    FormationTracker,
    format_out_of_slot,
    out_of_slot_reasons,
    reachable_within,
    sample,
)
from world.scenario import Scenario
from world.step import BroadcastTable, WorldState


def _say_they_lead(state: WorldState, table: BroadcastTable) -> np.ndarray:
    return np.flatnonzero(state.alive & table.has & (table.batch.role == LEADER))


def heard_fields(table: BroadcastTable) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(state, role, target) per robot from its last broadcast; 0, 0 and -1 for one never heard."""
    return (np.where(table.has, table.batch.state, 0), np.where(table.has, table.batch.role, 0),
            np.where(table.has, table.batch.target_id, -1))


ROUTE_END_TOLERANCE_RAD = math.radians(10.0)


def on_the_last_leg(heading_rad: float, scenario: Scenario) -> bool:
    """The leader heads along its route's last leg (within 10 deg), or the route has no legs: a swarm counts as
    settled only once it has made its turns. By distance alone, one whose new leader never turned was counted
    formed on the straight in `turn`."""
    route = scenario.params.route
    if not route:
        return True
    return abs(math.remainder(heading_rad - route[-1].heading_rad, math.tau)) <= ROUTE_END_TOLERANCE_RAD


def current_leader(state: WorldState, table: BroadcastTable, last: int | None = None) -> int:
    """The live robot that says it leads, lowest id first (after a succession there may briefly be two); while
    none does (the leader died, and no heir has said it leads yet), last, the one that led last, dead or not; the
    scenario's leader until anyone has spoken."""
    says = _say_they_lead(state, table)
    if len(says):
        return int(says[0])
    return state.leader if last is None else last


@dataclass
class RunMonitor:
    scenario: Scenario
    seed: int
    history_every_ticks: int = 10
    tracker: FormationTracker = None
    leader_travel_m: float = 0.0
    formed_at_s: float | None = None
    last: FormationSample | None = None
    events: list = field(default_factory=list)  # (time_s, kind, text)
    trail: list = field(default_factory=list)  # poses every history_every_ticks
    series: list = field(default_factory=list)  # (time_s, max|e_l|/l_d, max|e_phi| rad, in_slot, alive)
    disturbances: list = field(default_factory=list)  # kills and the like, with time to re-form
    run_past_formation: bool = False  # keep going after the final formation (fault experiments)
    _prev_leader_xy: np.ndarray | None = None
    _leader: int | None = None
    _formed_announced: bool = False
    start_apart: int | None = None  # followers not linked to the leader at power-on (reachable_within R)

    def __post_init__(self):
        self.tracker = FormationTracker(self.scenario.formed_hold_s)

    def observe(self, state: WorldState, table: BroadcastTable) -> bool:
        """Feed the state at tick k with the broadcasts decided at k; True once the run is done."""
        s = self.scenario
        if self.start_apart is None:
            linked = reachable_within(state.pose[:, :2], s.sensing_radius_m, state.leader)
            self.start_apart = int((~linked & state.alive).sum())
        lead = current_leader(state, table, self._leader)
        if lead != self._leader:
            if self._leader is not None:
                self.event(state.time_s, "leader", f"robot {lead} leads now (was {self._leader})")
            self._leader, self._prev_leader_xy = lead, None
        xy = state.pose[lead, :2]
        if self._prev_leader_xy is not None:
            self.leader_travel_m += float(np.hypot(*(xy - self._prev_leader_xy)))
        self._prev_leader_xy = xy.copy()
        smp = sample(state.pose, state.alive, *heard_fields(table), lead, s.params.desired_distance_m,
                     s.params.desired_bearing_rad(LEFT))
        self.last = smp
        if state.tick % self.history_every_ticks == 0:
            self.trail.append(state.pose.copy())
            self.series.append((state.time_s, smp.max_abs_el_frac, smp.max_abs_ephi_rad, smp.in_slot,
                                int(state.alive.sum())))
        settled = self.tracker.settle_time_s is not None or (
            self.leader_travel_m >= s.settle_after_leader_m and on_the_last_leg(float(state.pose[lead, 2]), s))
        if settled and self.tracker.settle_time_s is None and s.settle_after_leader_m > 0:
            turned = ", on its route's last leg" if s.params.route else ""
            self.event(state.time_s, "settled",
                       f"disturbances over (leader travelled {self.leader_travel_m:.0f} m{turned})")
        final = self.tracker.update(state.time_s, smp.ok, settled)
        t = self.tracker
        if t.windows and t.windows[-1] == t.run_start_s and not self._formed_announced:
            self._formed_announced = True
            self.event(self.tracker.run_start_s, "formed", f"formed at {self.tracker.run_start_s:.1f} s "
                       f"(held {s.formed_hold_s:g} s)")
        if self.tracker.run_start_s is None:
            self._formed_announced = False
        if self.tracker.run_start_s is not None:
            for d in self.disturbances:
                # re-formed after a disturbance: formed, and held for the hold time after it (a V that
                # holds through a kill re-forms at once)
                start = max(self.tracker.run_start_s, d["time_s"])
                if d["reformed_at_s"] is None and state.time_s - start >= s.formed_hold_s - 1e-9:
                    d["reformed_at_s"] = round(start, 3)
                    d["time_to_reform_s"] = round(start - d["time_s"], 3)
        if final is not None and self.formed_at_s is None:
            self.formed_at_s = final
            if not self.run_past_formation:
                return True
        return state.time_s >= s.time_limit_s

    def final_table(self, table: BroadcastTable) -> None:
        _, self.final_roles, self.final_targets = heard_fields(table)

    def leader(self, state: WorldState, table: BroadcastTable) -> int:
        """The robot leading now, as observe() last took it (current_leader)."""
        return current_leader(state, table, self._leader)

    def out_of_slot(self, state: WorldState, table: BroadcastTable) -> dict[str, int]:
        """The live followers out of slot now, by reason (metrics.OUT_OF_SLOT_REASONS)."""
        p = self.scenario.params
        return out_of_slot_reasons(state.pose, state.alive, *heard_fields(table), self.leader(state, table),
                                   p.desired_distance_m, p.desired_bearing_rad(LEFT))

    def event(self, time_s: float, kind: str, text: str) -> None:
        self.events.append((round(time_s, 3), kind, text))
        if kind in ("died", "rejoined", "leader"):
            self.disturbances.append({"kind": kind, "time_s": round(time_s, 3), "text": text, "reformed_at_s": None,
                                      "time_to_reform_s": None})

    def summary(self, state: WorldState, table: BroadcastTable, mode: str, wall_time_s: float,
                robot_steps: int) -> dict:
        s = self.scenario
        self.final_table(table)
        roles = np.where(table.has & state.alive, table.batch.role, 0)
        return {
            "scenario": s.name,
            "seed": self.seed,
            "robots": s.robots,
            "mode": mode,
            "sensing_radius_m": s.sensing_radius_m,
            "variant": s.variant,
            "success": self.formed_at_s is not None,
            "formed_at_s": self.formed_at_s,
            "first_formed_at_s": self.tracker.first_formed_s,
            "settled_at_s": self.tracker.settle_time_s,
            "sim_time_s": round(state.time_s, 6),
            "ticks": state.tick,
            "dt_s": s.params.dt_s,
            "wall_time_s": round(wall_time_s, 3),
            "robot_steps_per_s": round(robot_steps / wall_time_s, 1) if wall_time_s > 0 else None,
            "contacts": state.contacts,
            "min_separation_m": round(state.min_separation_m, 4) if math.isfinite(state.min_separation_m) else None,
            "left": int(np.sum(roles == LEFT)),
            "right": int(np.sum(roles == RIGHT)),
            "alive": int(state.alive.sum()),
            "leader": self.leader(state, table),
            "leaders": len(_say_they_lead(state, table)),
            "in_slot": self.last.in_slot if self.last else 0,
            "out_of_slot": self.out_of_slot(state, table),  # live followers out of slot at the end, by reason
            "leader_travel_m": round(self.leader_travel_m, 2),
            "start_apart": self.start_apart,
            "events": [list(e) for e in self.events],
            "disturbances": self.disturbances,
            "final_poses": [[i, float(p[0]), float(p[1]), float(p[2])] for i, p in enumerate(state.pose)],
        }


def tracer(every_s: float, dt_s: float, write):
    """An on_tick hook (state, table, v, w, monitor) that writes, every every_s simulated seconds, who is
    in slot, why the others are not, and how many search (S1) and avoid (S2)."""
    every = max(1, round(every_s / dt_s))

    def trace(state: WorldState, table: BroadcastTable, v, w, monitor: RunMonitor) -> None:
        if state.tick % every:
            return
        smp = monitor.last
        states = table.batch.state[table.has & state.alive]
        out = format_out_of_slot(monitor.out_of_slot(state, table))
        write(f"t {state.time_s:7.1f} s  in slot {smp.in_slot}/{smp.followers}"
              f"{'; out: ' + out if out else ''}; S1 {int((states == S1_SEARCH).sum())}, "
              f"S2 {int((states == S2_AVOID).sum())}")

    return trace

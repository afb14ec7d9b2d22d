"""How a formation is measured, from ground truth (DESIGN section 5). Robots never see this."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from agent.geometry import wrap_angle
from agent.wire import LEFT, RIGHT, S3_FORM


@dataclass(frozen=True)
class Tolerances:
    range_fraction: float = 0.15  # |e_l| <= 0.15 l_d
    phi_rad: float = math.radians(15.0)
    heading_rad: float = math.radians(15.0)


@dataclass(frozen=True)
class FormationSample:
    """One tick's verdict and errors over live followers."""

    ok: bool
    followers: int
    in_slot: int  # followers meeting every per-robot condition
    max_abs_el_frac: float  # max |e_l| / l_d (nan with no targets)
    max_abs_ephi_rad: float
    left: int
    right: int


def reachable_within(xy: np.ndarray, radius_m: float, start: int) -> np.ndarray:
    """Per robot: linked to start through a chain of robots each within radius_m of the next.

    At power-on these are the robots that can find the start's group by looking round; the others
    can meet it only by chance (the paper widens R for its large swarm to avoid exactly that)."""
    near = np.linalg.norm(xy[:, None, :] - xy[None, :, :], axis=2) <= radius_m
    linked = np.zeros(len(xy), bool)
    linked[start] = True
    frontier = linked.copy()
    while frontier.any():
        frontier = near[frontier].any(axis=0) & ~linked
        linked |= frontier
    return linked


def chains_reach_leader(targets: np.ndarray, alive: np.ndarray, leader: int) -> np.ndarray:
    """Per robot: does following targets from it reach the leader without a cycle or a dead link."""
    n = len(targets)
    ok = np.zeros(n, bool)
    known = np.zeros(n, bool)
    ok[leader] = known[leader] = True
    for start in range(n):
        path = []
        i = start
        while not known[i]:
            path.append(i)
            j = int(targets[i])
            if j < 0 or j >= n or not alive[j] or j in path:
                result = False
                break
            i = j
        else:
            result = bool(ok[i])
        for k in path:
            ok[k], known[k] = result, True
    return ok


def formation_errors(pose: np.ndarray, targets: np.ndarray, roles: np.ndarray, leader: int, l_d: float,
                     phi_d: float):
    """Per robot (e_l, e_phi, e_alpha) against its declared target; nan where it has none."""
    n = len(pose)
    e_l = np.full(n, np.nan)
    e_phi = np.full(n, np.nan)
    has = (targets >= 0) & (targets < n)
    idx = np.flatnonzero(has)
    j = targets[idx]
    dx, dy = pose[idx, 0] - pose[j, 0], pose[idx, 1] - pose[j, 1]
    e_l[idx] = np.hypot(dx, dy) - l_d
    phi = wrap_angle(np.arctan2(dy, dx) - pose[j, 2])
    want = np.where(roles[idx] == LEFT, phi_d, -phi_d)
    e_phi[idx] = wrap_angle(phi - want)
    e_alpha = wrap_angle(pose[:, 2] - pose[leader, 2])
    return e_l, e_phi, e_alpha


def _slot_conditions(pose, alive, states, roles, targets, leader: int, l_d: float, phi_d: float,
                     tol: Tolerances) -> tuple[np.ndarray, ...]:
    """(live followers' indices, then per robot: in its slot, its chain reaches the leader, e_l, e_phi)."""
    followers = alive.copy()
    followers[leader] = False
    e_l, e_phi, e_alpha = formation_errors(pose, targets, roles, leader, l_d, phi_d)
    chain = chains_reach_leader(targets, alive, leader)
    with np.errstate(invalid="ignore"):
        each = (
            (states == S3_FORM)
            & (np.abs(e_l) <= tol.range_fraction * l_d)
            & (np.abs(e_phi) <= tol.phi_rad)
            & (np.abs(e_alpha) <= tol.heading_rad)
            & chain
            & ((roles == LEFT) | (roles == RIGHT))
        )
    return np.flatnonzero(followers), each, chain, e_l, e_phi


def sample(pose, alive, states, roles, targets, leader: int, l_d: float, phi_d: float,
           tol: Tolerances = Tolerances()) -> FormationSample:
    f, each, _, e_l, e_phi = _slot_conditions(pose, alive, states, roles, targets, leader, l_d, phi_d, tol)
    el = np.abs(e_l[f]) / l_d
    ep = np.abs(e_phi[f])
    return FormationSample(
        ok=bool(alive[leader]) and len(f) > 0 and bool(each[f].all()),
        followers=len(f),
        in_slot=int(each[f].sum()),
        max_abs_el_frac=float(np.nanmax(el)) if np.isfinite(el).any() else math.nan,
        max_abs_ephi_rad=float(np.nanmax(ep)) if np.isfinite(ep).any() else math.nan,
        left=int(np.sum(roles[f] == LEFT)),
        right=int(np.sum(roles[f] == RIGHT)),
    )


# why a live follower is out of its slot, first that applies (a failed run's summary counts them)
OUT_OF_SLOT_REASONS = {
    "ahead_of_leader": "ahead of the leader",  # where the leader is in its blind zone
    "cut_off": "not linked to the leader",  # no target, or a chain of targets that does not reach it
    "shared_target": "sharing a target",  # two followers of one member: one slot for both
    "on_the_way": "on the way",  # linked, alone behind its target, not yet in its slot
}


def format_out_of_slot(counts: dict | None) -> str:
    """'4 ahead of the leader, 22 sharing a target' (reasons with none left out); '' for none or unknown."""
    return ", ".join(f"{counts[k]} {text}" for k, text in OUT_OF_SLOT_REASONS.items() if counts and counts.get(k))


def out_of_slot_reasons(pose, alive, states, roles, targets, leader: int, l_d: float, phi_d: float,
                        tol: Tolerances = Tolerances()) -> dict[str, int]:
    """How many live followers are out of slot, by reason (keys of OUT_OF_SLOT_REASONS)."""
    f, each, chain, _, _ = _slot_conditions(pose, alive, states, roles, targets, leader, l_d, phi_d, tol)
    out = f[~each[f]]
    lx, ly, lh = pose[leader]
    ahead = (pose[out, 0] - lx) * math.cos(lh) + (pose[out, 1] - ly) * math.sin(lh) > 0
    followed = targets[f][(targets[f] >= 0) & (targets[f] < len(pose))]
    shared = (targets[out] >= 0) & (np.bincount(followed, minlength=len(pose))[np.clip(targets[out], 0, None)] > 1)
    reasons = np.select([ahead, ~chain[out], shared], ["ahead_of_leader", "cut_off", "shared_target"], "on_the_way")
    return {k: int(np.sum(reasons == k)) for k in OUT_OF_SLOT_REASONS}


@dataclass
class FormationTracker:
    """Finds formed windows: the condition holds at every tick for hold_s from their start."""

    hold_s: float
    settle_time_s: float | None = None  # when the disturbances were over
    run_start_s: float | None = None  # start of the current unbroken run of ok ticks
    windows: list = field(default_factory=list)  # [start_s] of confirmed windows (one per unbroken run)
    _confirmed: bool = False

    def update(self, time_s: float, ok: bool, settled: bool) -> float | None:
        """Feed one tick; returns the start of a window confirmed on this tick that counts as final."""
        if settled and self.settle_time_s is None:
            self.settle_time_s = time_s
        if not ok:
            self.run_start_s, self._confirmed = None, False
            return None
        if self.run_start_s is None:
            self.run_start_s = time_s
        start = self.run_start_s
        if self.settle_time_s is not None:
            start = max(start, self.settle_time_s)  # a V that survives the disturbance re-forms at once
        if time_s - start >= self.hold_s - 1e-9:
            if not self._confirmed:
                self.windows.append(self.run_start_s)
                self._confirmed = True
            if self.settle_time_s is not None:
                return start
        return None

    @property
    def first_formed_s(self) -> float | None:
        return self.windows[0] if self.windows else None

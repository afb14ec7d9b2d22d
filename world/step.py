"""The world step, pure: sense every robot (Eq. 5, rangers, relay) and advance physics (Eq. 1)."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, replace

import numpy as np

from agent.geometry import wrap_angle
from agent.params import ControllerParams
from agent.wire import FLOAT_FIELDS, INT_FIELDS, Broadcast, BroadcastBatch, Observation
from world.physics import move
from world.scenario import ChannelFaults, Scenario, initial_poses
from world.sensing import rangers, relative_geometry, visibility
from world.shapes import ObstacleArrays


@dataclass(frozen=True)
class WorldConfig:
    """Everything fixed for one run."""

    n: int
    dt_s: float
    sensing_radius_m: float
    fov_rad: float
    body_radius_m: float
    obstacles: ObstacleArrays
    ranger_centers_rad: np.ndarray
    ranger_width_rad: float
    ranger_max_m: float
    dead_body_is_obstacle: bool
    params: ControllerParams
    channel: ChannelFaults = ChannelFaults()

    @staticmethod
    def from_scenario(s: Scenario) -> WorldConfig:
        p = s.params
        return WorldConfig(
            n=s.robots, dt_s=p.dt_s, sensing_radius_m=s.sensing_radius_m, fov_rad=p.fov_rad,
            body_radius_m=s.body_radius_m, obstacles=ObstacleArrays.build(s.all_obstacles),
            ranger_centers_rad=np.array(p.ranger_centers_rad), ranger_width_rad=p.ranger_width_rad,
            ranger_max_m=p.ranger_max_m, dead_body_is_obstacle=s.dead_body == "obstacle", params=p,
            channel=s.channel,
        )


@dataclass(frozen=True)
class WorldState:
    tick: int
    time_s: float
    pose: np.ndarray  # (N, 3) x_m, y_m, heading_rad in world frame
    alive: np.ndarray  # (N,) bool
    in_contact: np.ndarray  # (N,) bool: the last move was refused
    contacts: int  # contact episodes so far
    min_separation_m: float  # smallest centre-to-centre distance between live robots so far
    leader: int = 0


def channel_generator(seed: int) -> np.random.Generator:
    """The channel's own random stream (losses, noise): the same in-process and in the world process."""
    return np.random.default_rng([seed, 0xC4A77E1])


def initial_state(s: Scenario, seed: int) -> WorldState:
    pose = initial_poses(s, seed)
    n = len(pose)
    return WorldState(0, 0.0, pose, np.ones(n, bool), np.zeros(n, bool), 0, _min_separation(pose, np.ones(n, bool)))


def _min_separation(pose: np.ndarray, alive: np.ndarray) -> float:
    xy = pose[alive, :2]
    if len(xy) < 2:
        return float("inf")
    d = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])
    np.fill_diagonal(d, np.inf)
    return float(d.min())


class BroadcastTable:
    """The latest broadcast of every robot, as arrays indexed by robot id."""

    def __init__(self, n: int):
        # two blocks, a row per field: a robot's inbox is one fancy index of each (sense), not one per field
        self.ints = np.zeros((len(INT_FIELDS), n), np.int64)
        self.floats = np.zeros((len(FLOAT_FIELDS), n))
        self.batch = BroadcastBatch.from_blocks(self.ints, self.floats)  # row views of the blocks
        self.batch.sender_id[:] = np.arange(n)
        self.batch.target_id[:] = -1
        self.batch.leader_age_ticks[:] = -1
        self.batch.place[:] = -1
        self.batch.route_leg[:] = -1
        self.batch.route_m[:] = np.nan
        self.batch.leader_dx_m[:] = np.nan
        self.batch.leader_dy_m[:] = np.nan
        self.has = np.zeros(n, bool)
        self._history: deque = deque()

    def relayed(self, delay_ticks: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(int block, float block, has) of the broadcasts as the channel delivers them: delay_ticks old
        (keep() stores one per tick)."""
        if delay_ticks <= 0 or not self._history:
            return self.ints, self.floats, self.has
        return self._history[0]

    def keep(self, delay_ticks: int) -> None:
        """Store this tick's broadcasts for a delayed relay."""
        if delay_ticks > 0:
            self._history.append((self.ints.copy(), self.floats.copy(), self.has.copy()))
            while len(self._history) > delay_ticks + 1:  # D ticks later than the undelayed relay
                self._history.popleft()

    def put(self, b: Broadcast) -> None:
        self.put_all([b])

    def put_all(self, bcs: list[Broadcast]) -> None:
        """A tick's broadcasts, one column at a time (one robot's at a time, 12 fields each, was an eighth
        of a 201-robot tick in-process)."""
        if not bcs:
            return
        ids = [b.sender_id for b in bcs]
        for name, column in self.batch.__dict__.items():
            column[ids] = [getattr(b, name) for b in bcs]
        # a place is relayed as at most n - 1 (a rank counted from stale sightings could pass it), in-process and
        # over Zenoh alike: the world process's inbox counts such broadcasts (clipped_bcast) and keeps them
        np.minimum(self.batch.place, len(self.has) - 1, out=self.batch.place)
        self.has[ids] = True

    def forget(self, i: int) -> None:
        self.has[i] = False


def sense(state: WorldState, table: BroadcastTable, cfg: WorldConfig,
          rng: np.random.Generator | None = None) -> dict[int, Observation]:
    """Each live robot's sensor frame; rng draws the channel's losses and noise (cfg.channel)."""
    pose, alive = state.pose, state.alive
    dist, bearing = relative_geometry(pose)
    vis = visibility(dist, bearing, cfg.sensing_radius_m, cfg.fov_rad, alive)
    bodies = alive | cfg.dead_body_is_obstacle
    body_idx = np.flatnonzero(bodies)
    live = np.flatnonzero(alive)
    self_row = np.searchsorted(body_idx, live)
    rng_m = rangers(pose[live], pose[body_idx, :2], np.full(len(body_idx), cfg.body_radius_m), cfg.obstacles,
                    cfg.ranger_centers_rad, cfg.ranger_width_rad, cfg.ranger_max_m, self_row)
    ch = cfg.channel
    ints, floats, has = table.relayed(ch.broadcast_delay_ticks)
    heard = vis & has[None, :]
    sensed_dist, sensed_bearing, heading = dist, bearing, pose[:, 2]
    if ch.active and rng is not None:
        n = len(pose)
        if ch.broadcast_loss:
            heard &= rng.random((n, n)) >= ch.broadcast_loss
        if ch.range_noise_frac:
            sensed_dist = dist * (1.0 + rng.normal(0.0, ch.range_noise_frac, (n, n)))
        if ch.bearing_noise_deg:
            sensed_bearing = wrap_angle(bearing + rng.normal(0.0, np.radians(ch.bearing_noise_deg), (n, n)))
        if ch.heading_noise_deg:
            heading = wrap_angle(heading + rng.normal(0.0, np.radians(ch.heading_noise_deg), n))
        if ch.ranger_noise_m:
            rng_m = np.clip(rng_m + rng.normal(0.0, ch.ranger_noise_m, rng_m.shape), 0.0, cfg.ranger_max_m)
    out = {}
    everyone_heard = np.array_equal(heard, vis)  # the usual tick: no loss, everybody has broadcast
    for row, i in enumerate(live):
        seen = vis[i].nonzero()[0]
        heard_ids = seen if everyone_heard else heard[i].nonzero()[0]
        out[int(i)] = Observation(
            tick=state.tick,
            time_s=state.time_s,
            heading_rad=float(heading[i]),
            seen_id=seen,
            seen_range_m=np.maximum(sensed_dist[i, seen], 0.0),
            seen_bearing_rad=sensed_bearing[i, seen],
            inbox=BroadcastBatch.from_blocks(ints[:, heard_ids], floats[:, heard_ids]),
            rangers_m=rng_m[row],
        )
    return out


def advance(state: WorldState, v_mps: np.ndarray, omega_radps: np.ndarray, cfg: WorldConfig) -> WorldState:
    """Eq. (1) for all robots; dead ones do not move; refused moves are contacts."""
    v = np.where(state.alive, v_mps, 0.0)
    w = np.where(state.alive, omega_radps, 0.0)
    bodies = state.alive | cfg.dead_body_is_obstacle
    pose = state.pose.copy()
    moved, refused = move(state.pose[bodies], v[bodies], w[bodies], cfg.dt_s, cfg.body_radius_m, cfg.obstacles)
    pose[bodies] = moved
    contact = np.zeros(len(pose), bool)
    contact[np.flatnonzero(bodies)] = refused
    new_episodes = int(np.sum(contact & ~state.in_contact))
    return replace(
        state,
        tick=state.tick + 1,
        time_s=(state.tick + 1) * cfg.dt_s,
        pose=pose,
        in_contact=contact,
        contacts=state.contacts + new_episodes,
        min_separation_m=min(state.min_separation_m, _min_separation(pose, state.alive)),
    )

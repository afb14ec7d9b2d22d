"""Scenarios: strict TOML files parsed into frozen dataclasses.

Unknown keys and bad values are errors that name the file and the key. Angles are
radians in code; in files only under names ending ``_deg``.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from importlib import resources
from pathlib import Path

import numpy as np

from agent.params import ControllerParams, RouteLeg, check_params, safety_coefficient, variant_overrides
from world.shapes import Circle, Rect, walls_around

DEAD_BODY = ("obstacle", "removed")


@dataclass(frozen=True)
class ChannelFaults:
    """What the physical channel does to sensing and broadcasts; all seeded, all off by default."""

    broadcast_loss: float = 0.0  # fraction of relayed broadcasts dropped, per receiver and sender
    broadcast_delay_ticks: int = 0  # relayed broadcasts arrive this many ticks late
    range_noise_frac: float = 0.0  # Gaussian, relative to the range
    bearing_noise_deg: float = 0.0
    heading_noise_deg: float = 0.0  # compass
    ranger_noise_m: float = 0.0

    @property
    def active(self) -> bool:
        return any(getattr(self, f.name) for f in fields(self))


CHANNEL_KEYS = {f.name for f in fields(ChannelFaults)}


class ScenarioError(ValueError):
    """A scenario that cannot be run; the text names the file and key."""


@dataclass(frozen=True)
class Scenario:
    name: str
    source: str  # file it came from
    description: str
    robots: int
    sensing_radius_m: float
    time_limit_s: float
    settle_after_leader_m: float  # disturbances are over once the leader has travelled this far
    leader_x_m: float
    leader_y_m: float
    leader_heading_rad: float
    spawn_x_m: tuple[float, float]
    spawn_y_m: tuple[float, float]
    spawn_min_separation_m: float
    arena_x_m: tuple[float, float] | None
    arena_y_m: tuple[float, float] | None
    obstacles: tuple = ()
    body_radius_m: float = 0.3
    dead_body: str = "obstacle"
    formed_hold_s: float = 10.0
    params: ControllerParams = field(default_factory=ControllerParams)
    spawn_poses: tuple = ()  # hand-placed followers (x_m, y_m, heading_rad); the rest are random
    channel: ChannelFaults = field(default_factory=ChannelFaults)
    variant: str = "default"  # the named parameter overrides applied (with_variant)

    @property
    def all_obstacles(self) -> tuple:
        walls = walls_around(self.arena_x_m, self.arena_y_m) if self.arena_x_m else []
        return tuple(self.obstacles) + tuple(walls)

    def with_radius(self, radius_m: float) -> Scenario:
        if not radius_m > 0:
            raise ScenarioError(f"{self.source}: --radius must be > 0 (got {radius_m})")
        return replace(self, sensing_radius_m=float(radius_m))

    def with_variant(self, variant: str) -> Scenario:
        """The scenario with a named variant's parameter overrides (agent.params.VARIANTS) applied;
        variants joined by '+' apply together."""
        try:
            overrides = variant_overrides(variant)
        except ValueError as e:
            raise ScenarioError(f"--variant: {e}") from None
        return replace(self, params=replace(self.params, **overrides), variant=variant)

    def with_settings(self, settings: list[str]) -> Scenario:
        """Apply --set KEY=VALUE controller parameters, KEY as a file's [controller] section names it (checked
        as there; after the variant, so what is set wins). The variant's label gets them, sorted by key, so a
        run's summary and a sweep's results say what ran."""
        r = _Reader("--set")
        data = {}
        for item in settings:
            key, sep, text = item.partition("=")
            if not sep or not key or not text:
                raise ScenarioError(f"--set {item!r}: expected KEY=VALUE (the keys: vform scenarios --params)")
            if key in data:
                raise ScenarioError(f"--set {key}: given twice")
            data[key] = _setting(text)
        r.table(data, "controller", _CONTROLLER_KEYS)
        defaults = ControllerParams()
        for key, value in data.items():  # 80 and 80.0 are one setting of a float (and one label)
            if isinstance(getattr(defaults, _CONTROLLER_DEG.get(key, key)), float) and type(value) is int:
                data[key] = float(value)
        params = _checked(r, replace(self.params, **_controller_values(r, data)))
        label = " ".join(f"{k}={_setting_text(v)}" for k, v in sorted(data.items()))
        return replace(self, params=params, variant=f"{self.variant} {label}" if label else self.variant)

    def with_channel(self, settings: list[str]) -> Scenario:
        """Apply --channel KEY=VALUE overrides (checked like the file's [channel] section)."""
        data = {}
        for item in settings:
            key, sep, value = item.partition("=")
            if not sep:
                raise ScenarioError(f"--channel {item!r}: expected KEY=VALUE")
            try:
                data[key] = int(value) if key == "broadcast_delay_ticks" else float(value)
            except ValueError:
                raise ScenarioError(f"--channel {item!r}: {value!r} is not a number") from None
        merged = {f.name: getattr(self.channel, f.name) for f in fields(ChannelFaults)} | data
        return replace(self, channel=_channel(_Reader("--channel"), merged))


_SECTIONS = {"scenario", "leader", "spawn", "arena", "obstacles", "controller", "channel"}
_SCENARIO_KEYS = {"name", "description", "robots", "sensing_radius_m", "time_limit_s", "settle_after_leader_m",
                  "body_radius_m", "dead_body", "formed_hold_s"}
_LEADER_KEYS = {"x_m", "y_m", "heading_deg", "speed_mps", "route"}
_LEG_KEYS = {"after_m", "heading_deg", "turn_rate_radps"}
_SPAWN_KEYS = {"x_m", "y_m", "min_separation_m", "poses"}
_ARENA_KEYS = {"x_m", "y_m"}
_CIRCLE_KEYS = {"kind", "x_m", "y_m", "radius_m"}
_RECT_KEYS = {"kind", "x_m", "y_m"}
# controller keys in files: the dataclass fields, with angles in degrees
_CONTROLLER_DEG = {"v_angle_deg": "v_angle_rad", "fov_deg": "fov_rad", "ranger_width_deg": "ranger_width_rad"}
# durations where inf means "for good" (TOML writes it inf)
_CONTROLLER_MAY_BE_INF = {"catchup_give_up_s", "catchup_predict_s"}
_CONTROLLER_PLAIN = {f.name for f in fields(ControllerParams)} - set(_CONTROLLER_DEG.values()) - {
    "route", "route_heading_rad", "leader_speed_mps"}
_CONTROLLER_KEYS = _CONTROLLER_PLAIN | set(_CONTROLLER_DEG)


class _Reader:
    def __init__(self, source: str):
        self.source = source

    def fail(self, key: str, msg: str):
        raise ScenarioError(f"{self.source}: {key}: {msg}")

    def table(self, data, key: str, allowed: set[str], required: set[str] = frozenset()) -> dict:
        if not isinstance(data, dict):
            self.fail(key, "must be a table")
        for k in data:
            if k not in allowed:
                self.fail(f"{key}.{k}" if key else k, f"unknown key (allowed: {', '.join(sorted(allowed))})")
        for k in required:
            if k not in data:
                self.fail(f"{key}.{k}", "missing")
        return data

    def tables(self, data: dict, key: str, where: str) -> list:
        """An optional array of tables ([[where]])."""
        items = data.get(key, [])
        if not isinstance(items, list):
            self.fail(where, f"must be an array of tables ([[{where}]])")
        return items

    def num(self, data: dict, key: str, where: str, default=None, *, positive=False, integer=False):
        if key not in data:
            if default is None:
                self.fail(f"{where}.{key}", "missing")
            return default
        v = data[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or (integer and not isinstance(v, int)):
            self.fail(f"{where}.{key}", f"must be {'an integer' if integer else 'a number'}, got {v!r}")
        if not math.isfinite(v):
            self.fail(f"{where}.{key}", "must be finite")
        if positive and not v > 0:
            self.fail(f"{where}.{key}", f"must be > 0, got {v!r}")
        return v

    def span(self, data: dict, key: str, where: str, default=None) -> tuple[float, float] | None:
        if key not in data:
            if default is None:
                self.fail(f"{where}.{key}", "missing")
            return default
        v = data[key]
        if (not isinstance(v, list) or len(v) != 2
                or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v) or not v[0] < v[1]):
            self.fail(f"{where}.{key}", f"must be [low, high] with low < high, got {v!r}")
        return float(v[0]), float(v[1])


def _channel(r: _Reader, data: dict) -> ChannelFaults:
    r.table(data, "channel", CHANNEL_KEYS)
    vals = {}
    for k in CHANNEL_KEYS:
        default = getattr(ChannelFaults(), k)
        v = r.num(data, k, "channel", default, integer=k == "broadcast_delay_ticks")
        if v < 0 or (k == "broadcast_loss" and v > 1):
            r.fail(f"channel.{k}", f"must be {'in [0, 1]' if k == 'broadcast_loss' else '>= 0'}, got {v!r}")
        vals[k] = v
    return ChannelFaults(**vals)


def _controller_values(r: _Reader, ctl: dict) -> dict:
    """The ControllerParams fields a [controller] table sets, each checked against its field's type (angles
    given in degrees, kept in radians)."""
    overrides = {}
    defaults = ControllerParams()
    for k, v in ctl.items():
        name = _CONTROLLER_DEG.get(k, k)
        cur = getattr(defaults, name)
        if isinstance(cur, str):
            if not isinstance(v, str):
                r.fail(f"controller.{k}", f"must be a string, got {v!r}")
            overrides[name] = v
        elif isinstance(cur, bool):
            if not isinstance(v, bool):
                r.fail(f"controller.{k}", f"must be true or false, got {v!r}")
            overrides[name] = v
        elif k in _CONTROLLER_MAY_BE_INF and v == math.inf:
            overrides[name] = v
        else:
            num = r.num(ctl, k, "controller", integer=isinstance(cur, int))
            overrides[name] = math.radians(num) if k in _CONTROLLER_DEG else num
    return overrides


def _checked(r: _Reader, params: ControllerParams) -> ControllerParams:
    problems = check_params(params)
    if problems:
        r.fail("controller", "; ".join(problems))
    return params


def _setting(text: str):
    """A --set value as TOML reads it (80, 0.5, inf, true, "rank"), else the bare word as a string (rank)."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _setting_text(value) -> str:
    return ("true" if value else "false") if isinstance(value, bool) else str(value)


def parse_scenario(text: str, source: str) -> Scenario:
    r = _Reader(source)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML: {exc}") from None
    r.table(data, "", _SECTIONS, {"scenario", "leader", "spawn"})
    sc = r.table(data["scenario"], "scenario", _SCENARIO_KEYS, {"name", "robots"})
    ld = r.table(data["leader"], "leader", _LEADER_KEYS)
    sp = r.table(data["spawn"], "spawn", _SPAWN_KEYS, {"x_m", "y_m"})
    ar = r.table(data.get("arena", {}), "arena", _ARENA_KEYS)
    ctl = r.table(data.get("controller", {}), "controller", _CONTROLLER_KEYS)

    robots = r.num(sc, "robots", "scenario", integer=True)
    if robots < 2:
        r.fail("scenario.robots", f"need a leader and at least one follower, got {robots}")
    if not isinstance(sc["name"], str) or not sc["name"]:
        r.fail("scenario.name", "must be a non-empty string")
    dead = sc.get("dead_body", "obstacle")
    if dead not in DEAD_BODY:
        r.fail("scenario.dead_body", f"must be one of {DEAD_BODY}, got {dead!r}")

    route = []
    for i, leg in enumerate(r.tables(ld, "route", "leader.route")):
        where = f"leader.route[{i}]"
        r.table(leg, where, _LEG_KEYS, _LEG_KEYS)
        route.append(RouteLeg(
            after_m=float(r.num(leg, "after_m", where)),
            heading_rad=math.radians(r.num(leg, "heading_deg", where)),
            turn_rate_radps=float(r.num(leg, "turn_rate_radps", where, positive=True)),
        ))

    poses = []
    for i, pz in enumerate(sp.get("poses", [])):
        if (not isinstance(pz, list) or len(pz) != 3
                or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in pz)):
            r.fail(f"spawn.poses[{i}]", f"must be [x_m, y_m, heading_deg], got {pz!r}")
        poses.append((float(pz[0]), float(pz[1]), math.radians(pz[2])))
    if len(poses) > robots - 1:
        r.fail("spawn.poses", f"{len(poses)} poses for {robots - 1} followers")

    heading = math.radians(r.num(ld, "heading_deg", "leader", 90.0))
    params = _checked(r, replace(ControllerParams(), **_controller_values(r, ctl), route=tuple(route),
                                 route_heading_rad=heading,
                                 leader_speed_mps=float(r.num(ld, "speed_mps", "leader", 1.0, positive=True))))

    obstacles = []
    for i, o in enumerate(r.tables(data, "obstacles", "obstacles")):
        where = f"obstacles[{i}]"
        kind = o.get("kind") if isinstance(o, dict) else None
        if kind == "circle":
            r.table(o, where, _CIRCLE_KEYS, _CIRCLE_KEYS)
            obstacles.append(Circle(float(r.num(o, "x_m", where)), float(r.num(o, "y_m", where)),
                                    float(r.num(o, "radius_m", where, positive=True))))
        elif kind == "rect":
            r.table(o, where, _RECT_KEYS, _RECT_KEYS)
            (x0, x1), (y0, y1) = r.span(o, "x_m", where), r.span(o, "y_m", where)
            obstacles.append(Rect(x0, x1, y0, y1))
        else:
            r.fail(f"{where}.kind", f"must be 'circle' or 'rect', got {kind!r}")

    scen = Scenario(
        name=sc["name"],
        source=source,
        description=str(sc.get("description", "")),
        robots=robots,
        sensing_radius_m=float(r.num(sc, "sensing_radius_m", "scenario", 30.0, positive=True)),
        time_limit_s=float(r.num(sc, "time_limit_s", "scenario", 600.0, positive=True)),
        settle_after_leader_m=float(r.num(sc, "settle_after_leader_m", "scenario", 0.0)),
        leader_x_m=float(r.num(ld, "x_m", "leader", 0.0)),
        leader_y_m=float(r.num(ld, "y_m", "leader", 0.0)),
        leader_heading_rad=heading,
        spawn_x_m=r.span(sp, "x_m", "spawn"),
        spawn_y_m=r.span(sp, "y_m", "spawn"),
        spawn_min_separation_m=float(r.num(sp, "min_separation_m", "spawn", 2.0, positive=True)),
        arena_x_m=r.span(ar, "x_m", "arena") if ar else None,
        arena_y_m=r.span(ar, "y_m", "arena") if ar else None,
        obstacles=tuple(obstacles),
        body_radius_m=float(r.num(sc, "body_radius_m", "scenario", 0.3, positive=True)),
        dead_body=dead,
        formed_hold_s=float(r.num(sc, "formed_hold_s", "scenario", 10.0, positive=True)),
        params=params,
        spawn_poses=tuple(poses),
        channel=_channel(r, data.get("channel", {})),
    )
    return scen


def controller_toml(p: ControllerParams = ControllerParams()) -> str:
    """A [controller] section setting every parameter a scenario file may set, to p's values (angles in
    degrees): what `vform scenarios --params` prints, ready to paste into a file and edit."""
    files = {v: k for k, v in _CONTROLLER_DEG.items()}
    lines = ["[controller]"]
    for f in fields(ControllerParams):
        key = files.get(f.name, f.name)
        if key not in _CONTROLLER_PLAIN and key not in _CONTROLLER_DEG:
            continue
        v = getattr(p, f.name)
        if isinstance(v, bool):
            text = "true" if v else "false"
        elif isinstance(v, str):
            text = f'"{v}"'
        elif f.name in files:
            text = repr(round(math.degrees(v), 9))
        else:
            text = "inf" if v == math.inf else repr(v)
        lines.append(f"{key} = {text}")
    return "\n".join(lines) + "\n"


def builtin_names() -> list[str]:
    return sorted(p.name[:-5] for p in resources.files("world.scenarios").iterdir() if p.name.endswith(".toml"))


def builtin_text(name: str, otherwise: str = "") -> str:
    """The TOML of a built-in scenario; an unknown name is an error listing them (and what else to give)."""
    if name not in builtin_names():
        raise ScenarioError(f"unknown scenario {name!r}: built-in ones are {', '.join(builtin_names())}"
                            + (f", {otherwise}" if otherwise else ""))
    return (resources.files("world.scenarios") / f"{name}.toml").read_text()


def scenario_file(name_or_path: str) -> Path | None:
    """The file load_scenario reads for name_or_path; None for a built-in name."""
    path = Path(name_or_path)
    return path if path.suffix == ".toml" or path.exists() else None


def load_scenario(name_or_path: str) -> Scenario:
    """A built-in scenario by name, or a TOML file by path."""
    path = scenario_file(name_or_path)
    if path is not None:
        try:
            text = path.read_text()
        except OSError as exc:
            raise ScenarioError(f"{name_or_path}: cannot read scenario file ({exc.strerror})") from None
        return parse_scenario(text, str(path))
    return parse_scenario(builtin_text(name_or_path, "or give a path to a .toml file"), f"{name_or_path}.toml")


def initial_poses(s: Scenario, seed: int) -> np.ndarray:
    """(N, 3) start poses: the leader where the file says, the others uniform with random headings,
    never overlapping each other or an obstacle (rejection sampling, seeded)."""
    from world.shapes import ObstacleArrays, distance_to_circles, distance_to_rects

    rng = np.random.default_rng(seed)
    obs = ObstacleArrays.build(s.all_obstacles)
    pose = np.zeros((s.robots, 3))
    pose[0] = (s.leader_x_m, s.leader_y_m, s.leader_heading_rad)
    for i, pz in enumerate(s.spawn_poses):
        pose[1 + i] = pz
    placed = 1 + len(s.spawn_poses)
    tries = 0
    while placed < s.robots:
        tries += 1
        if tries > 200_000:
            raise ScenarioError(f"{s.source}: spawn: cannot place {s.robots} robots {s.spawn_min_separation_m} m "
                                "apart in the spawn area")
        xy = np.array([rng.uniform(*s.spawn_x_m), rng.uniform(*s.spawn_y_m)])
        if np.min(np.hypot(*(pose[:placed, :2] - xy).T)) < s.spawn_min_separation_m:
            continue
        clear = 2 * s.body_radius_m
        if (distance_to_circles(xy[None], obs.circles) < clear).any() or (
                distance_to_rects(xy[None], obs.rects) < clear).any():
            continue
        pose[placed] = (xy[0], xy[1], rng.uniform(-math.pi, math.pi))
        placed += 1
    return pose


def describe(s: Scenario) -> str:
    return (f"{s.name}: {s.robots} robots, R = {s.sensing_radius_m:g} m, limit {s.time_limit_s:g} s, "
            f"K_s = {safety_coefficient(s.params):.2f}. {s.description}")

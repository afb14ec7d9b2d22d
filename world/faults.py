"""Fault specifications shared by the launcher (real signals) and the in-process engine."""

from __future__ import annotations

import bisect
import json
import math
from dataclasses import asdict, dataclass

from world.scenario import ScenarioError
from world.step import BroadcastTable, WorldState

AT_FORMATION = math.inf  # "@formed": fires at the first formation instead of a time


@dataclass(frozen=True)
class Fault:
    kind: str  # kill, stop, cont, respawn, kill_random
    time_s: float  # simulated time, or AT_FORMATION
    robot: int = -1  # -1: chosen at random (kill_random)
    count: int = 1
    hold_s: float = 0.0  # a stop with hold_s > 0 is let go (cont) that long after it fires: a hang

    def follow_up(self, fired_at_s: float) -> Fault | None:
        """The cont that ends a hang, hold_s after the stop fired (at fired_at_s: a stop 'at formed' has no time
        of its own); None for any other fault."""
        if self.kind == "stop" and self.hold_s > 0:
            return Fault("cont", fired_at_s + self.hold_s, self.robot)
        return None

    def due(self, time_s: float, formed: bool) -> bool:
        return formed if self.time_s == AT_FORMATION else time_s >= self.time_s

    def victims(self, live: list[int], rng) -> list[int]:
        """kill_random: the followers it hits, drawn from live (one draw, shared by the launcher and the
        in-process engine so that both kill the same robots for a seed)."""
        return sorted(rng.sample(live, min(self.count, len(live))))


def _when(text: str) -> float:
    """The T of a fault: seconds (finite, not negative: 'nan' never fired, 'inf' fired at the formation) or
    'formed'; ValueError for anything else."""
    if text == "formed":
        return AT_FORMATION
    t = float(text)
    if not (math.isfinite(t) and t >= 0):
        raise ValueError(text)
    return t


def _split(spec: str, opt: str) -> tuple[int, float]:
    a, sep, b = spec.partition("@")
    try:
        if not sep:
            raise ValueError
        n = int(a)
        if n < 0:
            raise ValueError
        return n, _when(b)
    except ValueError:
        raise ScenarioError(f"{opt} {spec!r}: expected N@SECONDS or N@formed, e.g. 3@120") from None


def _hang(spec: str) -> Fault:
    when, sep, hold = str(spec).partition(":")
    try:
        t, hold_s = _when(when), float(hold)
        if not sep or not hold_s > 0 or not math.isfinite(hold_s):
            raise ValueError
    except ValueError:
        raise ScenarioError(f"--hang-leader {spec!r}: expected T:SECONDS (T in seconds or 'formed'), e.g. "
                            "formed:30: the leader hung at T and let go SECONDS later") from None
    return Fault("stop", t, 0, hold_s=hold_s)


def parse_faults(kill=(), kill_random=(), kill_leader=None, stop=(), respawn=(), cont=(),
                 hang_leader=None) -> list[Fault]:
    """--kill ID@T, --kill-random K@T, --kill-leader T, --stop ID@T, --cont ID@T, --respawn ID@T (T may be
    'formed'), --hang-leader T:S (the leader stopped at T and continued S seconds after). A --cont must follow
    a --stop of its robot with no other fault of it between: only a hung robot can go on."""
    faults = [Fault("kill", t, n) for n, t in (_split(s, "--kill") for s in kill)]
    faults += [Fault("stop", t, n) for n, t in (_split(s, "--stop") for s in stop)]
    faults += [Fault("cont", t, n) for n, t in (_split(s, "--cont") for s in cont)]
    faults += [Fault("respawn", t, n) for n, t in (_split(s, "--respawn") for s in respawn)]
    faults += [Fault("kill_random", t, -1, k) for k, t in (_split(s, "--kill-random") for s in kill_random)]
    if kill_leader is not None:
        try:
            faults.append(Fault("kill", _when(str(kill_leader)), 0))
        except ValueError:
            raise ScenarioError(f"--kill-leader {str(kill_leader)!r}: expected SECONDS or 'formed'") from None
    if hang_leader is not None:
        if any(f.robot == 0 for f in faults):
            raise ScenarioError(f"--hang-leader {hang_leader}: the leader (robot 0) can have no other fault with it")
        faults.append(_hang(hang_leader))
    faults.sort(key=lambda f: f.time_s)
    for f in faults:
        if f.kind == "cont":
            before = [g for g in faults if g.robot == f.robot and g.time_s < f.time_s]
            if not before or before[-1].kind != "stop":
                when = "formed" if f.time_s == AT_FORMATION else f"{f.time_s:g}"
                raise ScenarioError(f"--cont {f.robot}@{when}: robot {f.robot} is not stopped then (a --cont goes "
                                    f"on from an earlier --stop {f.robot}@T, with no other fault of it between)")
    return faults


def due_faults(pending: list[Fault], time_s: float, formed: bool, alive, pick) -> list[tuple[str, list[int]]]:
    """Take the faults due now off pending (sorted by time); (kind, robots) for each, a kill_random's
    victims drawn from the live followers with pick (one draw per fault, so the engine and the world
    hit the same robots for a seed)."""
    out = []
    while (f := take_due(pending, time_s, formed)) is not None:
        if f.kind == "kill_random":
            out.append(("kill", f.victims([i for i in range(1, len(alive)) if alive[i]], pick)))
        else:
            out.append((f.kind, [f.robot]))
    return out


def take_due(pending: list[Fault], time_s: float, formed: bool) -> Fault | None:
    """Take the first fault due now off pending (sorted by time), scheduling what follows it (a hang's cont).
    Not only the head: a fault 'at formed' sorts after every timed one and is due before those still to come."""
    for k, f in enumerate(pending):
        if f.due(time_s, formed):
            del pending[k]
            follow = f.follow_up(time_s)
            if follow is not None:
                bisect.insort_right(pending, follow, key=lambda g: g.time_s)  # after those due at its time
            return f
    return None


def apply_fault(kind: str, robot: int, state: WorldState, table: BroadcastTable, monitor) -> bool:
    """The fault as the world's state sees it, from this tick: a killed or stopped robot is dead (its body
    stays, per the scenario), a respawned or continued one alive. True if the robot died."""
    if kind in ("respawn", "cont"):
        state.alive[robot] = True
        monitor.event(state.time_s, "rejoined", f"robot {robot} rejoined ({kind})")
    elif state.alive[robot]:
        state.alive[robot] = False
        table.forget(robot)
        monitor.event(state.time_s, "died", f"robot {robot} died ({kind})")
        return True
    return False


def faults_to_json(faults) -> str:
    return json.dumps([asdict(f) for f in faults])  # AT_FORMATION goes as Infinity, which json reads back


def faults_from_json(text: str) -> list[Fault]:
    """The launcher's schedule as handed to the world (--faults); raises ScenarioError naming what is wrong."""
    try:
        return sorted((Fault(str(d["kind"]), float(d["time_s"]), int(d["robot"]), int(d["count"]),
                             float(d.get("hold_s", 0.0))) for d in json.loads(text)), key=lambda f: f.time_s)
    except (ValueError, KeyError, TypeError) as exc:
        raise ScenarioError(f"--faults: not a fault schedule ({exc})") from None

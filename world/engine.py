"""The in-process engine: the world step and the same controller, no transport."""

from __future__ import annotations

import random
import time
from collections.abc import Callable

import numpy as np

from agent.controller import decide, initial_memory
from world.faults import Fault
from world.monitor import RunMonitor
from world.scenario import Scenario
from world.step import BroadcastTable, WorldConfig, advance, channel_generator, initial_state, sense


def run_inproc(
    scenario: Scenario,
    seed: int,
    duration_s: float | None = None,
    progress: Callable[[RunMonitor, object], None] | None = None,
    on_tick: Callable | None = None,
    faults: tuple[Fault, ...] = (),
) -> tuple[dict, RunMonitor]:
    """Run a scenario to its end (final formation or time limit, or duration_s); returns (summary, monitor).

    faults are applied as the world process would see them: a killed or stopped robot is
    dead from that tick (its body stays, per the scenario), a respawned one starts afresh.
    """
    cfg = WorldConfig.from_scenario(scenario)
    p = scenario.params
    state = initial_state(scenario, seed)
    table = BroadcastTable(cfg.n)
    memory = {i: initial_memory(i, i == state.leader, seed) for i in range(cfg.n)}
    monitor = RunMonitor(scenario, seed, run_past_formation=bool(faults))
    channel_rng = channel_generator(seed)
    pending = sorted(faults, key=lambda f: f.time_s)
    pick = random.Random(seed)  # as the launcher's: the same --kill-random victims
    fired = []
    v = np.zeros(cfg.n)
    w = np.zeros(cfg.n)
    steps = 0
    t0 = time.perf_counter()
    while True:
        formed = monitor.tracker.first_formed_s is not None
        while pending and pending[0].due(state.time_s, formed):
            f = pending.pop(0)
            victims = [f.robot]
            if f.kind == "kill_random":
                live = [i for i in range(1, cfg.n) if state.alive[i]]
                victims = f.victims(live, pick)
            for i in victims:
                if f.kind == "respawn":
                    state.alive[i] = True
                    memory[i] = initial_memory(i, False, seed)
                    monitor.event(state.time_s, "rejoined", f"robot {i} rejoined")
                elif state.alive[i]:
                    state.alive[i] = False
                    table.forget(i)
                    monitor.event(state.time_s, "died", f"robot {i} died ({f.kind})")
                fired.append({"kind": "kill" if f.kind == "kill_random" else f.kind, "robot": i,
                              "time_s": round(state.time_s, 3)})
        frames = sense(state, table, cfg, channel_rng)
        v[:] = 0.0
        w[:] = 0.0
        for i, obs in frames.items():
            cmd, bc, memory[i] = decide(obs, memory[i], p)
            v[i], w[i] = cmd.v_mps, cmd.omega_radps
            table.put(bc)
        table.keep(cfg.channel.broadcast_delay_ticks)
        steps += len(frames)
        done = monitor.observe(state, table)
        if on_tick is not None:
            on_tick(state, table, v, w, monitor)
        if progress is not None and state.tick % 50 == 0:
            progress(monitor, state)
        if done or (duration_s is not None and state.time_s >= duration_s - 1e-9):
            break
        state = advance(state, v, w, cfg)
    summary = monitor.summary(state, table, "inproc", time.perf_counter() - t0, steps)
    if faults:
        summary["faults"] = fired
    return summary, monitor

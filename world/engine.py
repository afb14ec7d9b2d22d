"""The in-process engine: the world step and the same controller, no transport."""

from __future__ import annotations

import random
import time
from collections.abc import Callable

import numpy as np

from agent.controller import decide, initial_memory
from world.faults import Fault, apply_fault, due_faults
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
    stop: Callable[[], bool] | None = None,
) -> tuple[dict, RunMonitor]:
    """Run a scenario to its end (final formation or time limit, or duration_s, or a tick at which stop()
    says so: then the summary so far has interrupted true); returns (summary, monitor).

    faults are applied as the world process would see them: a killed or stopped robot is
    dead from that tick (its body stays, per the scenario), a respawned one starts afresh, and a continued
    (stopped) one goes on with the memory it had.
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
    interrupted = False
    t0 = time.perf_counter()
    while True:
        formed = monitor.tracker.first_formed_s is not None
        for kind, victims in due_faults(pending, state.time_s, formed, state.alive, pick):
            for i in victims:
                apply_fault(kind, i, state, table, monitor)
                if kind == "respawn":
                    memory[i] = initial_memory(i, False, seed)
                fired.append({"kind": kind, "robot": i, "time_s": round(state.time_s, 3)})
        frames = sense(state, table, cfg, channel_rng)
        v[:] = 0.0
        w[:] = 0.0
        said = []
        for i, obs in frames.items():  # each robot decides on its frame: the order does not matter
            cmd, bc, memory[i] = decide(obs, memory[i], p)
            v[i], w[i] = cmd.v_mps, cmd.omega_radps
            said.append(bc)
        table.put_all(said)
        table.keep(cfg.channel.broadcast_delay_ticks)
        steps += len(frames)
        done = monitor.observe(state, table)
        if on_tick is not None:
            on_tick(state, table, v, w, monitor)
        if progress is not None and state.tick % 50 == 0:
            progress(monitor, state)
        interrupted = stop is not None and stop()
        if done or interrupted or (duration_s is not None and state.time_s >= duration_s - 1e-9):
            break
        state = advance(state, v, w, cfg)
    summary = monitor.summary(state, table, "inproc", time.perf_counter() - t0, steps)
    summary["interrupted"] = interrupted
    if faults:
        summary["faults"] = fired
    return summary, monitor

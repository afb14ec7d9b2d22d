"""vform sim's outputs from the in-process engine: each tick's world/state message, made once, for every sink."""

from __future__ import annotations

import json
from collections.abc import Callable

from viz.rerun_log import RunLog
from world.process import scenario_reply, state_dict


class StateFeed:
    """The engine's on_tick hook: each tick's world/state message (with the events new since the last), as the world
    process publishes it, handed to every sink (a recording, a CSV, snapshot frames) without being made again."""

    def __init__(self, sinks: list[Callable[[dict], None]]):
        self.sinks = sinks
        self.seen = 0

    def on_tick(self, state, table, v, w, monitor) -> None:
        new = monitor.events[self.seen:]
        self.seen = len(monitor.events)
        msg = state_dict(state, table, v, w, monitor, [list(e) for e in new])
        for sink in self.sinks:
            sink(msg)


def inproc_recording(scenario, seed: int, path: str | None, live: str | None = None,
                     provenance: dict | None = None) -> RunLog:
    """vform sim --record and --live: the logger process's recording layout, its scenario logged; feed it each
    tick's message."""
    log = RunLog("vformation", f"inproc-{scenario.name}-{seed}", path, live, who="vform")
    log.static(json.loads(scenario_reply(scenario, seed, "inproc", provenance=provenance)))
    return log

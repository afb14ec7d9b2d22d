"""vform sim --record: the same recording layout, written from the in-process engine."""

from __future__ import annotations

import json

from viz.rerun_log import RunLog
from world.process import scenario_reply, state_dict


class InprocRecorder:
    def __init__(self, scenario, seed: int, path: str):
        self.log = RunLog("vformation", f"inproc-{scenario.name}-{seed}", path)
        self.log.static(json.loads(scenario_reply(scenario, seed, "inproc")))
        self.seen = 0

    def on_tick(self, state, table, v, w, monitor) -> None:
        new = monitor.events[self.seen:]
        self.seen = len(monitor.events)
        self.log.tick(state_dict(state, table, v, w, monitor, [list(e) for e in new]))

    def close(self) -> None:
        self.log.close()

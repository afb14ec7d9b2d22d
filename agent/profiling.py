"""Opt-in CPU profile of a process's main thread (VFORM_PROFILE_DIR), for finding where a swarm's time goes."""

from __future__ import annotations

import os
import time
from collections.abc import Callable


def profiled(main: Callable[[], int], name: str) -> int:
    """main(); with VFORM_PROFILE_DIR set, under cProfile timed by this thread's CPU clock (not wall time:
    with hundreds of processes on a few cores, wall time mostly measures waiting for a core), dumped to
    $VFORM_PROFILE_DIR/<name>.prof. Read them together with pstats.Stats(*files)."""
    profile = CallbackProfile(name)
    try:
        return profile.wrap(main)()
    finally:
        profile.close()


class CallbackProfile:
    """With VFORM_PROFILE_DIR set, a profile of a callback's calls in whatever thread runs them (a robot answers its
    frames in Zenoh's thread, which the main thread's profile does not see), dumped to <name>.prof by close(), its
    folder made if need be (without it each process of a run lost its profile)."""

    def __init__(self, name: str):
        out = os.environ.get("VFORM_PROFILE_DIR")
        self.path = os.path.join(out, f"{name}.prof") if out else None
        self.prof = None
        if self.path:
            import cProfile

            self.prof = cProfile.Profile(time.thread_time)

    def wrap(self, fn: Callable) -> Callable:
        if self.prof is None:
            return fn
        return lambda *args: self.prof.runcall(fn, *args)

    def close(self) -> None:
        if self.prof is not None:
            os.makedirs(os.path.dirname(self.path) or ".", exist_ok=True)
            self.prof.dump_stats(self.path)

"""A robot's word on its own host that it leads: a file that is there while its broadcasts say so. The world's
status file names the leader on the world's host; on a host where only `vform robots` runs, vform kill leader and
vform ps read these (each robot of a vform robots is given one in the group's folder)."""

from __future__ import annotations

from pathlib import Path

NAME = "robot-{id}.leads"  # in a vform robots' folder


class LeadsFile:
    """Touched when the robot's role becomes the leader's, removed when it stops being so or the robot ends. A robot
    killed while leading leaves it: readers also ask whether its process still runs. A file that cannot be written
    is said once (say) and the robot goes on: it steers whether or not the file is there."""

    def __init__(self, path: str | None, say):
        self.path, self.say = (Path(path) if path else None), say
        self.leads = False
        self.failed = False
        if self.path is not None:
            self._do(self.path.unlink, missing_ok=True)  # a robot before this one, with the same file, led

    def set(self, leads: bool) -> None:
        if self.path is None or leads == self.leads:
            return
        self.leads = leads
        if leads:
            self._do(self.path.touch)
        else:
            self._do(self.path.unlink, missing_ok=True)

    def _do(self, act, **kw) -> None:
        try:
            act(**kw)
        except OSError as exc:
            if not self.failed:
                self.failed = True
                self.say(f"cannot write {self.path} (which says this robot leads, for vform kill leader on its "
                         f"host): {exc.strerror}; going on without it")

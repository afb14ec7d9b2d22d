"""Trajectories as CSV, one row per robot per tick, for analysis outside vformation (pandas, MATLAB, R).

A row holds the robot's pose at the tick, the command it decided on that tick's frame (driven over the next T), and
the role, FSM state and target it broadcast. Written from world/state messages (vform sim --csv, and the world
process for vform run --csv: exact) or from a recording (vform report --csv: float32, as the recording keeps it)."""

from __future__ import annotations

import csv
import io
import math

import numpy as np

from agent.wire import ROLE_NAMES, STATE_NAMES
from world.files import naming

COLUMNS = ("tick", "time_s", "id", "alive", "x_m", "y_m", "heading_rad", "v_mps", "omega_radps", "role", "state",
           "target")


class TrajectoryCsv:
    """Streams rows as ticks come, so that a run cut short by Ctrl-C keeps the ticks it had."""

    def __init__(self, path: str, float32: bool = False):
        """float32: the numbers are a recording's float32 values, written as float32's shortest form (0.2, not
        0.20000000298023224)."""
        self.path = path
        self._num = _num32 if float32 else _num
        self._file = open(path, "w", newline="")  # noqa: SIM115 (closed by close(), after the run)
        self._text = io.StringIO()  # a tick's rows, written to the file in one piece
        self._out = csv.writer(self._text)
        self._complete = 0  # the file's length up to its last whole tick (its text is ASCII: a byte a character)
        # a write that failed (a full disk): no more are tried, and close() raises it, naming the file; raised at
        # once, it ended the run and its summary was lost
        self.error: OSError | None = None
        self._write((COLUMNS,))
        self.rows = 0
        self.last_tick: int | None = None

    def _write(self, rows) -> None:
        self._text.seek(0)
        self._text.truncate()
        self._out.writerows(rows)
        text = self._text.getvalue()
        if self.error is None:
            try:
                self._file.write(text)
                self._complete += len(text)
            except OSError as exc:
                self.error = naming(exc, self.path)

    def tick(self, msg: dict) -> None:
        """One world/state message (world.process.state_dict): a row for each robot, dead ones included."""
        k, t, pose, n = int(msg["tick"]), round(float(msg["time_s"]), 6), msg["pose"], len(msg["alive"])
        unknown = [None] * n  # speeds and states an older recording does not hold: written empty
        num = self._num
        rows = [(k, t, i, int(bool(alive)), num(pose[3 * i]), num(pose[3 * i + 1]), num(pose[3 * i + 2]), num(v),
                 num(w), ROLE_NAMES.get(int(role), "none"),
                 "" if state is None else STATE_NAMES.get(int(state), "none"), int(target))
                for i, (alive, v, w, role, state, target) in enumerate(zip(
                    msg["alive"], msg.get("v_mps") or unknown, msg.get("omega_radps") or unknown, msg["role"],
                    msg.get("state") or unknown, msg["target"], strict=True))]
        self._write(rows)
        self.rows += n
        self.last_tick = k

    def close(self) -> None:
        """Closed at its last whole tick: a Ctrl-C inside a tick's write left some of its robots' rows. Raises the
        OSError of a write that failed, naming the file."""
        try:
            self._file.flush()
            self._file.truncate(self._complete)
        except OSError as exc:
            self.error = self.error or naming(exc, self.path)
        finally:
            try:
                self._file.close()
            except OSError:
                pass  # what it could not write: already the error
        if self.error is not None:
            raise self.error


def _num(x) -> str:
    """A number as written, exact: empty where unknown (a recording from before the speeds were kept)."""
    return "" if x is None or not math.isfinite(x) else repr(float(x))


def _num32(x) -> str:
    return "" if x is None or not math.isfinite(x) else str(np.float32(x))

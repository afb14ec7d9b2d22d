"""The recording layout, shared by the logger process and in-process recording.

Entities: world/arena, world/obstacles (static); world/robots (one batched Points2D a
tick, coloured by role, labelled by id), world/headings, world/links (follower ->
target), world/trails, world/fov (toggleable); robot_states (per robot: speeds, FSM state, role, target id,
alive; data for vform report --csv, in no view); metrics/* scalars; events (TextLog).
Timelines: tick (sequence) and sim_time (duration).
"""

from __future__ import annotations

import errno
import json
import math
import os
import sys
import threading
import time

import numpy as np

# Rerun's gRPC client warns every 10 s that the flush of a live stream goes on, of one given up here too (its viewer
# taking nothing, which the run has said). Its log filter is read as rerun is imported, warn if none is set; a
# RUST_LOG of the user's wins, and the environment is put back for the processes this one starts
_OWN_FILTER = "RUST_LOG" not in os.environ
if _OWN_FILTER:
    os.environ["RUST_LOG"] = "warn,re_grpc_client::write=error"
import rerun as rr  # noqa: E402

from viz.colours import DEAD_RGBA, ROLE_RGB  # noqa: E402

if _OWN_FILTER:
    del os.environ["RUST_LOG"]

TRAIL_EVERY_TICKS = 10  # trails and FOV sectors are refreshed once a simulated second
TRAIL_POINTS = 600  # last 600 s of trail
FOV_ARC_POINTS = 12


def blueprint():
    """The swarm large on the left; formation errors, counts and events on the right."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(origin="/", name="swarm (north up)", contents=["/world/**", "- /world/scenario"]),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/metrics", name="e_l / l_d", contents="/metrics/e_l_over_l_d"),
                rrb.TimeSeriesView(origin="/metrics", name="e_phi (deg)", contents="/metrics/e_phi_deg"),
                rrb.TimeSeriesView(origin="/metrics", name="in slot, alive, contacts",
                                   contents=["/metrics/in_slot", "/metrics/alive", "/metrics/contacts"]),
                rrb.TimeSeriesView(origin="/metrics/fsm", name="FSM states"),
                rrb.TextLogView(origin="/events", name="events"),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


LIVE_END_S = 5.0  # how long a run's end waits for the viewer to take the rest of the live stream
LIVE_STALL_S = 30.0  # a viewer that took nothing logged this long ago is given up: the SDK held all that
                     # followed in memory, with no bound
LEFT: list = []  # live streams given up, their viewer taking nothing: each, once dropped, waits for it for ever


def exit_past_left_streams(code: int) -> int:
    """The process's end, with code, where a live stream was left (LEFT): Rerun's shutdown at exit, and the
    stream's own drop, wait for its viewer with no bound (a viewer stopped, or on a host gone from the
    network). Everything else is written by then."""
    if LEFT:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code


class _Each:
    """Logs to each of several recording streams, as one stream does."""

    def __init__(self, *streams):
        self.streams = streams

    def __getattr__(self, name: str):  # log, set_time, send_blueprint
        calls = [getattr(s, name) for s in self.streams]

        def each(*args, **kwargs) -> None:
            for call in calls:
                call(*args, **kwargs)
        return each


class RunLog:
    def __init__(self, app_id: str, recording_id: str, path: str | None, live: str | None = None,
                 who: str = "logger"):
        """Written to path, streamed to the viewer at live (viz/live.py), or both. Each its own stream: in one,
        a viewer that took nothing (stopped, or its host gone) held the file's flushes with it, and the
        recording ended there (10 s of a 20 s run, the logger killed at the run's end). A viewer that takes
        nothing for LIVE_STALL_S is given up (_watch)."""
        self.path, self.live, self.who = path, live, who
        self.error: OSError | None = None  # the writer stopped (flush): the recording lacks what was logged since
        self.file = rr.RecordingStream(app_id, recording_id=recording_id) if path else None
        self.stream = rr.RecordingStream(app_id, recording_id=recording_id) if live else None
        try:
            if self.file:
                self.file.set_sinks(rr.FileSink(path))
            if self.stream:
                self.stream.set_sinks(rr.GrpcSink(live))
        except RuntimeError as exc:  # its file's first write failed (a full disk)
            raise OSError(errno.EIO, f"the recording did not start ({exc})", path or live) from None
        both = [r for r in (self.file, self.stream) if r is not None]
        self.rec = both[0] if len(both) == 1 else _Each(*both)
        self.stalled: str | None = None  # how the viewer failed the live stream (_watch), if it did
        self.closing = threading.Event()
        self.given_up = False  # the live stream, its viewer taking nothing: no longer logged to
        self.live_left: str | None = None  # why the live stream was left, if it was
        if self.stream is not None:
            threading.Thread(target=self._watch, args=(LIVE_STALL_S,), name="live-watch", daemon=True).start()
        self.trail: list[np.ndarray] = []
        self.fov_rad = math.radians(250.0)
        self.radius_m = 30.0
        self.dt_s = 0.1

    def _watch(self, stall_s: float) -> None:
        """Flushes the live stream about once a second, off the logging thread: one not done within stall_s means
        the viewer took nothing logged that long ago; one that fails at once, that the viewer is gone (Rerun's
        stream does not connect again, to a viewer started again there either)."""
        while not self.closing.is_set():
            start = time.monotonic()
            try:
                self.stream.flush(timeout_sec=stall_s)
            except RuntimeError as exc:
                timed_out = time.monotonic() - start >= 0.9 * stall_s  # the SDK's clock is not ours
                self.stalled = f"took nothing for {stall_s:g} s" if timed_out else f"is gone ({str(exc).split(':')[0]})"
                return
            self.closing.wait(1.0)

    def _give_up_stalled(self) -> None:
        """The stream of a viewer stalled or gone left (LEFT) and no longer logged to; the file goes on."""
        if self.stalled is not None and not self.given_up:
            self.given_up = True
            self.rec = self.file if self.file is not None else _Each()
            LEFT.append(self.stream)
            self._say_left(f"{self.stalled}: the live stream stopped "
                           f"({'the recording goes on' if self.file else 'nothing else is recorded'})")

    @property
    def nothing_left(self) -> bool:
        """Its only stream, the live one, given up: nothing it logs goes anywhere."""
        return self.given_up and self.file is None

    def _say_left(self, what: str) -> None:
        """Why the live stream was left, said now and kept (live_left) for the logger's account of its run."""
        self.live_left = f"the viewer at {self.live} {what}"
        print(f"{self.who}: {self.live_left}", file=sys.stderr)

    def static(self, info: dict) -> None:
        """Arena and obstacles from the world/scenario reply, and the viewer layout."""
        self._give_up_stalled()
        rec = self.rec
        rec.send_blueprint(blueprint())
        # 2D views draw y downward; flip once so north is up (the data stay in world coordinates)
        rec.log("world", rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)
        p = info.get("params", {})
        self.fov_rad = float(p.get("fov_rad", self.fov_rad))
        self.dt_s = float(p.get("dt_s", self.dt_s))
        self.radius_m = float(info.get("sensing_radius_m", self.radius_m))
        rects = [o for o in info.get("obstacles", []) if o["kind"] == "rect"]
        circles = [o for o in info.get("obstacles", []) if o["kind"] == "circle"]
        if rects:
            mins = [[o["x_m"][0], o["y_m"][0]] for o in rects]
            sizes = [[o["x_m"][1] - o["x_m"][0], o["y_m"][1] - o["y_m"][0]] for o in rects]
            rec.log("world/obstacles/rects", rr.Boxes2D(mins=mins, sizes=sizes, colors=(120, 120, 120)), static=True)
        if circles:
            rec.log("world/obstacles/circles", rr.Points2D([[o["x_m"], o["y_m"]] for o in circles],
                                                           radii=[o["radius_m"] for o in circles],
                                                           colors=(120, 120, 120)), static=True)
        # the whole scenario reply, so that a report can recompute the summary from the file alone
        rec.log("world/scenario", rr.TextDocument(json.dumps(info), media_type="text/plain"), static=True)
        # written out now: the SDK held static chunks back past the ticks', and a file cut short lacked its scenario
        self.flush()

    def tick(self, msg: dict, late: bool = False) -> None:
        """One world/state message. A late one (a tick filled in after later ones) leaves the trail alone: the
        trail is drawn from the ticks in the order they came."""
        self._give_up_stalled()
        rec = self.rec
        k, t = int(msg["tick"]), float(msg["time_s"])
        rec.set_time("tick", sequence=k)
        rec.set_time("sim_time", duration=t)
        pose = np.asarray(msg["pose"], float).reshape(-1, 3)
        n = len(pose)
        alive = np.asarray(msg["alive"], bool)
        role = np.asarray(msg["role"], int)
        target = np.asarray(msg["target"], int)
        colors = np.array([(*ROLE_RGB.get(int(r), ROLE_RGB[0]), 255) for r in role], np.uint8).reshape(-1, 4)
        colors[~alive] = DEAD_RGBA
        labels = [str(i) if alive[i] else f"{i} dead" for i in range(n)]
        rec.log("world/robots", rr.Points2D(pose[:, :2], radii=0.3, colors=colors, labels=labels, class_ids=role))
        rec.log("world/headings", rr.Arrows2D(origins=pose[:, :2],
                                              vectors=np.c_[np.cos(pose[:, 2]), np.sin(pose[:, 2])] * 1.5,
                                              colors=colors))
        has = (target >= 0) & (target < n) & alive
        idx = np.flatnonzero(has)
        strips = np.stack([pose[idx, :2], pose[target[idx], :2]], axis=1) if len(idx) else np.zeros((0, 2, 2))
        rec.log("world/links", rr.LineStrips2D(strips, colors=(44, 160, 44)))
        # each robot's speeds, FSM state, role and target id, as data (no view draws them): vform report --csv
        rec.log("robot_states", rr.AnyValues(
            v_mps=np.asarray(msg["v_mps"], np.float32), omega_radps=np.asarray(msg["omega_radps"], np.float32),
            state=np.asarray(msg["state"], np.uint8), role=role.astype(np.uint8), target=target.astype(np.int32),
            alive=alive.astype(np.uint8)))
        rec.log("metrics/in_slot", rr.Scalars(float(msg["in_slot"])))
        rec.log("metrics/alive", rr.Scalars(float(alive.sum())))
        rec.log("metrics/contacts", rr.Scalars(float(msg["contacts"])))
        rec.log("metrics/formed", rr.Scalars(1.0 if msg["formed"] else 0.0))
        if "settled" in msg:  # the scenario's disturbances over (vform report's window starts no sooner)
            rec.log("metrics/settled", rr.Scalars(1.0 if msg["settled"] else 0.0))
        for name, key, scale in (("e_l_over_l_d", "max_abs_el_frac", 1.0), ("e_phi_deg", "max_abs_ephi_rad",
                                                                               180 / math.pi)):
            val = msg[key]
            if val is not None and math.isfinite(val):
                rec.log(f"metrics/{name}", rr.Scalars(float(val) * scale))
        states = np.asarray(msg["state"], int)
        for code, name in ((1, "search"), (2, "avoid"), (3, "form")):
            rec.log(f"metrics/fsm/{name}", rr.Scalars(float(np.sum((states == code) & alive))))
        if events := msg.get("events"):
            for at_s, kind, text in events:
                # at the event's own time: a formation is told once it has held, and began that long before
                rec.set_time("tick", sequence=round(float(at_s) / self.dt_s))
                rec.set_time("sim_time", duration=float(at_s))
                rec.log("events", rr.TextLog(f"[{kind}] {text}", level=rr.TextLogLevel.INFO))
            rec.set_time("tick", sequence=k)
            rec.set_time("sim_time", duration=t)
        if k % TRAIL_EVERY_TICKS == 0 and not late:
            self.trail.append(pose[:, :2].copy())
            self.trail = self.trail[-TRAIL_POINTS:]
            tr = np.stack(self.trail, axis=1)  # (N, T, 2)
            rec.log("world/trails", rr.LineStrips2D(list(tr), colors=colors, radii=0.08))
            rec.log("world/fov", rr.LineStrips2D(self._fov(pose[alive]), colors=(200, 200, 200, 60), radii=0.05))

    def _fov(self, pose: np.ndarray) -> list[np.ndarray]:
        half = 0.5 * self.fov_rad
        a = pose[:, 2:3] + np.linspace(-half, half, FOV_ARC_POINTS)[None, :]
        arc = np.stack([pose[:, 0:1] + self.radius_m * np.cos(a), pose[:, 1:2] + self.radius_m * np.sin(a)], -1)
        centre = pose[:, None, :2]
        return list(np.concatenate([centre, arc, centre], axis=1))

    def flush(self) -> None:
        """Everything logged so far written to the file. Raises OSError naming the file if its writer has stopped
        (a full disk: Rerun's own log line says so), as a RuntimeError of the SDK's did, a traceback. The live
        stream goes out as its viewer takes it: waited for, a viewer that takes nothing holds the run up."""
        if self.file is None:
            return
        try:
            self.file.flush()
        except RuntimeError as exc:
            self.error = OSError(errno.EIO, f"the recording's writer stopped ({exc}; Rerun's log above says why)",
                                 self.path)
            raise self.error from None

    def close(self) -> None:
        """The file written out and closed, then the live stream given up to LIVE_END_S to reach its viewer."""
        self.closing.set()
        try:
            if self.file is not None:
                try:
                    self.flush()
                finally:
                    self.file.disconnect()
        finally:
            if self.stream is not None and not self.given_up and not _ended(self.stream, LIVE_END_S):
                LEFT.append(self.stream)
                whole = " (the recording is whole)" if self.file and not self.error else ""
                self._say_left(f"did not take the end of the live stream within {LIVE_END_S:g} s: left "
                               f"unfinished{whole}")


def _ended(stream, timeout_s: float, step_s: float = 0.2) -> bool:
    """Whether stream's viewer took the rest of it and its connection closed within timeout_s. Either can wait for
    ever (a stopped viewer: the flush of what it did not take, the close of a connection it never answered), so
    both go in a thread of their own, waited for in steps: a signal's handler runs only between them (a second
    Ctrl-C, which ends a logger at once)."""
    def end() -> None:
        try:
            stream.flush()
        except RuntimeError:  # the viewer is gone: nothing to wait for
            pass
        stream.disconnect()

    ending = threading.Thread(target=end, name="live-end", daemon=True)
    ending.start()
    deadline = time.monotonic() + timeout_s
    while ending.is_alive() and time.monotonic() < deadline:
        ending.join(step_s)
    return not ending.is_alive()

"""vform report: read a recording back with Rerun's own reader and recompute the run's summary."""

from __future__ import annotations

import json
import os
import shutil
import struct
import sys
import tempfile
import warnings

import numpy as np
import pyarrow as pa

from viz.colours import DEAD_PACKED
from viz.ticks import missing_ticks, ranges_text, tick_ranges
from world.metrics import FormationTracker


class ReportError(ValueError):
    pass


# a run folder's files: what each is called in a message, and why a folder may lack it
_FILES = {"run.rrd": ("a recording (run.rrd)", "run with --no-record, or its logger failed: its processes.log says"),
          "trajectory.csv": ("trajectory.csv", "run without --csv")}


def run_file(path: str, names: tuple[str, ...] = ("run.rrd",)) -> str:
    """A run's file: path itself, or in a vform run folder the first of names it holds (its recording)."""
    if not os.path.isdir(path):
        return path
    for name in names:
        if os.path.exists(found := os.path.join(path, name)):
            return found
    raise ReportError(f"{path}: a folder without {' or '.join(_FILES[n][0] for n in names)} "
                      f"({'; '.join(_FILES[n][1] for n in names)})")


class Chunks(list):
    """A recording's chunks, and the cells already read out of them whole (memo): `vform report --plot --csv`
    asks for the robots' and headings' cells twice, and reading them is most of a plot's time."""

    def __init__(self, chunks=()):
        super().__init__(chunks)
        self.memo: dict = {}


def _scalar_series(chunks, entity: str) -> tuple[np.ndarray, np.ndarray]:
    """(tick, value) of a Scalars entity, sorted by tick. Times are tick x T (report)."""
    ticks, vals = [], []
    for c in chunks:
        if str(c.entity_path) != entity or c.is_static:
            continue
        rb = c.to_record_batch()
        col = next(n for n in rb.schema.names if n.endswith("Scalars:scalars"))
        ticks.append(rb.column("tick").to_numpy())
        vals.append(np.array([v[0] for v in rb.column(col).to_pylist()], float))
    if not ticks:
        return np.zeros(0, int), np.zeros(0)
    t = np.concatenate(ticks)
    order = np.argsort(t, kind="stable")
    return t[order], np.concatenate(vals)[order]


_ROBOT_COLUMNS = ("Points2D:positions", "Points2D:class_ids", "Points2D:colors")


def _leader_track(chunks) -> tuple[np.ndarray, np.ndarray]:
    """(ticks, robot 0's position at each), in tick order."""
    cells = _cells(chunks, "/world/robots", _ROBOT_COLUMNS)
    ticks = sorted(cells)
    return np.array(ticks, int), np.array([cells[k][1][0] for k in ticks], float).reshape(-1, 2)


def _settled_by_tick(chunks, info: dict, notes: list[str]):
    """tick -> whether the scenario's disturbances were over: as the world judged it (metrics/settled: the leaders'
    distance, and on a route the last leg's heading), or, in a recording from before the twenty-fourth session, by
    robot 0's distance travelled alone (which misjudges a run whose leader died, or one on a route)."""
    st, flag = _scalar_series(chunks, "/metrics/settled")
    if len(st):
        first = st[flag > 0.5]
        since = int(first[0]) if len(first) else None
        return lambda k: since is not None and k >= since
    if info.get("params", {}).get("route"):
        notes.append("no metrics/settled (an older recording): settled by the distance travelled alone")
    lt, lxy = _leader_track(chunks)
    travel = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(lxy, axis=0).T))]) if len(lxy) else np.zeros(0)
    travel_at = dict(zip(lt.tolist(), travel.tolist(), strict=True))
    return lambda k: travel_at.get(k, 0.0) >= float(info["settle_after_leader_m"])


# drawn for the viewer, read by no report: 60 % of a `large` recording's bytes (the trails alone 54 %)
VIEWER_ONLY = ("/world/trails", "/world/fov")


# an .rrd file's framing, as written by this rerun (checked on its recordings): a 12-byte stream header ("RRF2",
# version, options), then messages of a 16-byte header (kind, payload length: little-endian u64) and the payload;
# kinds 1 to 3 are the log's (the store's info, its chunks, a blueprint's activation), 0 ends the stream (its
# payload the footer)
_RRD_HEADER_BYTES, _MESSAGE_HEADER_BYTES, _LOG_KINDS = 12, 16, (1, 2, 3)


def whole_messages_bytes(path: str) -> int | None:
    """The bytes of whole messages at the start of a file that ends inside one (its writer stopped mid-write);
    None for a file that does not, or that is not framed as this rerun writes (rerun's reader then judges it)."""
    with open(path, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        if f.read(4) != b"RRF2":
            return None
        off = _RRD_HEADER_BYTES
        while off + _MESSAGE_HEADER_BYTES <= size:
            f.seek(off)
            kind, length = struct.unpack("<QQ", f.read(_MESSAGE_HEADER_BYTES))
            if kind not in (*_LOG_KINDS, 0):
                return None  # not a framing known here
            if off + _MESSAGE_HEADER_BYTES + length > size:
                return off  # the end (its footer) cut too: what comes before it is all the log
            if kind == 0:
                return None  # the stream's proper end
            off += _MESSAGE_HEADER_BYTES + length
        return off if off < size else None


def read_recording(path: str, skip: tuple[str, ...] = ()) -> tuple[Chunks, bool, list[str]]:
    """The chunks of a recording, but those of the entities in skip (never held: a report's memory is about what
    it keeps); cut_short is True when the file has no proper end. A file that ends inside a message is read up to
    it, from a copy of what comes before (looked for only once rerun's reader has refused the file)."""
    try:
        return _read_chunks(path, path, skip)
    except ReportError:
        try:
            whole = whole_messages_bytes(path)
        except OSError:
            whole = None
        if whole is None:
            raise
    with tempfile.TemporaryDirectory(prefix="vform-report-") as tmp:
        prefix = os.path.join(tmp, "whole.rrd")
        try:
            shutil.copyfile(path, prefix)
            os.truncate(prefix, whole)
        except OSError as exc:
            raise ReportError(f"{path}: ends inside a message, and its whole ones could not be copied to read "
                              f"them ({exc.strerror})") from None
        chunks, _, notes = _read_chunks(prefix, path, skip)
    size = os.path.getsize(path)
    return chunks, True, [f"ends inside a message: read its first {whole:,} of {size:,} bytes", *notes]


def _read_chunks(file: str, path: str, skip: tuple[str, ...]) -> tuple[Chunks, bool, list[str]]:
    """read_recording of file, errors and notes naming path."""
    from rerun.chunk import RrdReader

    cut_short, ended = False, []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")  # rerun warns of a file with no footer as it opens it: a note here
        try:
            reader = RrdReader(file)
        except Exception as exc:  # rerun raises its own types
            raise ReportError(f"{path}: not a readable Rerun recording ({exc})") from None
        try:  # first, and let go: its manifest held along with the chunks was a quarter of the peak
            reader.store()
        except Exception as exc:  # a file whose writer was killed has no footer: stream reads it, store refuses
            cut_short = True
            ended.append(f"no proper end ({str(exc).replace(file, path)})")
        try:
            stream = reader.stream().drop(content=list(skip)) if skip else reader.stream()
            chunks = Chunks(stream)  # one at a time: to_chunks() holds the whole file's at once, skipped ones too
        except Exception as exc:
            raise ReportError(f"{path}: cannot read the recording ({exc})") from None
    notes = [str(w.message).replace(file, path) for w in caught if "no footer" not in str(w.message)] + ended
    return chunks, cut_short, notes


def recorded_trail(chunks, every_ticks: int = 10) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(poses (T, N, 3) every every_ticks and at the last tick; at the last tick each robot's part, whether it is
    alive and its target, -1 for none), from world/robots (positions, parts as class ids, the dead by their colour),
    world/headings and world/links (its last tick's only)."""
    robots = _cells(chunks, "/world/robots", _ROBOT_COLUMNS)
    headings = _cells(chunks, "/world/headings", ("Arrows2D:vectors",))
    ticks = sorted(robots.keys() & headings.keys())
    if not ticks:
        raise ReportError("no robot poses recorded")
    last = ticks[-1]
    trail = np.array([_pose(robots[k][1], headings[k][1]) for k in ticks if k % every_ticks == 0 or k == last])
    _, xy, parts, colors = robots[last]
    strips = _cells(chunks, "/world/links", ("LineStrips2D:strips",), ticks={last}).get(last, (None, []))[1]
    return trail, parts.astype(int), _alive_by_colour(colors), _targets_by_link(xy.tolist(), strips)


def _pose(xy: np.ndarray, heading_vectors: np.ndarray) -> np.ndarray:
    """(N, 3) x, y, heading from a tick's recorded positions and heading arrows (float32, as logged)."""
    vec = heading_vectors.astype(float)
    return np.c_[xy.astype(float), np.arctan2(vec[:, 1], vec[:, 0])]


def _targets_by_link(xy: list, strips: list) -> np.ndarray:
    """Each robot's target id (-1 none) from the links, each drawn from a follower to its target at their logged
    positions (the same float32 values)."""
    at = {tuple(p): i for i, p in enumerate(xy)}
    targets = np.full(len(xy), -1)
    for strip in strips:
        i, j = at.get(tuple(strip[0])), at.get(tuple(strip[-1]))
        if i is not None and j is not None:
            targets[i] = j
    return targets


def _alive_by_colour(colors: list) -> np.ndarray:
    return np.array([v not in DEAD_PACKED for v in colors], bool)


def _is_number(t) -> bool:
    return pa.types.is_integer(t) or pa.types.is_floating(t)


def _column_rows(col) -> list:
    """Each row's cell of a column: a numpy array, (n,) for a list of numbers and (n, k) for a list of k-number
    lists, viewing one array for the whole column (with Python lists, `vform report --csv` of 300 s of `large`
    peaked at 809 MB, with these 249 MB); other columns as Python values; None for a null row."""
    t = col.type
    inner = t.value_type if pa.types.is_list(t) else None
    if inner is not None and pa.types.is_fixed_size_list(inner) and _is_number(inner.value_type):
        values = col.values.flatten().to_numpy(zero_copy_only=False).reshape(-1, inner.list_size)
    elif inner is not None and _is_number(inner):
        values = col.values.to_numpy(zero_copy_only=False)
    else:
        return col.to_pylist()
    offsets = col.offsets.to_numpy()
    valid = col.is_valid().to_numpy(zero_copy_only=False)
    return [values[a:b] if ok else None for a, b, ok in zip(offsets[:-1], offsets[1:], valid, strict=True)]


def _cells(chunks, entity: str, columns: tuple[str, ...], ticks: set[int] | None = None) -> dict[int, tuple]:
    """tick -> (sim time s, the named columns' cells) of an entity, the first logged for each tick (of those in
    ticks, if given: a column of Python values is converted for those rows alone). Read whole once per Chunks."""
    memo = getattr(chunks, "memo", None) if ticks is None else None
    if memo is not None and (entity, columns) in memo:
        return memo[entity, columns]
    out: dict[int, tuple] = {}
    for c in chunks:
        if str(c.entity_path) != entity or c.is_static:
            continue
        rb = c.to_record_batch()
        if ticks is not None:
            rows = np.flatnonzero(np.isin(rb.column("tick").to_numpy(), list(ticks)))
            if not len(rows):
                continue
            rb = rb.take(pa.array(rows))
        times = (rb.column("sim_time").cast(pa.int64()).to_numpy() / 1e9).tolist()
        cols = [_column_rows(rb.column(n)) for n in columns]
        for k, t, *cells in zip(rb.column("tick").to_numpy().tolist(), times, *cols, strict=True):
            out.setdefault(k, (t, *cells))
    if memo is not None:
        memo[entity, columns] = out
    return out


def recorded_events(chunks, dt_s: float) -> list[list]:
    """The run's events ([time s, kind, text], as its summary's: a death, a new leader, the disturbances over, a
    formation) in time order, from the events log. A recording from before the fifty-first session logged each at
    the tick it was told, a formation's once it had held (its text says when it began)."""
    found = []
    for c in chunks:
        if str(c.entity_path) != "/events" or c.is_static:
            continue
        rb = c.to_record_batch()
        for k, text in zip(rb.column("tick").to_numpy().tolist(), _column_rows(rb.column("TextLog:text")),
                           strict=True):
            text = text[0] if isinstance(text, list) else text
            kind, _, said = text.partition("] ")
            found.append((k, len(found), [round(k * dt_s, 3), kind.removeprefix("["), said]))
    return [e for *_, e in sorted(found)]


def recorded_states(chunks, progress: str | None = None):
    """Each tick the recording holds, in tick order, as a world/state-like dict (the fields vform report --csv
    writes). Speeds and FSM states come from robot_states; a recording from before it kept them has None there,
    and its roles, life and targets are read from the drawing (class ids, the dead by their colour, the links).
    With progress, a progress line of that label on stderr (a whole `large` run is 30,000 ticks of 201 robots)."""
    from world.progress import Progress

    robots = _cells(chunks, "/world/robots", _ROBOT_COLUMNS)
    headings = _cells(chunks, "/world/headings", ("Arrows2D:vectors",))
    links = None  # read only for a recording from before robot_states
    kept = _cells(chunks, "/robot_states", ("v_mps", "omega_radps", "state", "role", "target", "alive"))
    ticks = sorted(robots.keys() & headings.keys())
    bar = Progress(progress, robots[ticks[-1]][0]) if progress is not None and ticks else None
    try:
        for k in ticks:
            t, xy, parts, colors = robots[k]
            msg = {"tick": k, "time_s": t, "pose": _pose(xy, headings[k][1]).ravel().tolist()}
            if k in kept:
                v, w, state, role, target, alive = (c.tolist() for c in kept[k][1:])
                msg.update(v_mps=v, omega_radps=w, state=state, role=role, target=target, alive=alive)
            else:
                links = links if links is not None else _cells(chunks, "/world/links", ("LineStrips2D:strips",))
                msg.update(role=parts.tolist(), alive=_alive_by_colour(colors).tolist(),
                           target=_targets_by_link(xy.tolist(), links.get(k, (None, []))[1]).tolist())
            yield msg
            if bar is not None:
                bar.update(t)
    finally:
        if bar is not None:
            bar.close()


def _export(chunks, path: str, csv_path: str | None, frames, formed: dict[int, tuple[bool, bool]]) -> int | None:
    """One pass over the recorded ticks for the CSV (its rows written, or None) and the snapshots' frames, which are
    told each tick's (formed, settled) as the world's messages tell them."""
    from viz.trajectory_csv import TrajectoryCsv

    sinks = [frames.add] if frames is not None else []
    table = TrajectoryCsv(csv_path, float32=True) if csv_path else None
    if table is not None:
        sinks.append(table.tick)
    try:
        for msg in recorded_states(chunks, progress=f"reading {path}'s ticks"):
            msg["formed"], msg["settled"] = formed.get(msg["tick"], (False, False))
            for sink in sinks:
                sink(msg)
    except KeyboardInterrupt:
        if table is not None:
            held = "no tick" if table.last_tick is None else f"ticks up to {table.last_tick} of {max(formed)}"
            print(f"vform report: {csv_path} holds {held} (interrupted)", file=sys.stderr)
        raise
    finally:
        if table is not None:
            table.close()
    return table.rows if table is not None else None


def _ground(info: dict):
    """The scenario's name, obstacles and arena, as the plots take them, from the recording's world/scenario."""
    from types import SimpleNamespace

    from world.shapes import Circle, Rect

    obstacles = [Circle(o["x_m"], o["y_m"], o["radius_m"]) if o["kind"] == "circle"
                 else Rect(o["x_m"][0], o["x_m"][1], o["y_m"][0], o["y_m"][1]) for o in info["obstacles"]]
    arena = info.get("arena") or {}
    return SimpleNamespace(name=info["scenario"], obstacles=obstacles, arena_x_m=arena.get("x_m"),
                           arena_y_m=arena.get("y_m"))


def plot_recording(chunks, info: dict, png: str) -> None:
    """The trajectory plot vform sim --plot draws, from a recording (of a process run, or one on several hosts)."""
    from viz.plot import plot_trajectories

    trail, parts, alive, targets = recorded_trail(chunks)
    plot_trajectories(trail, _ground(info), png, roles=parts, alive=alive, targets=targets)


def report(path: str, plot: str | None = None, csv_path: str | None = None, snapshots: str | None = None,
           at: tuple = ()) -> dict:
    """The run's summary from its recording; with plot, also its trajectory plot written there, with csv_path
    its trajectories as CSV, and with snapshots the swarm at the moments at (viz/snapshots.py)."""
    chunks, cut_short, notes = read_recording(path, skip=VIEWER_ONLY)
    info = None
    for c in chunks:
        if str(c.entity_path) == "/world/scenario":
            rb = c.to_record_batch()
            col = next(n for n in rb.schema.names if n.endswith("TextDocument:text"))
            cell = rb.column(col).to_pylist()[0]
            info = json.loads(cell[0] if isinstance(cell, list) else cell)
    if info is None:
        if cut_short:
            raise ReportError(f"{path}: cut short before its world/scenario entity: nothing to report")
        raise ReportError(f"{path}: no world/scenario entity: not a vformation recording")
    if plot:
        plot_recording(chunks, info, plot)
    ticks, formed = _scalar_series(chunks, "/metrics/formed")
    if len(ticks) == 0:
        raise ReportError(f"{path}: {'cut short before its first tick' if cut_short else 'no ticks recorded'}")
    # the world's clock is tick x T (world/step.py); the recording's timeline, whole nanoseconds, is not exactly it,
    # and a formation time read off it missed the run's own by a rounding (167.2 against 167.20000000000002)
    times = ticks * float(info["params"]["dt_s"])
    missing = missing_ticks(tick_ranges(ticks.tolist()), int(ticks[-1]))
    if missing:  # the formation is judged across the gap as if it held
        notes.append(f"lacks ticks {ranges_text(missing)}")
    events = recorded_events(chunks, float(info["params"]["dt_s"]))
    _, contacts = _scalar_series(chunks, "/metrics/contacts")
    _, alive = _scalar_series(chunks, "/metrics/alive")
    settled_at = _settled_by_tick(chunks, info, notes)
    hold_s = float(info["formed_hold_s"])
    tracker = FormationTracker(hold_s)
    formed_at, by_tick = None, {}
    # as the run's monitor counts them: re-formed after one once a formed window held from it (or from its start)
    disturbances = [{"kind": kind, "time_s": at, "text": text, "reformed_at_s": None, "time_to_reform_s": None}
                    for at, kind, text in events if kind in ("died", "rejoined", "leader")]
    for k, t, ok in zip(ticks.tolist(), times.tolist(), formed.tolist(), strict=True):
        by_tick[k] = (ok > 0.5, settled_at(k))
        final = tracker.update(t, *by_tick[k])
        if final is not None and formed_at is None:
            formed_at = final
        for d in disturbances if tracker.run_start_s is not None else ():
            start = max(tracker.run_start_s, d["time_s"])
            if d["reformed_at_s"] is None and t - start >= hold_s - 1e-9:
                d["reformed_at_s"], d["time_to_reform_s"] = round(start, 3), round(start - d["time_s"], 3)
    frames = None
    if snapshots:
        from viz.snapshots import Frames

        frames = Frames(at, hold_s)
    csv_rows = _export(chunks, path, csv_path, frames, by_tick) if csv_path or snapshots else None
    out = {
        "file": path,
        "scenario": info["scenario"],
        "variant": info.get("variant"),  # None: recorded before the scenario reply named it
        "seed": info["seed"],
        "robots": info["robots"],
        "sensing_radius_m": info["sensing_radius_m"],
        # what made it (world/fingerprint.py; None: recorded before the reply said so)
        "code": info.get("code"), "scenario_id": info.get("scenario_id"),
        **({"command": info["command"]} if "command" in info else {}),  # vform sim's own recordings
        "ticks": len(np.unique(ticks)),  # those it holds
        "last_tick": int(ticks[-1]),
        "missing_ticks": missing,
        "sim_time_s": round(float(times[-1]), 6),
        "success": formed_at is not None,
        "formed_at_s": formed_at,
        "first_formed_at_s": tracker.first_formed_s,
        "contacts": int(contacts[-1]) if len(contacts) else 0,
        "alive": int(alive[-1]) if len(alive) else None,
        "events": events,
        "disturbances": disturbances,
        "cut_short": cut_short,
        **({"csv_rows": csv_rows} if csv_path else {}),
        "notes": notes,
    }
    if frames is not None:  # the moments asked, now that the formed times are known
        from viz.plot import plot_snapshots

        picked = frames.pick(out)
        plot_snapshots(picked, _ground(info), snapshots, float(info["params"]["fov_rad"]),
                       float(info["sensing_radius_m"]))
        out["snapshots"] = len(picked)
    return out

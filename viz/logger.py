"""The logger process: world/state and world/scenario from Zenoh into a Rerun .rrd file."""

from __future__ import annotations

import argparse
import json
import random
import signal
import sys
import threading
import time
from collections import deque
from pathlib import Path

import msgpack
import zenoh

from agent.access import OPEN, Access, add_access_options, logger_name_arg
from agent.argtypes import non_negative_int, output_file, positive_seconds, run_id_arg
from agent.codec import WIRE_LAYOUT
from agent.startup import on_ending_signals, second_signal_ends
from agent.transport import (
    DEFAULT_ENDPOINT,
    DEFAULT_TLS_ENDPOINT,
    client_config,
    close_or_end,
    endpoints_and_access,
    keys,
    unreached_hint,
    zenoh_reason,
)
from agent.world_link import WorldLink, notice
from viz.live import in_the_clear, viewer_missing, viewer_url
from viz.rerun_log import RunLog, exit_past_left_streams
from viz.ticks import missing_ticks, tick_ranges

EXIT_NOTHING_LEFT, EXIT_INTERRUPTED = 1, 130
FLUSH_EVERY_S = 1.0  # a logger killed with SIGKILL loses at most this much
WORLD_GONE_GRACE_S = 0.5  # the world's last states may still be on their way once it has said it ended
WORLD_LOST_S = 5.0  # how long a world out of reach without having ended is waited for (as a robot does)


def run(connect: list[str], run_id: str, save: str | None, wait_s: float, account: str | None = None,
        live: str | None = None, access: Access = OPEN, instance: int | None = None) -> int:
    k = keys(run_id)
    stop = threading.Event()
    # as a robot's: while it connects there is nothing to save, and a handler would run only once zenoh.open returns
    # (up to --wait later, to say "no world reachable"), so the signals' default ends it at once
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    try:
        session = zenoh.open(client_config(connect, timeout_ms=int(wait_s * 1000), access=access))
    except zenoh.ZError as exc:
        print(f"logger: no world reachable at {', '.join(connect)}: {zenoh_reason(exc)}"
              f"{unreached_hint(connect, access)}", file=sys.stderr)
        return 3

    on_ending_signals(lambda signum, frame: stop.set())
    # its end waits up to 5 s on a world's replies or a live viewer
    second_signal_ends("logger: a second signal: ended at once; the recording holds what was flushed",
                       EXIT_INTERRUPTED)
    try:
        log = RunLog("vformation", run_id, save, live)
    except OSError:
        session.close()
        raise
    recorded: set[int] = set()
    queue: deque = deque()
    link = WorldLink()
    bad = 0

    def record(payload: bytes, late: bool = False) -> int | None:
        """Log one world/state message of this run's world unless its tick is recorded already; its tick, or None if
        it was bad or another world's. One of another world (started again under this run id: its number is not
        the one the scenario reply gave) is not logged, and its tick said in restarted: its states would be mixed
        into this run's recording."""
        nonlocal bad, restarted
        try:
            msg = msgpack.unpackb(payload, raw=False)
            tick = int(msg["tick"])
            if world is not None and msg.get("world") != world:
                if type(msg.get("world")) is not int:
                    raise ValueError("no world instance")
                restarted = tick if restarted is None else restarted
                return None
            if tick in recorded:
                return tick
            log.tick(msg, late)
        except (ValueError, KeyError, TypeError) as exc:
            bad += 1
            if bad == 1:
                print(f"logger: skipped a bad world/state message: {exc}", file=sys.stderr)
            return None
        recorded.add(tick)
        return tick

    world = None  # the world process's number, from its scenario reply: its states carry it
    refused = False  # the world is of another vformation version: nothing recorded
    restarted = None  # the tick of the first state of another world under this run id

    def fill(gaps: list[list[int]]) -> None:
        """Ask the world for the states of the ticks in gaps (it keeps the last few hundred): those a dropped
        link lost, or that went by while this logger was hung."""
        for a, b in gaps:
            for reply in session.get(f"{k['history']}?from={a};to={b}", timeout=5.0,
                                     consolidation=zenoh.ConsolidationMode.NONE):
                if reply.ok is not None:
                    record(reply.ok.payload.to_bytes(), late=True)

    code = 1  # a traceback's
    try:
        sub = session.declare_subscriber(k["state"], lambda s: queue.append(s.payload.to_bytes()))
        end_sub = session.declare_subscriber(k["end"], lambda s: link.end(s.payload.to_bytes()))
        # with history: a token this session knows of is deleted when its link drops. A logger whose link dropped
        # (hung past the lease) gets it back from Zenoh and records on; with the world gone, it ends
        wsub = session.liveliness().declare_subscriber(
            k["world_alive"], lambda s: link.token(s.kind == zenoh.SampleKind.PUT, time.monotonic()), history=True)
        got_static = False
        deadline = time.monotonic() + wait_s
        while not got_static and time.monotonic() < deadline and not stop.is_set():
            for reply in session.get(k["scenario"], timeout=1.0):
                if reply.ok is not None:
                    info = json.loads(reply.ok.payload.to_bytes())
                    if info.get("wire") != WIRE_LAYOUT:
                        print(f"logger: the world's messages are laid out otherwise ({info.get('wire') or 'not said'}; "
                              f"this logger's: {WIRE_LAYOUT}): run one vformation version on every machine",
                              file=sys.stderr)
                        refused = True
                        code = 2
                        return code
                    log.static(info)
                    world = info.get("world")
                    got_static = True
            if not got_static:
                time.sleep(0.2)
        # the world may wait for this before tick 0: declared once the scenario is in the file (declared before,
        # a logger stopped early in the run left a recording with ticks but no scenario, which report refuses)
        instance = random.getrandbits(62) if instance is None else instance
        token = session.liveliness().declare_token(k["logger_alive"].format(instance=instance))
        last_flush = time.monotonic()
        newest = -1
        quiet_since = None  # since the world said it ended, with nothing new
        code = 0
        while True:
            if not queue:
                now = time.monotonic()
                if stop.is_set():
                    break  # after what had arrived: a run's last ticks are not lost to Ctrl-C or the launcher
                if link.ended:
                    if newest == link.last_tick:
                        break
                    quiet_since = quiet_since or now
                    if now - quiet_since > WORLD_GONE_GRACE_S:
                        break
                elif link.lost_for(now) > WORLD_LOST_S:
                    print(f"logger: the world's token went without its end notice and was not back within "
                          f"{WORLD_LOST_S:g} s: ending the recording", file=sys.stderr)
                    break
                time.sleep(0.005)
                continue
            quiet_since = None
            gaps = []
            while queue and restarted is None:
                tick = record(queue.popleft())
                if tick is not None and tick > newest:
                    if tick > newest + 1:
                        gaps.append([newest + 1, tick - 1])
                    newest = tick
            fill(gaps)
            if restarted is not None:
                print(f"logger: a state of another world under this run id (tick {restarted}, after tick {newest} of "
                      "this run's: it was started again); ending the recording of the run before", file=sys.stderr)
                break
            if log.nothing_left:  # a logger streaming live only, its viewer gone: it kept running to no end
                print("logger: with no --save file and the live stream stopped, there is nothing left to record: "
                      "ending", file=sys.stderr)
                code = EXIT_NOTHING_LEFT
                break
            if time.monotonic() - last_flush > FLUSH_EVERY_S:
                log.flush()
                last_flush = time.monotonic()
        if link.ended and link.last_tick is not None:
            fill(missing_ticks(tick_ranges(recorded), link.last_tick))
        # the world waits for this (a while) before it closes its router: a logger hung at the run's end still has
        # it to fill in from. Said on Ctrl-C too: this logger needs nothing more
        session.put(k["logger_done"], notice(ticks=len(recorded), instance=instance),
                    congestion_control=zenoh.CongestionControl.BLOCK)
        token.undeclare()
        sub.undeclare()
        wsub.undeclare()
        end_sub.undeclare()
    finally:
        try:
            log.close()
        finally:
            if refused and save:
                Path(save).unlink(missing_ok=True)  # nothing in it: no recording, rather than an empty one
            if account and log.error is None:  # which ticks are in the recording, for the launcher to compare
                Path(account).write_text(json.dumps({"ticks": len(recorded), "ranges": tick_ranges(recorded),
                                                     "live_left": log.live_left}))
            close_or_end(session, "logger", code)
    return code


PROG = "python -m viz"  # vform viz gives its own name


def build_parser(prog: str = PROG) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog=prog, description="Record a running swarm's world/state into a .rrd.")
    ap.add_argument("--connect", action="append",
                    help=f"router endpoint (default {DEFAULT_ENDPOINT}, with --tls {DEFAULT_TLS_ENDPOINT})")
    ap.add_argument("--run-id", type=run_id_arg, default="default",
                    help="run id the world was started with (default 'default')")
    ap.add_argument("--save", type=output_file, metavar="FILE.rrd", help="the recording to write")
    ap.add_argument("--live", type=viewer_url, metavar="PORT|URL",
                    help="also stream it to the Rerun viewer listening there (a port on this host, or "
                         "rerun+http://HOST:PORT/proxy; start it first: vform view --live); --save, --live or both")
    ap.add_argument("--wait", type=positive_seconds, default=10.0, help="seconds to wait for the world (default 10)")
    add_access_options(ap, part=True)
    ap.add_argument("--logger-name", type=logger_name_arg, metavar="NAME",
                    help="this logger's identity, when loggers have their own by name (vform certs --loggers NAME): "
                    "it takes DIR/logger-NAME/ of --tls and the line logger-NAME of --secret-file (default: logger/ "
                    "and the line logger, where there are)")
    ap.add_argument("--account", type=output_file, metavar="FILE.json",
                    help="at the end, write which ticks the recording holds")
    ap.add_argument("--instance", type=non_negative_int, metavar="N",
                    help="the number its token and notices carry (default: a random one; vform run gives its "
                    "logger one, to tell the world which logger has exited if it dies)")
    return ap


def main(argv: list[str] | None = None, prog: str = PROG) -> int:
    ap = build_parser(prog)
    args = ap.parse_args(argv)
    if not (args.save or args.live):
        ap.error("give --save FILE.rrd, --live PORT|URL or both")
    connect, access = endpoints_and_access(ap, args, args.connect, "--connect")
    try:
        access = access.for_logger(args.logger_name or "")  # its own certificate, if the folder has one
    except ValueError as exc:
        ap.error(str(exc))
    if args.live and (warning := in_the_clear(args.live, access.guarded)):
        print(f"logger: warning: {warning}", file=sys.stderr)
    if args.live and (why := viewer_missing(args.live)):
        print(f"logger: {why}", file=sys.stderr)
        return 2
    try:
        code = run(connect, args.run_id, args.save, args.wait, args.account, args.live, access, args.instance)
    except OSError as exc:  # its recording (a full disk); the launcher then says the run's recording is missing
        print(f"logger: error: cannot write {exc.filename or 'its files'}: {exc.strerror}", file=sys.stderr)
        code = 1
    return exit_past_left_streams(code)

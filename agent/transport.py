"""Zenoh session configs and key expressions (DESIGN section 2). Thin; no logic."""

from __future__ import annotations

import contextlib
import json
import re
import sys
import threading
import traceback

import zenoh

from agent.access import OPEN, Access, Identities, access_of, secret_identities
from agent.startup import end_at_once

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
DEFAULT_TLS_ENDPOINT = "tls/127.0.0.1:7447"


def default_endpoint(access: Access) -> str:
    return DEFAULT_TLS_ENDPOINT if access.tls_dir else DEFAULT_ENDPOINT


def endpoints_and_access(ap, args, given: list[str] | None, option: str) -> tuple[list[str], Access]:
    """A process's endpoints (default: loopback, tls/ with --tls) and access, checked together before any session
    opens: a mismatch is the parser's error, naming the option."""
    access = access_of(args)
    endpoints = given or [default_endpoint(access)]
    try:
        access.check_endpoints(endpoints, option)
    except ValueError as exc:
        ap.error(str(exc))
    return endpoints, access
# lockstep: how long the world waits for a live robot's command. Only a robot whose process is up but
# stuck meets it (a dead or SIGSTOPped one loses its token with its lease), so a long wait costs a normal
# run nothing and keeps a slow machine's run the in-process one
TICK_TIMEOUT_S = 10.0


def keys(run_id: str) -> dict[str, str]:
    root = f"vform/{run_id}"
    return {
        "root": root,
        "sense": root + "/agent/{id}/sense",
        "cmd": root + "/agent/{id}/cmd",
        "bcast": root + "/agent/{id}/bcast",
        "cmd_all": root + "/agent/*/cmd",
        "bcast_all": root + "/agent/*/bcast",
        # a robot's token names its process instance: which process holds an id is settled when it declares
        # the token, and a second process declaring the same id cannot keep a dead robot alive
        "alive": root + "/alive/{id}/{instance}",
        "alive_all": root + "/alive/**",
        "world_alive": root + "/alive/world",
        # a logger's names its process instance too: a run may have several (someone else recording it), and the
        # world keeps its router up at the end until each it saw says it is done
        "logger_alive": root + "/alive/logger/{instance}",
        "logger_alive_all": root + "/alive/logger/*",
        "state": root + "/world/state",
        "scenario": root + "/world/scenario",
        "end": root + "/world/end",  # the world's last word before its token goes (agent/world_link.py)
        "hold": root + "/world/hold",  # lockstep: the world holds its clock after this tick (a fault, a late robot)
        "history": root + "/world/history",  # queryable: ?from=A;to=B, the world/state of those ticks it keeps
        "logger_done": root + "/logger/done",  # the logger has every tick it could get: the world may close
    }


# For a robot: Zenoh's five runtimes (rx with two workers, tx, acc, net, app) handed over to app, one worker
# thread (a robot has 5 threads instead of 9). With 201 bare echo processes on 2 cores (deploy/floor.py) a
# frame-and-reply round cost each 0.31 ms of CPU against 0.37, with a third fewer context switches; a robot takes a
# little more to start (median of 20: 0.32 s against 0.28 s). Set through ZENOH_RUNTIME, read when the process's
# first session opens.
ONE_ZENOH_RUNTIME = "(rx: (handover: app), tx: (handover: app), acc: (handover: app), net: (handover: app))"


def _base(mode: str, lease_ms: int) -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", "false")
    # short lease: a hung (SIGSTOPped) peer is noticed in 2-3 s, not ten. At 1 s, with 201 robots starting on
    # two cores, keep-alives came late and the router dropped live robots: half the launches failed
    c.insert_json5("transport/link/tx/lease", str(lease_ms))
    # no shared memory: payloads here are plain bytes over TCP, and with it on every session linked to another
    # starts two watchdog threads that cost an idle robot 3.2 ms of CPU a second (0.4 ms without): 201 robots
    # spent half a core on them
    c.insert_json5("transport/shared_memory/enabled", "false")
    return c


LEASE_MS = 2000


def _with(c: zenoh.Config, entries: dict[str, str]) -> zenoh.Config:
    for path, value in entries.items():
        c.insert_json5(path, value)
    return c


def identity_acl(ids: Identities) -> dict:
    """Zenoh access control for a router at which robots or a logger have identities of their own (certificates:
    vform certs --robots, --logger; sign-in lines named robot-N, logger): robot N's may publish only robot N's
    command and broadcast, hear only its own frames and the world's word to all, ask only for the scenario, and hold
    only robot N's token. So a robot's stolen folder or line neither steers, hears nor stands in for another. The
    logger's may hear the world's state and end, ask for the scenario and the history, and say it is done: it
    records, it cannot steer. The world's (other routers, processes without one of their own) may do anything; any
    other is refused everything. Any run: its id is the key's ** (which may hold a '/')."""
    k = keys("**")

    def rule(rid: str, flow: str, allowed: dict[str, list[str]]) -> list[dict]:
        return [{"id": f"{rid}-{flow}-{m}", "messages": [m], "flows": [flow], "permission": "allow", "key_exprs": e}
                for m, e in allowed.items()]

    everything = ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable", "liveliness_token",
                  "declare_liveliness_subscriber", "liveliness_query"]
    rules: list[dict] = []
    subjects: list[dict] = []
    policies: list[dict] = []

    def grant(who: str, subject: dict[str, list[str]], mine: list[dict]) -> None:
        rules.extend(mine)
        subjects.append({"id": who, **subject})
        policies.append({"rules": [r["id"] for r in mine], "subjects": [who]})

    if ids.trusted:
        grant("trusted", ids.trusted, [{"id": "trusted", "messages": everything, "flows": ["ingress", "egress"],
                                        "permission": "allow", "key_exprs": ["**"]}])

    if ids.logger:
        logger_alive = k["logger_alive"].format(instance="*")
        grant("logger", ids.logger, [*rule("logger", "ingress", {
            "put": [k["logger_done"]],
            "declare_subscriber": [k["state"], k["end"]],
            "query": [k["scenario"], k["history"]],
            "liveliness_token": [logger_alive],
            "declare_liveliness_subscriber": [k["world_alive"]],
        }), *rule("logger", "egress", {
            "put": [k["state"], k["end"]],
            "reply": [k["scenario"], k["history"]],
            "declare_subscriber": [k["logger_done"]],  # the world's, without which the logger's put goes nowhere
            "declare_queryable": [k["scenario"], k["history"]],
            "liveliness_token": [k["world_alive"]],
        })])
    for i, subject in sorted(ids.robots.items()):
        own = {n: k[n].format(id=i, instance="*") for n in ("sense", "cmd", "bcast", "alive")}
        grant(f"robot-{i}", subject, [*rule(f"robot-{i}", "ingress", {
            "put": [own["cmd"], own["bcast"]],
            "declare_subscriber": [own["sense"], k["end"], k["hold"]],
            "query": [k["scenario"]],
            "liveliness_token": [own["alive"]],
            "declare_liveliness_subscriber": [k["world_alive"]],
            "liveliness_query": [own["alive"]],
        }), *rule(f"robot-{i}", "egress", {
            "put": [own["sense"], k["end"], k["hold"]],
            "reply": [k["scenario"]],
            # the world's subscribers, to all robots' commands: a publisher that knows of none sends nothing
            "declare_subscriber": [k["cmd_all"], k["bcast_all"]],
            "declare_queryable": [k["scenario"]],
            "liveliness_token": [k["world_alive"], own["alive"]],
        })])
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def router_config(listen: list[str], lease_ms: int = LEASE_MS, access: Access = OPEN,
                  connect: list[str] = ()) -> zenoh.Config:
    """The world's router, or one of the user's (vform router); connect: other routers it links up with."""
    access.check_endpoints(listen, "--listen")
    access.check_endpoints(connect, "--connect")
    c = _with(_base("router", lease_ms), access.router())
    if identities := access.identities():
        if connect and access.secret_file and secret_identities(access.secret_file):
            # the router it links to does not sign in to it: the access control would take it for no one's
            raise ValueError(f"--connect: with lines named for robots or loggers in {access.secret_file}, a router "
                             "cannot link to another (a sign-in goes one way); give the robots certificates of their "
                             "own instead (vform certs --robots, --tls), whose both ends show theirs")
        c.insert_json5("access_control", json.dumps(identity_acl(identities)))
    c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        c.insert_json5("connect/endpoints", json.dumps(list(connect)))
        c.insert_json5("connect/retry", "{period_init_ms: 500, period_max_ms: 1000, period_increase_factor: 2}")
    return c


def client_config(connect: list[str], timeout_ms: int = 10_000, lease_ms: int = LEASE_MS,
                  access: Access = OPEN) -> zenoh.Config:
    access.check_endpoints(connect, "--connect")
    c = _with(_base("client", lease_ms), access.client())
    c.insert_json5("connect/endpoints", json.dumps(list(connect)))
    c.insert_json5("connect/timeout_ms", str(timeout_ms))
    # a dropped link is retried every second, not with Zenoh's backoff to 4 s: a robot gives a lost world up
    # --world-timeout (5 s) after its lease ran out, and with the backoff a 6 s network cut lost 3 robots of 7
    c.insert_json5("connect/retry", "{period_init_ms: 500, period_max_ms: 1000, period_increase_factor: 2}")
    return c


def id_from_key(key: str, run_root: str) -> int | None:
    """The robot id in vform/<run>/agent/<id>/...; None if not a number."""
    rest = key[len(run_root) + 1:].split("/")
    try:
        return int(rest[1])
    except (IndexError, ValueError):
        return None


def _alive_instance(key: str, run_root: str) -> tuple[str, int] | None:
    """(who, process instance) of a liveliness token vform/<run>/alive/<who>/<instance>; None for any other key."""
    rest = key[len(run_root) + 1:].split("/")
    try:
        return (rest[1], int(rest[2])) if len(rest) == 3 and rest[0] == "alive" else None
    except ValueError:
        return None


def token_of(key: str, run_root: str) -> tuple[int, int] | None:
    """(robot id, process instance) of a robot's liveliness token vform/<run>/alive/<id>/<instance>; None for
    any other key (the world's, a logger's, or garbage)."""
    token = _alive_instance(key, run_root)
    return (int(token[0]), token[1]) if token is not None and token[0].isdecimal() else None


def logger_of(key: str, run_root: str) -> int | None:
    """The process instance of a logger's liveliness token vform/<run>/alive/logger/<instance>; None for any other
    key."""
    token = _alive_instance(key, run_root)
    return token[1] if token is not None and token[0] == "logger" else None


def nothing_listens(endpoint: str) -> bool:
    """A TCP connection to this tcp/ or tls/ endpoint is refused outright: no world or router is there at all."""
    import socket  # only once a connection failed: 7 ms of each robot's start-up otherwise

    host, _, port = endpoint.partition("/")[2].rpartition(":")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=1.0).close()
    except ConnectionRefusedError:
        return True
    except (OSError, ValueError):  # no answer, no such host, or not HOST:PORT: cannot tell
        return False
    return False


def unreached_hint(connect: list[str], access: Access) -> str:
    """Said after a failed connection: that nothing listens at any endpoint, if so; else what a router wanting a
    sign-in or a certificate leaves unsaid by just timing out (access.refused_hint)."""
    if all(nothing_listens(e) for e in connect):
        return "; nothing listens there: is the world (or router) running, on that endpoint?"
    return access.refused_hint()


def zenoh_reason(exc: Exception) -> str:
    """A Zenoh error's own words, without the Rust source line it names ("... at /root/.cargo/.../lib.rs:62.")."""
    return re.sub(r"\s+at\s+\S+\.rs:\d+\.?\s*$", "", str(exc)).rstrip(".")


# a process done with its run waits this long for its Zenoh close, then ends without it: nothing is lost (what it
# sent is out, and its links close with the process), and a close whose router is unreachable takes up to 10 s
CLOSE_WAIT_S = 3.0


def closed_within(session, wait_s: float) -> bool:
    """session.close() from a thread of its own, waited for up to wait_s: whether it returned. A client's close
    waits for its reconnection task, which cannot be cancelled (eclipse-zenoh/zenoh issue #2675): with its router
    stopped (SIGSTOP, or a host gone without closing its links) a robot's close returned about 10 s after the stop,
    whether the robot was told to stop or had seen its world gone and said it was exiting; a world's or a logger's
    that had joined the router as a client, 9.7-9.9 s after its SIGTERM."""
    closing = threading.Thread(target=session.close, name="zenoh-close", daemon=True)
    closing.start()
    closing.join(wait_s)
    return not closing.is_alive()


def close_or_end(session, who: str, code: int, unreachable: str = "its router") -> None:
    """The session closed (closed_within CLOSE_WAIT_S), or the process ended there with code, saying so (and the
    traceback it was ending with, if any): Python's own exit would wait for the thread still inside the close.
    Call it last, with everything else written; ending with a traceback, the code is never 0."""
    if not closed_within(session, CLOSE_WAIT_S):
        if sys.exc_info()[0] is not None:
            traceback.print_exc()
            code = code or 1
        for stream in (sys.stdout, sys.stderr):  # os._exit writes out nothing held: a --json summary on a pipe
            with contextlib.suppress(OSError, ValueError):
                stream.flush()
        end_at_once(f"{who}: its Zenoh close did not return within {CLOSE_WAIT_S:g} s ({unreachable} unreachable): "
                    "ended without it", code)

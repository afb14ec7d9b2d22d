"""vform router: a Zenoh router alone, for runs across machines whose world does not host the router (vform world
--connect): on a host every machine reaches, or one per site, linked to the others with --connect. The same as
zenohd for this purpose, with the swarm's own settings (lease, no scouting, no shared memory) and access."""

from __future__ import annotations

import socket
import sys
import threading

import zenoh

from agent.access import identities_said
from agent.startup import ending_signals, second_signal_ends
from agent.transport import close_or_end, router_config, zenoh_reason


def run_router(listen: list[str], connect: list[str], access, log=print) -> int:
    try:
        session = zenoh.open(router_config(listen, access=access, connect=connect))
    except ValueError as exc:  # an endpoint that does not fit --tls (router_config checks them)
        log(f"vform router: error: {exc}")
        return 2
    except zenoh.ZError as exc:
        log(f"vform router: error: cannot listen on {', '.join(listen)}: {zenoh_reason(exc)}")
        return 2
    stop = threading.Event()
    with ending_signals(lambda *a: stop.set()):
        second_signal_ends("vform router: a second signal: ended at once, closing nothing", 130)
        try:
            linked = f", linked to {', '.join(connect)}" if connect else ""
            log(f"vform router: listening on {', '.join(listen)}{linked} (Ctrl-C ends it)")
            if said := identities_said(access):
                log(f"vform router: {said}")
            while not stop.wait(1.0):
                pass
            return 0
        finally:
            # linked to a router that is unreachable (--connect), its close waited out Zenoh's reconnection: 9.9 s
            close_or_end(session, "vform router", 0, unreachable="a router it links to")
            log("vform router: closed")


def _addresses(host: str) -> set[str]:
    """What a host name or address of an endpoint resolves to (nothing where it does not)."""
    try:
        return {info[4][0] for info in socket.getaddrinfo(host, None, type=socket.SOCK_STREAM)}
    except (OSError, UnicodeError):
        return set()


def _this_host(address: str) -> bool:
    """Whether an address is one of this host's own: only those can be bound to."""
    family = socket.AF_INET6 if ":" in address else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as sock:
        try:
            sock.bind((address, 0))
        except OSError:
            return False
    return True


def _all_interfaces(listening: str, reached: set[str]) -> set[str]:
    """The addresses reached that a router listening on all interfaces (IPv4's alone at 0.0.0.0) answers on."""
    if listening == "0.0.0.0":
        return {a for a in reached if ":" not in a}
    return reached if listening == "::" else set()


def links_to_itself(listen: list[str], connect: list[str]) -> list[str]:
    """The --connect endpoints that are this router's own --listen ones: the same scheme and port, and a host
    that is the listening one, or any of this host's addresses (loopback or not) where it listens on all
    interfaces. Taken, the router linked to itself and said so, and was linked to nothing else."""

    def where(endpoint: str) -> tuple[str, str, str]:
        scheme, _, rest = endpoint.partition("/")
        host, _, port = rest.partition("?")[0].partition("#")[0].rpartition(":")  # ?metadata#config aside
        return scheme, host.strip("[]"), port

    own = [where(e) for e in listen]
    found = []
    for c in connect:
        scheme, host, port = where(c)
        mine = [h for s, h, p in own if s == scheme and p == port]
        if not mine:
            continue
        reached = _addresses(host)
        if any(h == host or reached & _addresses(h) or any(map(_this_host, _all_interfaces(h, reached)))
               for h in mine):
            found.append(c)
    return found


def main(args) -> int:
    from agent.access import access_of
    from agent.transport import default_endpoint

    access = access_of(args)
    listen = args.listen or [default_endpoint(access)]
    connect = args.connect
    if own := links_to_itself(listen, connect):
        # One list of a fleet's routers given to each (each a --connect of the others) names this one too.
        connect = [c for c in connect if c not in own]
        said = f"--connect {', '.join(own)} {'is' if len(own) == 1 else 'are'} this router's own --listen"
        if not connect:
            print(f"vform router: error: {said}: give another router's endpoint", file=sys.stderr)
            return 2
        print(f"vform router: {said}: left out", file=sys.stderr)
    return run_router(listen, connect, access, log=lambda m: print(m, file=sys.stderr, flush=True))

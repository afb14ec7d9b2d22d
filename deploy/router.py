"""vform router: a Zenoh router alone, for runs across machines whose world does not host the router (vform world
--connect): on a host every machine reaches, or one per site, linked to the others with --connect. The same as
zenohd for this purpose, with the swarm's own settings (lease, no scouting, no shared memory) and access."""

from __future__ import annotations

import signal
import sys
import threading

import zenoh

from agent.access import identities_said
from agent.transport import router_config, zenoh_reason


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
    old = {s: signal.signal(s, lambda *a: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        linked = f", linked to {', '.join(connect)}" if connect else ""
        log(f"vform router: listening on {', '.join(listen)}{linked} (Ctrl-C ends it)")
        if said := identities_said(access):
            log(f"vform router: {said}")
        while not stop.wait(1.0):
            pass
        return 0
    finally:
        session.close()
        for s, h in old.items():
            signal.signal(s, h)
        log("vform router: closed")


def links_to_itself(listen: list[str], connect: list[str]) -> str | None:
    """A --connect endpoint that is one of the router's own --listen ones (a port on all interfaces reached
    through loopback too): taken, the router linked to itself and said so, and was linked to nothing else."""
    import ipaddress

    def where(endpoint: str) -> tuple[str, str, str]:
        scheme, _, rest = endpoint.partition("/")
        host, _, port = rest.rpartition(":")
        return scheme, host.strip("[]"), port

    def loopback(host: str) -> bool:
        try:
            return host == "localhost" or ipaddress.ip_address(host).is_loopback
        except ValueError:
            return False

    own = [where(e) for e in listen]
    for c in connect:
        scheme, host, port = where(c)
        if any(scheme == s and port == p and (host == h or (h in ("0.0.0.0", "::") and loopback(host)))
               for s, h, p in own):
            return c
    return None


def main(args) -> int:
    from agent.access import access_of
    from agent.transport import default_endpoint

    access = access_of(args)
    listen = args.listen or [default_endpoint(access)]
    if (own := links_to_itself(listen, args.connect)) is not None:
        print(f"vform router: error: --connect {own} is this router's own --listen: give another router's endpoint",
              file=sys.stderr)
        return 2
    return run_router(listen, args.connect, access, log=lambda m: print(m, file=sys.stderr, flush=True))

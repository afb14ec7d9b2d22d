"""--live: a run's recording streamed to a Rerun viewer while it is made. The viewer comes first (vform view
--live, or Rerun's own `rerun`): it listens, and the run's logger pushes to it, so a lockstep run of a few seconds
is seen whole, and a web viewer's proxy keeps it for a browser opened later."""

from __future__ import annotations

import argparse
import socket
import subprocess
import time
from urllib.parse import urlsplit

DEFAULT_PORT = 9876  # Rerun's own: a bare `rerun` listens there
SCHEMES = ("rerun", "rerun+http", "rerun+https")


def live_url(host: str, port: int) -> str:
    return f"rerun+http://{host}:{port}/proxy"


DEFAULT_URL = live_url("127.0.0.1", DEFAULT_PORT)


def in_the_clear(url: str, guarded: bool) -> str | None:
    """The warning for a live stream of a run kept from eavesdroppers (--tls, --secret-file) to a viewer off this
    host over rerun+http: Rerun's stream has neither encryption nor sign-in, so anyone on the way sees the run, and
    anyone who reaches the viewer may push to it. None when the run is open anyway, the viewer's host is this one
    (every address it resolves to is loopback), or the stream goes over rerun+https."""
    parts = urlsplit(url)
    host = parts.hostname or ""
    if not guarded or parts.scheme == "rerun+https" or _loopback(host):
        return None
    port = parts.port or DEFAULT_PORT
    return (f"the live stream to {host} is plain Rerun gRPC, neither encrypted nor signed in, unlike the run: "
            f"anyone on the way sees it. Across a network you do not trust, tunnel it: ssh -N -L "
            f"{port}:127.0.0.1:{port} {host} here, with the viewer there on 127.0.0.1, then --live {port}")


def _loopback(host: str) -> bool:
    import ipaddress

    try:
        addresses = {a[4][0] for a in socket.getaddrinfo(host, None)}
    except OSError:  # unknown: said of a host off this one
        return False
    return all(ipaddress.ip_address(a.split("%")[0]).is_loopback for a in addresses)


def viewer_url(text: str) -> str:
    """argparse type of --live: a port on this host, or a viewer's rerun+http://HOST:PORT/proxy."""
    if text.isdigit():
        port = int(text)
        if not 1 <= port <= 65535:
            raise argparse.ArgumentTypeError(f"the port must be 1..65535 (got {text})")
        return live_url("127.0.0.1", port)
    parts = urlsplit(text)
    try:
        port = parts.port
    except ValueError:
        port = None
    if parts.scheme not in SCHEMES or not parts.hostname or port is None or parts.path != "/proxy":
        raise argparse.ArgumentTypeError(f"expected a port or a viewer's rerun+http://HOST:PORT/proxy (got {text!r})")
    return text


def viewer_missing(url: str, timeout_s: float = 2.0) -> str | None:
    """Why nothing could take the stream at url (nothing listening there), or None. Checked before a run starts:
    Rerun's SDK would retry in silence, then drop the stream at the end."""
    parts = urlsplit(url)
    try:
        with socket.create_connection((parts.hostname, parts.port), timeout=timeout_s):
            return None
    except OSError as exc:
        return (f"--live {url}: no viewer listening there ({exc.strerror or exc}); start one first with "
                f"'vform view --live{'' if parts.port == DEFAULT_PORT else f' --port {parts.port}'}' (or 'rerun')")


def require_viewer(url: str | None) -> None:
    """A run given --live refuses to start with nothing listening there (ScenarioError, which the CLI prints)."""
    from world.scenario import ScenarioError

    if url and (why := viewer_missing(url)):
        raise ScenarioError(why)


def saving_viewer(path, port: int, wait_s: float = 30.0) -> subprocess.Popen:
    """A Rerun server on loopback that saves whatever runs stream to it, started and listening: a viewer's end of
    --live made readable (the logger bench, tests). Its own process group: end it with os.killpg."""
    from viz.view import rerun_exe

    p = subprocess.Popen([rerun_exe(), "--save", str(path), "--bind", "127.0.0.1", "--port", str(port)],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + wait_s
    while viewer_missing(live_url("127.0.0.1", port)) and time.monotonic() < deadline:
        time.sleep(0.2)
    return p

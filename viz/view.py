"""vform view: the native Rerun viewer where there is a display, else the web viewer on 127.0.0.1."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from agent.startup import ending_signals
from viz.live import live_url


def rerun_exe() -> str:
    exe = Path(sys.executable).parent / "rerun"
    return str(exe) if exe.exists() else (shutil.which("rerun") or "rerun")


def view(paths: list[str], port: int, web_port: int, force_web: bool = False, wait: bool = True,
         bind: str = "127.0.0.1") -> int:
    """Open the recordings at paths, side by side in one viewer (say two variants' runs); with none, listen on
    bind:port for runs streaming theirs (--live)."""
    from viz.report import ReportError, run_file

    try:
        paths = [run_file(p) for p in paths]
    except ReportError as exc:
        print(f"vform: error: {exc}", file=sys.stderr)
        return 2
    for path in paths:
        if not Path(path).exists():
            print(f"vform: error: {path}: no such recording", file=sys.stderr)
            return 2
        with open(path, "rb") as f:
            if f.read(3) != b"RRF":  # every .rrd starts so (RRF2 today); the viewer's own word was "no importer"
                print(f"vform: error: {path}: not a Rerun recording (.rrd)", file=sys.stderr)
                return 2
    exe = rerun_exe()
    env = dict(os.environ)
    subprocess.run([exe, "analytics", "disable"], capture_output=True, env=env, timeout=60)
    if os.environ.get("DISPLAY") and not force_web:
        if not paths:
            print(f"listening for runs on {live_url(bind, port)}: vform run SCENARIO --live", flush=True)
        return subprocess.call([exe, "--bind", bind, "--port", str(port), *paths], env=env)
    cmd = [exe, "--serve-web", "--bind", bind, "--port", str(port), "--web-viewer-port", str(web_port), *paths]
    # its own process group: `rerun` is a wrapper script that starts the real binary, and ending
    # the wrapper alone left the binary serving (and spinning a core) after Ctrl-C
    # its log to a file: a pipe nobody reads fills (64 KiB) over a long --live session and stalls the viewer
    log = tempfile.TemporaryFile("w+")
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=log, text=True, start_new_session=True)
    host = "127.0.0.1" if bind in ("0.0.0.0", "::") else bind
    url = f"http://{host}:{web_port}/?url=rerun%2Bhttp://{host}:{port}/proxy"

    # installed, not inherited: a shell starting this in the background leaves SIGINT ignored
    with ending_signals():
        served = " and ".join(paths) or f"runs streamed to {live_url(host, port)} (vform run SCENARIO --live)"
        print(f"serving {served}\nopen {url}\n(Ctrl-C to stop)", flush=True)
        try:
            while wait and proc.poll() is None:
                time.sleep(0.2)
            if proc.poll() not in (None, 0):
                log.seek(0)
                print(f"vform: the viewer failed: {log.read()[-500:]}", file=sys.stderr)
                return 1
        except KeyboardInterrupt:
            pass
        finally:
            if wait:
                _end_group(proc)
            log.close()
    return 0


def _end_group(proc: subprocess.Popen) -> None:
    """SIGTERM the viewer's process group, then SIGKILL whatever of it is left."""
    try:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=5)
        time.sleep(0.5)  # the binary ends a moment after its wrapper
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass  # the whole group is gone
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()

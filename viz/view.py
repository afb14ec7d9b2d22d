"""vform view: the native Rerun viewer where there is a display, else the web viewer on 127.0.0.1."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path


def rerun_exe() -> str:
    exe = Path(sys.executable).parent / "rerun"
    return str(exe) if exe.exists() else (shutil.which("rerun") or "rerun")


def view(path: str, port: int, web_port: int, force_web: bool = False, wait: bool = True) -> int:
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
        return subprocess.call([exe, path], env=env)
    cmd = [exe, "--serve-web", "--bind", "127.0.0.1", "--port", str(port), "--web-viewer-port", str(web_port), path]
    # its own process group: `rerun` is a wrapper script that starts the real binary, and ending
    # the wrapper alone left the binary serving (and spinning a core) after Ctrl-C
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    url = f"http://127.0.0.1:{web_port}/?url=rerun%2Bhttp://127.0.0.1:{port}/proxy"

    def stop(signum, frame):
        raise KeyboardInterrupt

    # installed, not inherited: a shell starting this in the background leaves SIGINT ignored
    old = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    print(f"serving {path}\nopen {url}\n(Ctrl-C to stop)", flush=True)
    try:
        while wait and proc.poll() is None:
            time.sleep(0.2)
        if proc.poll() not in (None, 0):
            print(f"vform: the viewer failed: {proc.stderr.read()[-500:]}", file=sys.stderr)
            return 1
    except KeyboardInterrupt:
        pass
    finally:
        if wait:
            _end_group(proc)
        for sig, handler in old.items():
            signal.signal(sig, handler)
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

"""Ctrl-C or SIGTERM at any moment of a swarm process's start ends it at once, with no traceback: while it imports,
while the world opens its router and before it waits for robots, while a robot or a logger looks for its world."""

import signal
import subprocess
import sys
import time

import pytest

from deploy.launcher import free_port
from world.scenario import load_scenario

SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _command(which: str, tmp_path) -> list[str]:
    ep = f"tcp/127.0.0.1:{free_port()}"
    if which == "world":
        return [sys.executable, "-m", "world", "obstacles", "--listen", ep, "--wait-robots", "30"]
    if which == "agent":
        return [sys.executable, "-m", "agent", "--id", "0", "--connect", ep, "--wait-world", "30"]
    return [sys.executable, "-m", "viz", "--connect", ep, "--save", str(tmp_path / "x.rrd"), "--wait", "30"]


# what each may exit with: its own code for a stop (world 130, robot and logger 0), or killed by the signal's
# default action before it had anything to close (while it imports, or while it connects)
STOPPED = {"world": 130, "agent": 0, "viz": 0}


# each start costs about half a second of CPU: a few moments each, spread out, not to starve the realtime tests that
# run beside this file (two of them failed on a sweep every 0.1 s)
@pytest.mark.parametrize("which,step_s,last_s", [("world", 0.2, 1.6), ("agent", 0.3, 0.9), ("viz", 0.3, 1.2)])
def test_a_signal_at_any_moment_of_a_processs_start_ends_it_at_once_and_quietly(env, tmp_path, which, step_s, last_s):
    """The world's start had two windows that ended in a traceback: a Ctrl-C while it imported (KeyboardInterrupt,
    up to 0.7 s in), and a signal after its handlers were set but before it waited for robots (about 0.8-1.0 s in:
    wait_for_robots read a list it had not made; the test below hits that window every time). A logger looking for
    its world took a signal only once its --wait was over, and then said "no world reachable"."""
    for n in range(round(last_s / step_s) + 1):
        sig = SIGNALS[n % 2]
        p = subprocess.Popen(_command(which, tmp_path), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                             text=True)
        time.sleep(n * step_s)
        sent = time.monotonic()
        p.send_signal(sig)
        try:
            err = p.communicate(timeout=20)[1]
        except subprocess.TimeoutExpired:
            p.kill()
            p.communicate()
            raise AssertionError(f"{which}: {sig.name} {n * step_s:.1f} s in: still running 20 s later") from None
        took_s = time.monotonic() - sent
        said = f"{which}: {sig.name} {n * step_s:.1f} s in: exit {p.returncode} after {took_s:.2f} s:\n{err[-1500:]}"
        assert "Traceback" not in err, said
        assert p.returncode in (STOPPED[which], -sig), said
        assert took_s < 3.0, said
        time.sleep(0.3)


def test_a_world_stopped_before_it_waits_for_robots_returns_who_is_missing():
    """A stop that came before the first look for tokens (the SIGTERM handler sets it) left the list of those
    missing unmade: UnboundLocalError."""
    import world.process as wp

    world = wp.World(load_scenario("obstacles"), 0, "stopfirst", [f"tcp/127.0.0.1:{free_port()}"], "lockstep", 1.0,
                     quiet=True)
    try:
        world.stop.set()
        assert world.wait_for_robots(30.0) == list(range(7))
        assert world.wait_for_robots(30.0, logger=True) == [*range(7), "logger"]
    finally:
        world.close()


def test_a_ctrl_c_before_a_command_handles_it_is_said_and_a_json_run_still_prints_its_object(monkeypatch, capsys):
    """In vform's imports or its parser (its first 0.25 s) a Ctrl-C was a traceback; in vform run --json before
    the launcher's handlers, stdout held no JSON."""
    import json

    import deploy.cli as cli

    def ctrl_c(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "_scenario", ctrl_c)
    assert cli.main(["run", "obstacles", "--seed", "3", "--json"]) == 130
    out, err = capsys.readouterr()
    said = json.loads(out)
    assert said["interrupted"] is True and said["success"] is False and said["seed"] == 3, said
    assert said["mode"] == "lockstep" and said["error"] == "interrupted before the run started"
    assert err == "vform: interrupted\n"
    monkeypatch.setattr(cli, "build_parser", ctrl_c)
    assert cli.main(["sim", "obstacles", "--json"]) == 130
    assert capsys.readouterr() == ("", "vform: interrupted\n")  # nothing parsed: no run to speak of

"""A terminal that hangs up (a closed window, a dropped `ssh -t` session) ends a run as SIGTERM does: summary,
recording and plot written, nothing left running; under nohup the run goes on. Real ptys, real hang-ups. And the
other ways a standard stream fails: a pipe whose reader has gone, a stderr closed from the start. And Ctrl-\\ typed on
a run's terminal, which ends it as Ctrl-C does."""

import json
import os
import pty
import re
import select
import signal
import subprocess
import sys
import threading
import time

import pytest

from deploy.launcher import free_port, sim_status
from tests.conftest import ROOT
from tests.procs import pids_with, wait_until
from tests.test_scenarios import STRAIGHT

# the session leader of a new session, its controlling terminal the pty on its stdin. As the leader itself
# (`ssh -t host vform run ...`), or as an interactive shell that runs the command as a job in a process group of
# its own, passes the hang-up on to that group (bash does) and waits for it; with nohup, SIGHUP ignored
ON_A_TERMINAL = """
import fcntl, os, signal, subprocess, sys, termios
fcntl.ioctl(0, termios.TIOCSCTTY, 0)
how, argv = sys.argv[1], sys.argv[2:]
if how == "nohup":
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
if how != "job":
    os.execvp(argv[0], argv)
job = subprocess.Popen(argv, process_group=0)
signal.signal(signal.SIGHUP, lambda *a: os.killpg(job.pid, signal.SIGHUP))
sys.exit(job.wait())
"""


class Terminal:
    """A pty that a command runs on, read as it writes (a full pty would block it), hung up by closing its end."""

    def __init__(self, how: str, argv: list[str], env: dict):
        self.master, slave = pty.openpty()
        self.proc = subprocess.Popen([sys.executable, "-c", ON_A_TERMINAL, how, *argv], stdin=slave, stdout=slave,
                                     stderr=slave, start_new_session=True, env=env)
        os.close(slave)
        self.text, self.open = b"", True
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self):
        while self.open:
            if select.select([self.master], [], [], 0.1)[0]:
                try:
                    self.text += os.read(self.master, 65536)
                except OSError:  # EIO: every process has closed the terminal
                    return

    def hang_up(self):
        self.open = False
        self.reader.join()
        os.close(self.master)  # Linux hangs up the terminal: SIGHUP to its session leader

    def close(self):
        if self.open:
            self.hang_up()
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()


def hung_up(how: str, argv: list[str], env: dict, under_way, end_s: float = 60) -> tuple[int, bytes]:
    """argv run on a terminal (ON_A_TERMINAL's how), the terminal hung up once under_way(what it showed) holds: the
    exit code and what the terminal showed."""
    term = Terminal(how, argv, env)
    try:
        assert wait_until(lambda: under_way(term.text), 90), term.text[-2000:]
        term.hang_up()
        return term.proc.wait(end_s), term.text
    finally:
        term.close()


def ticking(run_dir):
    return lambda text: sim_status(run_dir / "status.json")[0] >= 2.0


@pytest.fixture
def straight(tmp_path):
    # long enough to be under way when the terminal hangs up, short enough to end by itself under nohup
    path = tmp_path / "straight.toml"
    path.write_text(STRAIGHT.replace("time_limit_s = 90.0", "time_limit_s = 40.0"))
    return path


@pytest.mark.parametrize("how", ["leader", "job"])
def test_a_run_whose_terminal_hangs_up_writes_its_summary_and_recording_and_leaves_nothing(vform, env, tmp_path,
                                                                                           straight, how):
    run_id = f"hup-{how}-{os.getpid()}"
    code, text = hung_up(how, [*vform, "run", str(straight), "--listen", f"tcp/127.0.0.1:{free_port()}", "--run-id",
                               run_id, "--runs-dir", str(tmp_path), "--no-plot", "--keep-going"], env,
                         ticking(tmp_path / run_id))
    assert wait_until(lambda: not pids_with(run_id), 10), "processes were left running"
    summary_file = tmp_path / run_id / "summary.json"
    assert summary_file.exists(), f"exit {code}: no summary; the terminal showed {text[-1500:]!r}"
    s = json.loads(summary_file.read_text())
    assert code == 130 and s["interrupted"] and s["processes_left"] == 0, s
    assert 2.0 <= s["sim_time_s"] < 40.0
    assert s["recording_missing"] == [] and s["recorded_ticks"], s  # the recording whole up to the last tick


CTRL_BACKSLASH = b"\x1c"  # the terminal sends SIGQUIT to its foreground process group


def typed(key: bytes, argv: list[str], env: dict, under_way, end_s: float = 60) -> tuple[int, bytes]:
    """argv run on a terminal as its session leader, key typed once under_way(what it showed) holds: the exit code
    and what the terminal showed."""
    term = Terminal("leader", argv, env)
    try:
        assert wait_until(lambda: under_way(term.text), 90), term.text[-2000:]
        os.write(term.master, key)
        code = term.proc.wait(end_s)
        time.sleep(0.3)  # the reader takes the last lines
        return code, term.text
    finally:
        term.close()


def test_ctrl_backslash_on_a_runs_terminal_ends_it_as_ctrl_c_does(vform, env, tmp_path, straight):
    """SIGQUIT's default ended the launcher at once (exit -3); its children went with it (PR_SET_PDEATHSIG), and the
    run folder held no summary."""
    run_id = f"quit-{os.getpid()}"
    code, text = typed(CTRL_BACKSLASH, [*vform, "run", str(straight), "--listen", f"tcp/127.0.0.1:{free_port()}",
                                        "--run-id", run_id, "--runs-dir", str(tmp_path), "--no-plot", "--keep-going"],
                       env, ticking(tmp_path / run_id))
    assert wait_until(lambda: not pids_with(run_id), 10), "processes were left running"
    summary_file = tmp_path / run_id / "summary.json"
    assert summary_file.exists(), f"exit {code}: no summary; the terminal showed {text[-1500:]!r}"
    s = json.loads(summary_file.read_text())
    assert code == 130 and s["interrupted"] and s["processes_left"] == 0, s
    assert 2.0 <= s["sim_time_s"] < 40.0 and s["recording_missing"] == [] and s["recorded_ticks"], s
    assert b"vform: stopping: the world writes its summary" in text, text[-1500:]
    assert re.search(rb"processes left +0", text), text[-1500:]


def test_ctrl_backslash_on_a_sims_terminal_keeps_its_plot(vform, env, tmp_path):
    png = tmp_path / "run.png"
    code, text = typed(CTRL_BACKSLASH, [*vform, "sim", "turn", "--plot", str(png)], env, lambda text: b"t=" in text)
    assert code == 130 and png.stat().st_size > 0, text[-1500:]
    assert b"vform: interrupted at t = " in text, text[-1500:]


@pytest.mark.parametrize("key", [b"\x03", CTRL_BACKSLASH], ids=["ctrl-c", "ctrl-backslash"])
def test_a_key_on_a_sweeps_terminal_stops_it_with_its_finished_runs_kept_and_no_traceback(vform, env, tmp_path, key):
    """The terminal's key reaches the sweep's workers and multiprocessing's resource tracker too. At Ctrl-\\ the
    tracker died, warning that resources might leak; at Ctrl-C, 2 times in 6, the pool's thread raised on a run
    the sweep had cancelled (InvalidStateError), its traceback on the terminal."""
    results = tmp_path / "r.jsonl"
    code, text = typed(key, [*vform, "stats", "obstacles", "--seeds", "30", "--results", str(results)], env,
                       lambda text: b"1/30 done" in text)
    said = text.decode(errors="replace")
    assert code == 130 and "vform: interrupted" in said, said[-1500:]
    assert "Traceback" not in said and "resource_tracker" not in said, said[-1500:]
    assert 1 <= len(results.read_text().splitlines()) < 30
    assert wait_until(lambda: not pids_with(str(results)), 10)  # its workers, orphaned, conftest would find

def test_a_sim_whose_terminal_hangs_up_writes_its_plot_and_recording(vform, env, tmp_path):
    rrd, png = tmp_path / "run.rrd", tmp_path / "run.png"
    code, text = hung_up("leader", [*vform, "sim", "turn", "--record", str(rrd), "--plot", str(png)], env,
                         lambda text: b"t=" in text)  # its progress line: under way
    assert code == 130 and png.stat().st_size > 0, text[-1500:]
    report = subprocess.run([*vform, "report", str(rrd), "--json"], capture_output=True, text=True, env=env)
    assert report.returncode == 0, report.stderr
    assert 0 < json.loads(report.stdout)["sim_time_s"] < 1500.0


def test_under_nohup_a_hung_up_run_goes_on_to_its_end(vform, env, tmp_path, straight):
    run_id = f"nohup-{os.getpid()}"
    code, _ = hung_up("nohup", [*vform, "run", str(straight), "--listen", f"tcp/127.0.0.1:{free_port()}", "--run-id",
                                run_id, "--runs-dir", str(tmp_path), "--no-plot", "--no-record", "--keep-going"], env,
                      ticking(tmp_path / run_id), end_s=120)
    s = json.loads((tmp_path / run_id / "summary.json").read_text())
    assert code == 0 and not s["interrupted"] and s["sim_time_s"] == pytest.approx(40.0), s
    assert not pids_with(run_id)


def test_a_terminal_that_takes_no_output_holds_no_realtime_clock(vform, env, tmp_path, straight):
    """Ctrl-S (XOFF) on a realtime run's terminal: the world's clock goes on to the run's end, its lines held until
    Ctrl-Q. Before, its progress line held its tick loop: from 2.0 s it got to 2.9 s simulated, then no further."""
    run_id = f"xoff-{os.getpid()}"
    term = Terminal("leader", [*vform, "run", str(straight), "--mode", "realtime", "--duration", "6", "--listen",
                               f"tcp/127.0.0.1:{free_port()}", "--run-id", run_id, "--runs-dir", str(tmp_path),
                               "--no-plot", "--no-record"], env)
    status = tmp_path / run_id / "status.json"
    try:
        assert wait_until(lambda: sim_status(status)[0] >= 2.0, 90), term.text[-2000:]
        os.write(term.master, b"\x13")  # Ctrl-S
        ended = wait_until(lambda: (tmp_path / run_id / "world-summary.json").exists(), 30)
        assert ended, f"the clock stopped at {sim_status(status)[0]} s simulated"
        assert b"processes left" not in term.text  # the terminal took nothing meanwhile: the summary was held
        os.write(term.master, b"\x11")  # Ctrl-Q
        assert term.proc.wait(60) == 0
        assert wait_until(lambda: b"processes left 0" in term.text, 10), term.text[-1500:]
    finally:
        term.close()
    assert not pids_with(run_id)


@pytest.mark.parametrize("part", ["router", "robots"])
def test_a_part_started_alone_ends_as_on_ctrl_c_when_its_terminal_hangs_up(vform, env, tmp_path, part):
    """A multi-host run's parts are started over SSH. A robot of `vform robots` writes to the same terminal."""
    run_id = f"hup-{part}-{os.getpid()}"  # in the robots' command lines, and a router's port in its own
    port = free_port()
    argv = {"router": [*vform, "router", "--listen", f"tcp/127.0.0.1:{port}"],
            "robots": [*vform, "robots", "0-2", "--runs-dir", str(tmp_path), "--", "--connect",
                       f"tcp/127.0.0.1:{port}", "--run-id", run_id, "--wait-world", "60"]}[part]
    said = {"router": b"Ctrl-C ends it", "robots": b"3 robot processes"}[part]
    code, text = hung_up("leader", argv, env, lambda text: said in text, end_s=30)
    assert code == {"router": 0, "robots": 130}[part], text[-1500:]
    assert not pids_with(run_id) and not pids_with(f"127.0.0.1:{port}")


def test_output_to_a_pipe_whose_reader_has_gone_is_dropped_and_the_process_goes_on(env, tmp_path):
    done = tmp_path / "done"
    code = ("import sys\nfrom agent.startup import outlast_the_terminal\noutlast_the_terminal()\n"
            "for i in range(2000):\n    print('x' * 100, flush=True)\n    print('y', file=sys.stderr, flush=True)\n"
            f"open({str(done)!r}, 'w').close()\n")
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env,
                         cwd=ROOT)
    p.stdout.readline()
    p.stdout.close()  # `vform run ... | head -1`
    p.stderr.close()
    assert p.wait(30) == 0 and done.exists()


def test_a_world_started_alone_writes_its_summary_when_its_terminal_hangs_up(vform, env, tmp_path, straight):
    """`host-a$ vform world ...` over `ssh -t`, its robots on another host (here: started apart, off the terminal)."""
    run_id, at = f"hup-world-{os.getpid()}", f"tcp/127.0.0.1:{free_port()}"
    out = tmp_path / "world-summary.json"
    robots = subprocess.Popen([*vform, "robots", "0-2", "--runs-dir", str(tmp_path), "--", "--connect", at,
                               "--run-id", run_id, "--wait-world", "60"], stderr=subprocess.DEVNULL, env=env)
    try:
        code, text = hung_up("leader", [*vform, "world", str(straight), "--listen", at, "--run-id", run_id,
                                        "--summary-out", str(out), "--status-out", str(tmp_path / "status.json"),
                                        "--run-past-formation"], env, ticking(tmp_path))
        assert robots.wait(30) == 0  # every robot ended with its world
    finally:
        if robots.poll() is None:
            robots.send_signal(signal.SIGINT)
            robots.wait(30)
    assert code == 130, text[-1500:]
    s = json.loads(out.read_text())
    assert s["interrupted"] and 2.0 <= s["sim_time_s"] < 40.0 and s["ended"] == "interrupted"
    assert not pids_with(run_id)


def test_a_logger_started_alone_ends_its_recording_whole_when_its_terminal_hangs_up(vform, env, tmp_path, straight):
    run_id, at = f"hup-logger-{os.getpid()}", f"tcp/127.0.0.1:{free_port()}"
    rrd, account = tmp_path / "demo.rrd", tmp_path / "recorded.json"
    world = subprocess.Popen([*vform, "world", str(straight), "--listen", at, "--run-id", run_id, "--wait-logger",
                              "--mode", "realtime", "--run-past-formation", "--quiet",
                              "--status-out", str(tmp_path / "status.json")], stderr=subprocess.DEVNULL, env=env,
                             cwd=tmp_path)
    robots = subprocess.Popen([*vform, "robots", "0-2", "--runs-dir", str(tmp_path), "--", "--connect", at,
                               "--run-id", run_id, "--wait-world", "60"], stderr=subprocess.DEVNULL, env=env)
    try:
        code, text = hung_up("leader", [*vform, "viz", "--connect", at, "--run-id", run_id, "--save", str(rrd),
                                        "--account", str(account), "--wait", "60"], env, ticking(tmp_path))
    finally:
        for p in (world, robots):
            p.send_signal(signal.SIGINT)
            p.wait(30)
    assert code == 0, text[-1500:]  # a logger stopped, as by Ctrl-C
    recorded = json.loads(account.read_text())
    report = subprocess.run([*vform, "report", str(rrd), "--json"], capture_output=True, text=True, env=env)
    assert report.returncode == 0, report.stderr
    r = json.loads(report.stdout)
    assert not r["cut_short"] and r["ticks"] == recorded["ticks"] > 10, (r, recorded)
    assert not pids_with(run_id)


def test_a_run_with_stderr_closed_runs_and_its_json_stays_alone_on_stdout(vform, env, tmp_path, straight):
    """`vform run ... 2>&-`: the world started with descriptor 2 closed too, and exited before tick 0 ("the world
    wrote no summary (it stopped before tick 0)", exit 3)."""
    run_id = f"closed-{os.getpid()}"
    out = subprocess.run(["sh", "-c", 'exec "$@" 2>&-', "sh", *vform, "run", str(straight), "--listen",
                          f"tcp/127.0.0.1:{free_port()}", "--run-id", run_id, "--runs-dir", str(tmp_path),
                          "--no-plot", "--json"], stdout=subprocess.PIPE, text=True, env=env, timeout=120)
    assert out.returncode == 0
    s = json.loads(out.stdout)  # one object, nothing meant for stderr beside it
    assert s["success"] and s["processes_left"] == 0 and s["recording_missing"] == []


@pytest.mark.parametrize("unbuffered", ["1", ""], ids=["unbuffered", "buffered"])
def test_stdout_that_cannot_be_written_is_said_in_a_line_not_a_traceback(vform, env, tmp_path, straight,
                                                                         unbuffered):
    """`--json > F` on a full disk. Buffered, as Python writes to a file unless told otherwise: its own flush at
    exit said "Exception ignored" with a traceback, and the exit code was 120."""
    with open("/dev/full", "w") as full:
        out = subprocess.run([*vform, "sim", str(straight), "--duration", "5", "--json"], stdout=full,
                             stderr=subprocess.PIPE, text=True, env={**env, "PYTHONUNBUFFERED": unbuffered},
                             timeout=60)
    assert out.returncode == 1, out.stderr
    assert out.stderr.startswith("vform: error: cannot write its output") and out.stderr.count("\n") == 1
    assert "No space left on device" in out.stderr

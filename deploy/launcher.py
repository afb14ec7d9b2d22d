"""vform run: the world, the logger and one OS process per robot; nothing outlives the run."""

from __future__ import annotations

import ctypes
import errno
import json
import os
import random
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Sequence
from contextlib import ExitStack
from dataclasses import replace
from pathlib import Path

from agent.access import OPEN, Access
from agent.startup import STACKS_SIGNAL, ending_signals
from deploy.capacity import check_capacity
from deploy.kill import handles, holding_run
from deploy.summary import unfired_faults
from viz.ticks import missing_ticks
from world.ending import note_ending
from world.faults import Fault, faults_to_json, take_due
from world.progress import stderr_behind
from world.scenario import ScenarioError, load_scenario

EXIT_OK, EXIT_WORLD_FAILED, EXIT_USAGE, EXIT_INTERRUPTED, EXIT_START_FAILED = 0, 3, 2, 130, 4
START_CHECK_S = 0.5  # how often the processes are looked at before tick 0, for one that has exited
# Robots run at a lower CPU priority than the world (the router) and the logger: while 201 robots start on
# two cores, the router must keep up with every link's keep-alives or it drops live robots (the lease in
# agent/transport.py). Children stay in the launcher's session: a session of its own is an autogroup of its
# own, against which nice does nothing. In realtime robots run SCHED_IDLE: at nice 19 the world's thread still
# waited for a core 63 % of the time while hundreds of robot threads woke, and its 10 Hz clock ran at half speed
ROBOT_NICE = 10
LOGGER_FINISH_S = 15.0  # how long a finished run waits for its logger to write the last ticks
# how long a stopped run waits for its world to write its summary and end: past it the world is killed (a launcher
# waited without end for a world that did not, once in a suite run; why it did not is not known)
WORLD_STOP_S = 30.0
STACKS_WAIT_S = 0.5  # for a world asked where it is stuck to write its threads' stacks (a few ms)
_PR_SET_PDEATHSIG = 1


def die_with_parent(parent_pid: int | None = None) -> None:
    """Ask Linux to SIGKILL this process when its parent dies (robots: between fork and exec, before any
    Zenoh session; stats workers: at start). With parent_pid, a parent already gone by then (it died between the
    fork and the ask: no signal will come) ends this process at once."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    except OSError:
        pass
    if parent_pid is not None and os.getppid() != parent_pid:
        os._exit(1)


def _threads(pid: int) -> list[str]:
    try:
        return os.listdir(f"/proc/{pid}/task")
    except OSError:  # gone meanwhile
        return []


def _set_policy(threads: list[str], policy: int) -> None:
    for tid in threads:
        try:
            os.sched_setscheduler(int(tid), policy, os.sched_param(0))
        except OSError:  # a thread gone meanwhile; or, back to SCHED_OTHER, not allowed (EPERM): see stop_all
            pass


def parse_tcp_endpoint(endpoint: str) -> tuple[str, int]:
    """(host, port) of a tcp/ or tls/ endpoint (TLS runs over a TCP port)."""
    if not endpoint.startswith(("tcp/", "tls/")):
        raise ScenarioError(f"--listen {endpoint!r}: only tcp/HOST:PORT and tls/HOST:PORT endpoints are supported")
    host, _, port = endpoint[4:].rpartition(":")
    try:
        number = int(port)
    except ValueError:
        raise ScenarioError(f"--listen {endpoint!r}: expected {endpoint[:3]}/HOST:PORT") from None
    if not 1 <= number <= 65535:  # 0 would be any port: the robots could not know which
        raise ScenarioError(f"--listen {endpoint!r}: the port must be 1..65535 (got {number})")
    return host.strip("[]"), number


def check_port_free(endpoint: str) -> None:
    host, port = parse_tcp_endpoint(endpoint)
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as sock:
        # as the router binds: connections of the last run lingering in TIME_WAIT do not block the port,
        # a listener does
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((host, port))
            sock.listen()
        except OSError as exc:
            raise ScenarioError(f"cannot listen on {endpoint}: {exc.strerror}{_why_not(exc)}") from None


def _why_not(exc: OSError) -> str:
    """What a failed bind means for the user, by its cause."""
    if isinstance(exc, socket.gaierror):
        return " (no such host: give an address or name of this machine, or 127.0.0.1)"
    if exc.errno == errno.EADDRNOTAVAIL:
        return " (not an address of this machine: give one of its own, or 0.0.0.0 for every one)"
    if exc.errno == errno.EACCES:
        return " (ports below 1024 need privileges: pick one above)"
    return " (another run or router uses it? pick another with --listen tcp/127.0.0.1:PORT)"


def ephemeral_ports() -> tuple[int, int]:
    """The kernel's range of local ports for outgoing connections (Linux's default where it cannot be read)."""
    try:
        low, high = map(int, Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split())
        return low, high
    except (OSError, ValueError):
        return 32768, 60999


def free_port(host: str = "127.0.0.1") -> int:
    """A port nobody listens on, for a run's world (tests, benchmarks, sweeps), outside the ephemeral range. A
    port bound to 0 comes from that range, from which every outgoing connection takes its local port too: a
    robot of another run connecting in the moment before the world listened took it ("Address already in use",
    once in a suite run)."""
    low, high = ephemeral_ports()
    span = (20000, low) if low - 20000 >= 2000 else (high + 1, 65536)
    pick = random.SystemRandom()
    for _ in range(200):
        port = pick.randrange(*span)
        with socket.socket() as sock:
            try:
                sock.bind((host, port))
            except OSError:  # taken
                continue
            return port
    with socket.socket() as sock:  # a range all but full: the kernel's choice
        sock.bind((host, 0))
        return sock.getsockname()[1]


def child_python() -> tuple[list[str], dict]:
    """How a run starts Python: without `site` (-S), given this interpreter's search path instead. Site's
    work is the .pth files, and the editable install's finder there imports pathlib and more: a robot's imports
    (`python -c "import agent.process"`) took 292 ms of CPU against 321 with site (means of 30), 201 times over
    on two cores."""
    here = str(Path(__file__).resolve().parent.parent)  # holds agent/, world/, viz/ (an editable install)
    paths = [p for p in sys.path if p and Path(p).is_dir()]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(dict.fromkeys([here, *paths])))
    # -P: not the current folder first on the path, where a folder of the user's named agent/ or world/ would win
    return [sys.executable, "-S", "-P"], env


class Swarm:
    """The child processes of one run."""

    def __init__(self, run_dir: Path, robots_idle: bool = False, run_id: str | None = None, about: dict | None = None):
        self.run_dir = run_dir
        self.about = about or {}  # in pids.json too, for vform ps: a vform run's scenario, seed and mode
        self.run_id = run_id or run_dir.name  # the robots' --run-id, by which vform kill knows them
        # robots run SCHED_IDLE once the run is under way (idle_robots): only on CPU time the world leaves
        self.robots_idle = robots_idle
        self.robots_are_idle = False
        self.to_idle: set[str] = set()  # robots started since (a respawn): idle once their session is open
        self.procs: dict[str, subprocess.Popen] = {}
        self.log = open(run_dir / "processes.log", "ab")
        self.started = 0
        self.hurry = False  # a second Ctrl-C: stop everyone at once, without the waits for a clean end
        self.python, self.env = child_python()

    def spawn(self, name: str, argv: list[str], inherit_stderr: bool = False, nice: int = 0) -> subprocess.Popen:
        parent = os.getpid()

        def before_exec():
            # a stats worker killed by Ctrl-C while it started a robot left that robot waiting 60 s for its world
            die_with_parent(parent)
            if nice:
                os.nice(nice)

        p = subprocess.Popen(
            [*self.python, *argv], env=self.env, stdin=subprocess.DEVNULL, stdout=self.log,
            stderr=None if inherit_stderr else self.log, process_group=0, preexec_fn=before_exec,  # see ROBOT_NICE
        )
        self.procs[name] = p
        self.started += 1
        self._write_pids()
        return p

    def spawn_robot(self, name: str, argv: list[str]) -> subprocess.Popen:
        p = self.spawn(name, argv, nice=ROBOT_NICE)
        if self.robots_are_idle:
            self.to_idle.add(name)
        return p

    def idle_robots(self) -> None:
        """Every thread of every robot to SCHED_IDLE (threads started later inherit it). Not before the run is
        under way: started idle, robots got no CPU at all while anything else kept the cores busy (a sweep
        beside the run, say), never came up, and the world gave up on them after 60 s. Robots started from
        now on (a respawn) go idle once they are up (idle_started)."""
        self.robots_are_idle = True
        for name, proc in self.procs.items():
            if name.startswith("robot-") and proc.poll() is None:
                _set_policy(_threads(proc.pid), os.SCHED_IDLE)

    def unidle_robots(self) -> None:
        """Every robot's threads back to the normal policy (where allowed: see stop_all), for the run's end."""
        self.to_idle.clear()
        if self.robots_are_idle:
            _set_policy([t for n in self.alive() if n.startswith("robot-") for t in _threads(self.procs[n].pid)],
                        os.SCHED_OTHER)

    def idle_started(self) -> None:
        """The robots started since idle_robots to SCHED_IDLE once their Zenoh session is open (a thread beside the
        main one): the imports before it, most of a robot's start, at nice 10 like the first robots'."""
        for name in list(self.to_idle):
            proc = self.procs[name]
            if proc.poll() is not None:
                self.to_idle.discard(name)
            elif len(threads := _threads(proc.pid)) > 1:
                _set_policy(threads, os.SCHED_IDLE)
                self.to_idle.discard(name)

    def _write_pids(self) -> None:
        """runs/<run_id>/pids.json: what `vform kill` signals (it checks each pid's command line first)."""
        pids = {n: p.pid for n, p in self.procs.items() if "-until-" not in n}
        tmp = self.run_dir / "pids.json.tmp"
        tmp.write_text(json.dumps({"launcher": os.getpid(), "run_id": self.run_id, "pids": pids, **self.about}))
        tmp.replace(self.run_dir / "pids.json")

    def wait_exit(self, name: str, timeout_s: float) -> None:
        """Give one process up to timeout_s to end on its own (none, once told to hurry)."""
        p = self.procs.get(name)
        deadline = time.monotonic() + timeout_s
        while p is not None and p.poll() is None and not self.hurry and time.monotonic() < deadline:
            time.sleep(0.05)

    def alive(self) -> list[str]:
        return [n for n, p in self.procs.items() if p.poll() is None]

    def stop_all(self, grace_s: float = 5.0) -> None:
        """SIGTERM everyone still running, then SIGKILL whoever is left after the grace period (at once, told to
        hurry). SCHED_IDLE robots are put back to the normal policy first, where Linux lets us (root, or an
        RLIMIT_NICE of 10 or more): beside other work they got no CPU to end by, and were killed 5 s on."""
        self.unidle_robots()
        for n in self.alive():
            self.procs[n].send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        while self.alive() and not self.hurry and time.monotonic() < deadline:
            time.sleep(0.05)
        for n in self.alive():
            self.procs[n].kill()
        for p in self.procs.values():
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                pass

    def close(self) -> None:
        self.log.close()


def sim_status(status: Path) -> tuple[float, bool, dict | None]:
    """(sim time, formed yet, the world's fault request or None) from the world's status file;
    (-1, False, None) before it is written."""
    try:
        d = json.loads(status.read_text())
        return float(d["time_s"]), bool(d.get("formed")), d.get("request")
    except (OSError, ValueError, KeyError):
        return -1.0, False, None


def _fire(f: Fault, swarm: Swarm, robots: int, rng: random.Random, robot_args, fired: list) -> None:
    if f.kind == "kill_random":
        live = [i for i in range(1, robots) if (p := swarm.procs.get(f"robot-{i}")) and p.poll() is None]
        for i in f.victims(live, rng):
            _fire(Fault("kill", f.time_s, i), swarm, robots, rng, robot_args, fired)
        return
    name = f"robot-{f.robot}"
    p = swarm.procs.get(name)
    if f.kind == "respawn":
        if p is not None:
            if p.poll() is None:
                p.kill()
                p.wait()
            swarm.procs[f"{name}-until-{f.time_s:g}s"] = p  # still reaped and reported
        swarm.spawn_robot(name, [*robot_args(f.robot), "--rejoin"])
    elif p is None or p.poll() is not None:
        print(f"vform: fault {f.kind} {f.robot}@{f.time_s:g}: robot {f.robot} is not running", file=sys.stderr)
        return
    else:
        os.kill(p.pid, {"kill": signal.SIGKILL, "stop": signal.SIGSTOP, "cont": signal.SIGCONT}[f.kind])
    # rounded as in-process: 148.2, not the world's 1482 * 0.1 = 148.20000000000002
    fired.append({"kind": f.kind, "robot": f.robot, "time_s": round(f.time_s, 3)})
    print(f"vform: t={f.time_s:g} s: {f.kind} robot {f.robot}", file=sys.stderr, flush=True)


def compile_bytecode(dirs: list[str] | None = None) -> None:
    """Write the bytecode of what the processes import (the agent, world and viz packages), before they start:
    a process only reads it, and with PYTHONDONTWRITEBYTECODE set (as on this machine and in CI) or a tree just
    edited each of 201 robots compiled the controller from source: about 0.05 s of the 0.4 s of CPU its
    start-up takes (`/usr/bin/time python -c "import agent.process"` with and without agent/__pycache__)."""
    import compileall

    if dirs is None:
        import agent
        import viz
        import world

        dirs = [pkg.__path__[0] for pkg in (agent, world, viz)]
    for d in dirs:
        compileall.compile_dir(d, quiet=2)  # unchanged files are only checked; unwritable ones skipped


# what a vform run writes in its folder, beside processes.log (appended to) and pids.json (written as it starts). A
# run id given again writes over its last run, and nothing of that run may stand for this one's: a run whose world
# wrote no summary (robot 0 killed before tick 0) had the last run's taken for its own (success, formed at 136.2 s),
# its plot drawn from the last run's trail; and a run without --csv left the last one's trajectory.csv beside its own
RUN_OUTPUTS = ("status.json", "world-summary.json", "trail.npz", "trajectory.csv", "run.rrd", "recorded.json",
               "summary.json", "trajectories.png")


def clear_last_run(run_dir: Path) -> None:
    """Remove what a run before, under this run id, wrote in run_dir (RUN_OUTPUTS); a ScenarioError naming what
    could not be removed."""
    for name in RUN_OUTPUTS:
        try:
            (run_dir / name).unlink(missing_ok=True)
        except OSError as exc:
            raise ScenarioError(f"cannot remove {run_dir / name}, of the last run under this run id: "
                                f"{exc.strerror}") from None


def launch(scenario: str, robots: int, seed: int, mode: str, listen: str, run_id: str | None, radius: float | None,
           duration: float | None, record: bool, runs_dir: str = "runs", plot: bool = True,
           extra_world_args: list[str] | None = None, on_started=None,
           faults: list[Fault] = (), keep_going: bool = False, csv: bool = False,
           live: str | None = None, command: str | None = None, access: Access = OPEN,
           variant: str = "default", settings: Sequence[str] = (), channel: Sequence[str] = (),
           time_limit: float | None = None) -> tuple[int, dict]:
    try:
        time_limit_s = time_limit or load_scenario(scenario).time_limit_s  # for a summary the world did not write
        check_capacity(robots, scenario)
        access.check_endpoints([listen], "--listen")
        for i in range(robots):  # each its own certificate and sign-in line, or the world's: else it would not start
            access.for_robot(i)
        if record:
            access.for_logger()
    except ValueError as exc:
        raise ScenarioError(str(exc)) from None
    check_port_free(listen)
    if live and not record:
        raise ScenarioError(f"--live {live} streams the recording: not with --no-record")
    if live:
        from viz.live import require_viewer

        require_viewer(live)
    run_id = run_id or time.strftime("%Y%m%d-%H%M%S") + f"-{os.getpid()}"
    run_dir = Path(runs_dir) / run_id
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ScenarioError(f"cannot make the run folder {run_dir}: {exc.strerror}") from None
    # the lock up to the summary written: a launch of the same run id is refused; the signal handlers up to the plot
    # drawn: a Ctrl-C while the summary or the plot is written is noted, not raised (it lost them)
    with holding_run(run_dir, run_id), ExitStack() as handlers:
        clear_last_run(run_dir)
        swarm = Swarm(run_dir, robots_idle=mode == "realtime", about={"scenario": scenario, "seed": seed, "mode": mode})
        interrupted = []

        def on_signal(signum, frame):
            interrupted.append(signum)
            w = swarm.procs.get("world")
            if len(interrupted) > 1:  # a second: at once, the world's summary lost
                swarm.hurry = True
                if w is not None and w.poll() is None:
                    w.kill()
            elif w is not None and w.poll() is None:
                w.send_signal(signal.SIGTERM)  # the world writes its summary, then we stop the rest

        handlers.enter_context(ending_signals(on_signal))
        handlers.enter_context(stderr_behind())  # its lines on a terminal that takes none (Ctrl-S) hold no fault
        connect = listen.replace("0.0.0.0", "127.0.0.1")
        world_args = ["-m", "world", scenario, "--seed", str(seed), "--listen", listen, "--run-id", run_id,
                      "--mode", mode, "--no-join-hint", "--summary-out", str(run_dir / "world-summary.json"),
                      "--trail-out", str(run_dir / "trail.npz"), "--variant", variant,
                      *(a for c in channel for a in ("--channel", c)), *(a for s in settings for a in ("--set", s)),
                      *(extra_world_args or [])]
        if radius is not None:
            world_args += ["--radius", str(radius)]
        if duration is not None:
            world_args += ["--duration", str(duration)]
        if time_limit is not None:
            world_args += ["--time-limit", str(time_limit)]
        signed = access.args()  # the world's router takes only who signs in, and with TLS who shows a certificate
        world_args += signed
        status = run_dir / "status.json"  # sim time, for the fault schedule and `vform kill`
        world_args += ["--status-out", str(status)]
        if csv:
            world_args += ["--csv-out", str(run_dir / "trajectory.csv")]
        if faults or keep_going:
            world_args += ["--run-past-formation"]
        if faults and mode == "lockstep":
            # the world holds its clock at each fault until the robots' liveliness shows it done, so the fault
            # takes effect at the tick it is due, as in-process; it asks for each in the status file
            world_args += ["--faults", faults_to_json(faults)]

        def robot_args(i: int) -> list[str]:
            # a robot waits for the world as long as the world waits for it (python -m world's --wait-robots),
            # not its default 10 s: 201 robots starting on two cores are slow (once, robot 81 never came up)
            return ["-m", "agent", "--id", str(i), "--connect", connect, "--run-id", run_id, "--wait-world", "60",
                    *signed]

        pending = list(faults)
        fired: list = []
        rng = random.Random(seed)
        code = EXIT_OK
        summary = None
        start_failed = None  # what became of a robot or the logger that exited before tick 0
        try:
            if record:
                logger_instance = random.getrandbits(62)  # for the world to know which logger SIGUSR1 speaks of
                world_args += ["--wait-logger", "--own-logger", str(logger_instance)]
            compile_bytecode()
            world = swarm.spawn("world", world_args, inherit_stderr=True)
            if record:
                swarm.spawn("logger", ["-m", "viz", "--connect", connect, "--run-id", run_id,
                                       "--save", str(run_dir / "run.rrd"), "--account", str(run_dir / "recorded.json"),
                                       "--instance", str(logger_instance),
                                       *(["--live", live] if live else []), *signed])
            if interrupted:  # a signal before the world was there for on_signal to pass on: it waited 60 s for robots
                world.send_signal(signal.SIGTERM)
            else:
                print(f"vform: run {run_id}: starting {robots} robot processes", file=sys.stderr, flush=True)
            for i in range(robots):
                if interrupted or world.poll() is not None:
                    break
                swarm.spawn_robot(f"robot-{i}", robot_args(i))
            if on_started is not None:
                on_started(swarm)
            handled = 0
            logger = swarm.procs.get("logger")  # None, unrecorded
            dead_at_start, next_check = None, 0.0
            stop_by = None  # when a world told to stop is killed
            while world.poll() is None:
                time.sleep(0.02)
                if interrupted and stop_by is None:  # said here: a print in the handler may land inside another
                    stop_by = time.monotonic() + WORLD_STOP_S
                    swarm.unidle_robots()  # the world's last frames and its end reach robots that can run
                    print("vform: stopping: the world writes its summary (Ctrl-C again to stop at once)",
                          file=sys.stderr, flush=True)
                elif stop_by is not None and time.monotonic() > stop_by:
                    askable = handles(world.pid, STACKS_SIGNAL)  # else the signal's default would end it
                    where = "; where it was, its threads' stacks:" if askable else ""
                    print(f"vform: the world did not end within {WORLD_STOP_S:g} s of the stop: killed{where}",
                          file=sys.stderr, flush=True)
                    if askable:
                        world.send_signal(STACKS_SIGNAL)
                        time.sleep(STACKS_WAIT_S)
                    world.kill()
                    world.wait()
                    break
                if not status.exists() and not interrupted and time.monotonic() > next_check:
                    # the world would wait its 60 s for a robot or logger whose process has exited (nobody takes its
                    # place), saying "waiting for robots: 7/7 alive" meanwhile for a logger
                    next_check = time.monotonic() + START_CHECK_S
                    dead_at_start = next((n for n, p in swarm.procs.items() if n != "world" and p.poll() is not None),
                                         None)
                    if dead_at_start is not None and world.poll() is None:  # else the world's failure is the story
                        break
                    dead_at_start = None
                if swarm.robots_idle and not swarm.robots_are_idle and status.exists():  # tick 0 served: all are up
                    swarm.idle_robots()
                if swarm.to_idle:
                    swarm.idle_started()
                if logger is not None and logger.poll() is not None and status.exists():
                    # the world would keep its router up for a logger that cannot answer (a dead one's token is gone as
                    # a hung one's, which it waits for): told, it waits for the others alone (--own-logger names this
                    # one). It has its SIGUSR1 handler once it writes its status
                    logger = None  # said once
                    world.send_signal(signal.SIGUSR1)
                if pending and not interrupted:
                    now, formed, request = sim_status(status)
                    if mode == "lockstep":
                        if request is not None and request["seq"] > handled:
                            handled = request["seq"]
                            for i in request["robots"]:
                                _fire(Fault(request["kind"], now, int(i)), swarm, robots, rng, robot_args, fired)
                        continue
                    while (f := take_due(pending, now, formed)) is not None:
                        # at the sim time it is carried out (a fault at formed has none of its own: it said inf)
                        _fire(replace(f, time_s=now), swarm, robots, rng, robot_args, fired)
            rc = world.returncode
            if dead_at_start is not None:
                code = EXIT_START_FAILED
                start_failed = _who_ended(dead_at_start, swarm.procs[dead_at_start].returncode)
                print(f"vform: {start_failed} before the run started; see {run_dir / 'processes.log'}", file=sys.stderr)
            elif (code := run_code(rc, bool(interrupted))) == EXIT_WORLD_FAILED:
                print(f"vform: the world process failed (exit code {rc}); see {run_dir / 'processes.log'}",
                      file=sys.stderr)
        finally:
            if (run_dir / "world-summary.json").exists():
                # the world ran and ended: the logger ends once it has written the last ticks (SIGTERMed at once,
                # it dropped those still queued)
                swarm.wait_exit("logger", LOGGER_FINISH_S)
            swarm.stop_all()
            left = len(swarm.alive())
            swarm.close()
        summary = world_summary(run_dir / "world-summary.json")
        wrote = summary is not None
        # none: ended before tick 0 (Ctrl-C during start-up), or a world that failed: still say so, and what was reaped
        if not wrote:
            summary = _fallback_summary(scenario, seed, robots, mode, code, status, swarm.procs["world"].returncode
                                        if "world" in swarm.procs else None)
            if start_failed is not None:
                summary["error"] = f"{start_failed} before tick 0"
            note_ending(summary, time_limit_s, duration, bool(faults) or keep_going)  # the world's says it
        if record and wrote:
            summary.update(recording_account(run_dir / "recorded.json", summary["ticks"]))
        if wrote:
            summary["faults_unfired"] = unfired_faults(faults, summary)
        if command:
            summary["command"] = command
        summary.update(processes_started=swarm.started, processes_left=left, run_dir=str(run_dir), faults=fired,
                       robot_exit_codes={n: p.returncode for n, p in swarm.procs.items() if n.startswith("robot")
                                         and p.returncode not in (0, 4, -15)})
        written = run_dir / "summary.json"
        try:
            written.write_text(json.dumps(summary, indent=1))
            if plot and wrote and (run_dir / "trail.npz").exists():
                written = run_dir / "trajectories.png"
                _plot(run_dir, scenario, radius)
        except OSError as exc:  # a full disk: the summary is still printed, and says what was not written
            summary["error"] = f"cannot write {written}: {exc.strerror}"
            print(f"vform: error: {summary['error']}", file=sys.stderr)
            code = code or EXIT_WORLD_FAILED
        return code, summary


def run_code(world_rc: int, interrupted: bool) -> int:
    """The launch's exit code from its world's: a signal counts unless the world had run to its end before it
    heard (a Ctrl-C while it wrote its summary, which says it was not interrupted: 0, as that summary)."""
    if world_rc == EXIT_INTERRUPTED or (interrupted and world_rc != 0):
        return EXIT_INTERRUPTED
    return EXIT_OK if world_rc == 0 else EXIT_WORLD_FAILED


def world_summary(path: Path) -> dict | None:
    """The summary the world wrote, None if it wrote none or one cut short: a world out of disk space, or killed
    (a second Ctrl-C) as it wrote, left part of one, and the launcher failed on it with a traceback."""
    try:
        summary = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return summary if isinstance(summary, dict) else None


def recording_account(path: Path, last_tick: int) -> dict:
    """What the recording holds of ticks 0..last_tick, from the logger's account (none if it did not finish).
    A logger hung longer than the router's lease is dropped by its own session on waking, with what was queued
    for it: the run is fine, its recording is not, and the summary must say so. With --live, why the live stream
    was left (its viewer took nothing), if it was."""
    try:
        acc = json.loads(path.read_text())
    except (OSError, ValueError):
        return {"recorded_ticks": None, "recording_missing": None}
    return {"recorded_ticks": acc["ticks"], "recording_missing": missing_ticks(acc["ranges"], last_tick),
            **({"live_left": acc["live_left"]} if acc.get("live_left") else {})}


def _who_ended(name: str, returncode: int) -> str:
    """'robot 3 exited (exit code 2)', 'the logger was killed by SIGKILL', of a process of the swarm."""
    who = f"the {name}" if name in ("logger", "world") else name.replace("-", " ")
    if returncode >= 0:
        return f"{who} exited (exit code {returncode})"
    try:
        return f"{who} was killed by {signal.Signals(-returncode).name}"
    except ValueError:
        return f"{who} was killed by signal {-returncode}"


def _fallback_summary(scenario: str, seed: int, robots: int, mode: str, code: int, status: Path,
                      world_rc: int | None) -> dict:
    """The summary of a run whose world wrote none: how far it got is in the world's status file (none
    before tick 0), and how its process ended (an interrupted run's exit code is 130 whatever the world's was)."""
    time_s = sim_status(status)[0]
    ended = "" if world_rc is None else f"; {_who_ended('world', world_rc)}"
    if code == EXIT_INTERRUPTED and time_s < 0:
        why = "interrupted before tick 0"
    elif time_s < 0:
        why = f"the world wrote no summary (it stopped before tick 0{ended})"
    else:
        why = f"the world wrote no summary (it stopped at t = {time_s:.1f} s{ended})"
    return {"scenario": scenario, "seed": seed, "robots": robots, "mode": mode, "success": False,
            "formed_at_s": None, "sim_time_s": max(0.0, time_s),
            "interrupted": code == EXIT_INTERRUPTED, "error": why}


def _plot(run_dir: Path, scenario: str, radius: float | None) -> None:
    import numpy as np

    from viz.plot import plot_trajectories

    s = load_scenario(scenario)
    d = np.load(run_dir / "trail.npz")
    plot_trajectories(d["trail"], s, str(run_dir / "trajectories.png"), roles=d["roles"], targets=d["targets"],
                      alive=d["alive"])

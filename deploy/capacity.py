"""Whether this machine can hold a swarm of robot processes, asked before the first one starts. Unasked, `vform
robots 0-99999` (meant 0-99) started 4,300 robots in ten minutes, at a load of 129, before anything said no."""

from __future__ import annotations

from pathlib import Path

ROBOT_MIB = 20  # a running robot's PSS: 18.1 MiB measured by vform bench transport (201 robots), and a margin
ROBOT_THREADS = 5  # a robot's threads: its own and Zenoh's, one runtime (agent/transport.py ONE_ZENOH_RUNTIME)
# the in-process engine holds every pair of robots' offsets a tick: peak RSS of `vform sim` 105.5, 520 and 896 MB
# at 1,000, 3,000 and 4,000 robots (--radius 30, spread over 2 km) is 53 MB and 52.7 bytes a pair; with a margin
INPROC_BASE_MIB = 64
INPROC_PAIR_BYTES = 56
_GIB = 2**30


def _number(path: str) -> int | None:
    """An integer kept in a file of /proc or /sys; None for 'max', or a file this machine does not have."""
    try:
        return int(Path(path).read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None


def _meminfo_bytes(key: str) -> int | None:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            name, _, value = line.partition(":")
            if name == key:
                return int(value.split()[0]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def _headroom(limit: int | None, used: int | None) -> int | None:
    return None if limit is None or used is None else max(limit - used, 0)


def _least(*values: int | None) -> int | None:
    known = [v for v in values if v is not None]
    return min(known) if known else None


def memory_available() -> int | None:
    """Bytes that new processes may take: the kernel's MemAvailable, or less under a cgroup (v2) memory limit."""
    return _least(_meminfo_bytes("MemAvailable"),
                  _headroom(_number("/sys/fs/cgroup/memory.max"), _number("/sys/fs/cgroup/memory.current")))


def tasks_available() -> int | None:
    """Threads that may still start: under the kernel's limits and a cgroup (v2) pids limit."""
    try:
        running = int(Path("/proc/loadavg").read_text().split()[3].split("/")[1])  # every thread on the machine
    except (OSError, ValueError, IndexError):
        return None
    return _least(_headroom(_number("/proc/sys/kernel/threads-max"), running),
                  _headroom(_number("/proc/sys/kernel/pid_max"), running),
                  _headroom(_number("/sys/fs/cgroup/pids.max"), _number("/sys/fs/cgroup/pids.current")))


SPREAD = "start fewer here, and the rest on other machines (vform robots; README: several machines)"


def check_capacity(robots: int, what: str, hint: str = SPREAD, memory_bytes: int | None = None,
                   tasks: int | None = None) -> None:
    """Raise ValueError, saying why, naming what asked (a scenario, the ids given) and what to do (hint), if robots
    robot processes would not fit in this machine's free memory or its limit of threads. memory_bytes and tasks:
    what is free, by default read from the machine (unknown: not checked)."""
    memory_bytes = memory_available() if memory_bytes is None else memory_bytes
    tasks = tasks_available() if tasks is None else tasks
    need = robots * ROBOT_MIB * 2**20
    if memory_bytes is not None and need > memory_bytes:
        raise ValueError(f"{what}: {robots} robot processes need about {need / _GIB:.1f} GiB of memory "
                         f"({ROBOT_MIB} MiB each), and this machine has {memory_bytes / _GIB:.1f} GiB free: {hint}")
    if tasks is not None and robots * ROBOT_THREADS > tasks:
        raise ValueError(f"{what}: {robots} robot processes need {robots * ROBOT_THREADS} threads "
                         f"({ROBOT_THREADS} each), and this machine can start {tasks} more: {hint}")


def check_inproc_capacity(robots: int, what: str, runs: int = 1, hint: str = "give fewer robots",
                          memory_bytes: int | None = None) -> None:
    """Raise ValueError, saying why, if runs in-process runs of robots robots at once would not fit in this
    machine's free memory (memory_bytes, by default read from the machine; unknown: not checked). Unasked, a
    scenario of 100,000 robots ran until the kernel's OOM killer ended it."""
    memory_bytes = memory_available() if memory_bytes is None else memory_bytes
    need = runs * (INPROC_BASE_MIB * 2**20 + robots * robots * INPROC_PAIR_BYTES)
    if memory_bytes is not None and need > memory_bytes:
        each = f"{runs} in-process runs at once of {robots} robots" if runs > 1 else f"{robots} robots in one process"
        raise ValueError(f"{what}: {each} need about {need / _GIB:.1f} GiB of memory "
                         f"({INPROC_PAIR_BYTES} bytes for each pair of robots in a run), and this machine has "
                         f"{memory_bytes / _GIB:.1f} GiB free: {hint}")

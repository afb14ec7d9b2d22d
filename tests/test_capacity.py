"""A swarm too big for this machine is refused before its first robot starts (deploy/capacity.py)."""

import subprocess

import pytest

from deploy.capacity import (
    INPROC_BASE_MIB,
    INPROC_PAIR_BYTES,
    ROBOT_MIB,
    ROBOT_THREADS,
    check_capacity,
    check_inproc_capacity,
    memory_available,
    tasks_available,
)
from deploy.launcher import free_port


def test_robots_beyond_the_free_memory_or_threads_are_refused_saying_what_they_need():
    gib = 2**30
    check_capacity(100, "x", memory_bytes=100 * ROBOT_MIB * 2**20, tasks=100 * ROBOT_THREADS)  # just fits
    with pytest.raises(ValueError, match=r"big.toml: 1000 robot processes need about 19.5 GiB of memory "
                                         r"\(20 MiB each\), and this machine has 4.0 GiB free: start fewer"):
        check_capacity(1000, "big.toml", memory_bytes=4 * gib, tasks=10**6)
    with pytest.raises(ValueError, match=r"IDS: 101 robot processes need 505 threads \(5 each\), and this machine "
                                         r"can start 500 more"):
        check_capacity(101, "IDS", memory_bytes=64 * gib, tasks=500)
    with pytest.raises(ValueError, match=r"more: give fewer --workers$"):
        check_capacity(101, "--workers 1", "give fewer --workers", memory_bytes=64 * gib, tasks=500)


def test_this_machine_s_free_memory_and_threads_are_read():
    memory, tasks = memory_available(), tasks_available()
    assert memory is not None and 2**28 < memory  # Linux: /proc/meminfo; more than 256 MiB free to run the tests
    assert tasks is not None and 1000 < tasks


def test_vform_run_of_a_scenario_too_big_for_the_machine_starts_nothing(vform, env, tmp_path):
    """Two million robots: about 38,000 GiB. The scenario file has no bound on its robots."""
    scen = tmp_path / "huge.toml"
    with open(scen, "w") as f:
        subprocess.run([*vform, "scenarios", "--show", "obstacles"], stdout=f, check=True, env=env, timeout=60)
    scen.write_text(scen.read_text().replace("robots = 7\n", "robots = 2000000\n"))
    runs = tmp_path / "runs"
    out = subprocess.run([*vform, "run", str(scen), "--runs-dir", str(runs), "--listen",
                          f"tcp/127.0.0.1:{free_port()}"], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 2, out.stderr
    assert f"vform: error: {scen}: 2000000 robot processes need about 39062.5 GiB of memory" in out.stderr
    assert not runs.exists()  # nothing started, no run folder
    out = subprocess.run([*vform, "stats", "large", "--mode", "lockstep", "--workers", "100000", "--results",
                          str(tmp_path / "r.jsonl")], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 2, out.stderr  # a run of 201 robots on each of the workers at once
    assert "vform: error: --workers 100000 --mode lockstep: 20100000 robot processes need about" in out.stderr
    assert out.stderr.rstrip().endswith("free: give fewer --workers") and not (tmp_path / "r.jsonl").exists()


def test_an_in_process_run_beyond_the_free_memory_is_refused_saying_what_it_needs():
    """The in-process engine holds every pair of robots' offsets: about 56 bytes a pair."""
    gib = 2**30
    check_inproc_capacity(4000, "x", memory_bytes=INPROC_BASE_MIB * 2**20 + 4000**2 * INPROC_PAIR_BYTES)  # fits
    with pytest.raises(ValueError, match=r"big.toml: 20000 robots in one process need about 20.9 GiB of memory "
                                         r"\(56 bytes for each pair of robots in a run\), and this machine has 16.0 "
                                         r"GiB free: give fewer robots$"):
        check_inproc_capacity(20000, "big.toml", memory_bytes=16 * gib)
    with pytest.raises(ValueError, match=r"--workers 2: 2 in-process runs at once of 15000 robots need about 23.6 "
                                         r"GiB"):
        check_inproc_capacity(15000, "--workers 2", runs=2, memory_bytes=16 * gib)


def test_vform_sim_and_stats_of_a_scenario_too_big_for_the_machine_run_nothing(vform, env, tmp_path):
    """100,000 robots in-process: about 520 GiB, and the sim ran until the OOM killer ended it."""
    scen = tmp_path / "huge.toml"
    with open(scen, "w") as f:
        subprocess.run([*vform, "scenarios", "--show", "obstacles"], stdout=f, check=True, env=env, timeout=60)
    scen.write_text(scen.read_text().replace("robots = 7\n", "robots = 100000\n"))
    out = subprocess.run([*vform, "sim", str(scen), "--csv", str(tmp_path / "t.csv")], capture_output=True,
                         text=True, env=env, timeout=120)
    assert out.returncode == 2, out.stderr
    assert out.stderr.startswith(f"vform: error: {scen}: 100000 robots in one process need about 521.6 GiB"), \
        out.stderr
    assert not (tmp_path / "t.csv").exists()
    out = subprocess.run([*vform, "stats", str(scen), "--seeds", "1", "--results", str(tmp_path / "r.jsonl")],
                         capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 2, out.stderr
    assert "vform: error: --workers 2: 2 in-process runs at once of 100000 robots need about 1043.2 GiB" in out.stderr
    assert not (tmp_path / "r.jsonl").exists()

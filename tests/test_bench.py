"""The bench's CPU accounting, on hand-worked samples (the bench itself is a command, not a test)."""

import pytest

from deploy.bench import cpu_per_tick


def test_cpu_per_tick_by_hand():
    # 10 simulated seconds = 100 ticks; 200 robots used 40 CPU s (2 ms each a tick), the world 2 s (20 ms);
    # on 2 cores a tick needs (200 * 2 + 20) / 2 = 210 ms of wall time at least: 100 / 210 real time
    got = cpu_per_tick({"first": (1.0, 10.0, 2.0, 200), "last": (11.0, 50.0, 4.0, 200)}, 0.1, 2)
    assert got == {"robot_cpu_ms_per_tick": 2.0, "world_cpu_ms_per_tick": 20.0,
                   "cpu_bound_realtime_factor": pytest.approx(0.48)}


def test_a_busy_world_bounds_the_tick_alone():
    # robots nearly idle: the world's 50 ms a tick, which no other core can share, sets the bound
    got = cpu_per_tick({"first": (0.0, 0.0, 0.0, 10), "last": (10.0, 0.1, 5.0, 10)}, 0.1, 2)
    assert got["world_cpu_ms_per_tick"] == 50.0 and got["cpu_bound_realtime_factor"] == 2.0
    assert cpu_per_tick({"first": (3.0, 0.0, 0.0, 10), "last": (3.0, 0.0, 0.0, 10)}, 0.1, 2) == {}

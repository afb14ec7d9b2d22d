"""The human-readable run summary."""

from deploy.summary import format_summary
from world.engine import run_inproc
from world.scenario import load_scenario


def test_a_realtime_summary_says_how_many_commands_missed_their_tick():
    s, _ = run_inproc(load_scenario("obstacles"), 0, duration_s=1.0)
    assert "late commands" not in format_summary(s)  # in-process: no clock to miss
    s.update(mode="realtime", late_command_fraction=0.9933, latency_p50_ms=45.3, latency_p99_ms=87.5)
    assert "late commands  99.3 % missed their tick; sense to command p50 45 ms, p99 88 ms" in format_summary(s)

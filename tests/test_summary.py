"""What a run tells its user: the summary, its progress, the account of its recording, its warnings."""

import json
from array import array

import pytest

from agent.wire import Command
from deploy.launcher import recording_account, world_summary
from deploy.summary import format_summary
from viz.ticks import missing_ticks, tick_ranges
from world import progress
from world.ending import note_ending
from world.engine import run_inproc
from world.process import LatencyLog, LateWindow, latency_percentiles
from world.scenario import load_scenario


def test_a_realtime_summary_says_how_many_commands_missed_their_tick():
    s, _ = run_inproc(load_scenario("obstacles"), 0, duration_s=1.0)
    assert "late commands" not in format_summary(s)  # in-process: no clock to miss
    s.update(mode="realtime", late_command_fraction=0.9933, latency_p50_ms=45.3, latency_p99_ms=87.5)
    assert "late commands  99.3 % missed their tick; sense to command p50 45 ms, p99 88 ms" in format_summary(s)
    assert "never answered" not in format_summary({**s, "unanswered_frame_fraction": 0.0})
    assert "24.5 % of the frames never answered" in format_summary({**s, "unanswered_frame_fraction": 0.245})


def test_a_late_command_is_timed_at_the_deadline_it_is_in_by_and_each_command_once():
    """Tick 5's frames go out at 10.00 s. Robot 0 answers at 10.03 s, in by tick 5's deadline; robot 1's answer
    comes at 10.13 s, after it, and is timed at tick 6's: 130 ms, not left out. Robot 2 sent only a watchdog stop
    (tick -1), robot 3 nothing. At tick 7 the same commands are still the latest: not timed again."""
    log = LatencyLog()
    log.sent(5, 10.0)
    cmds = {0: (Command(5, 1.0, 0.0), 10.03), 2: (Command(-1, 0.0, 0.0), 10.05)}
    log.take(cmds, [0, 1, 2, 3])
    log.sent(6, 10.1)
    cmds[1] = (Command(5, 1.0, 0.0), 10.13)
    log.take(cmds, [0, 1, 2, 3])
    log.sent(7, 10.2)
    log.take(cmds, [0, 1, 2, 3])
    assert [round(ms, 6) for ms in log.ms] == [30.0, 130.0]
    cmds[0] = (Command(6, 1.0, 0.0), 10.14)  # robot 0's tick-6 answer, also in by tick 7's deadline
    log.take(cmds, [0, 1, 2, 3])
    assert round(log.ms[-1], 6) == 40.0 and len(log.ms) == 3
    for tick in range(8, 8 + LatencyLog.KEEP_TICKS):  # a command older than the ticks kept is not timed
        log.sent(tick, 10.0 + 0.1 * (tick - 5))
    log.take({4: (Command(7, 1.0, 0.0), 20.0)}, [4])
    assert len(log.ms) == 3 and len(log.sent_at) == LatencyLog.KEEP_TICKS


def test_latency_percentiles_of_1_to_100_ms_and_of_no_command():
    """numpy's linear interpolation: p50 of 1..100 is 50.5, p99 is 99.01; no command came: None, not NaN."""
    got = latency_percentiles(array("d", range(1, 101)))  # the world keeps its latencies in an array("d")
    assert got == {"latency_p50_ms": 50.5, "latency_p99_ms": 99.01}
    assert latency_percentiles(array("d")) == {"latency_p50_ms": None, "latency_p99_ms": None}
    assert json.dumps(latency_percentiles([]))  # JSON, as the summary is written


def test_the_ticks_a_recording_lacks_from_the_loggers_account(tmp_path):
    assert tick_ranges([5, 0, 1, 2, 6, 6]) == [[0, 2], [5, 6]]
    assert missing_ticks([[0, 2], [5, 6]], 9) == [[3, 4], [7, 9]]
    assert missing_ticks([[0, 9]], 9) == [] and missing_ticks([], 3) == [[0, 3]]
    assert missing_ticks([[2, 3]], 3) == [[0, 1]]
    acc = tmp_path / "recorded.json"
    acc.write_text(json.dumps({"ticks": 5, "ranges": tick_ranges([0, 1, 2, 5, 6])}))
    assert recording_account(acc, 6) == {"recorded_ticks": 5, "recording_missing": [[3, 4]]}
    # no account: the logger died before writing it; nothing is claimed about what the file holds
    assert recording_account(tmp_path / "none.json", 6) == {"recorded_ticks": None, "recording_missing": None}
    s, _ = run_inproc(load_scenario("obstacles"), 0, duration_s=1.0)
    s.update(recording_account(acc, s["ticks"]))
    assert "recorded       5 of 11 ticks" in format_summary(s)
    s.update(recording_account(tmp_path / "none.json", s["ticks"]))
    assert "recorded       ? (the logger gave no account)" in format_summary(s)


def test_progress_on_no_terminal_is_a_plain_line_each_period(capsys, monkeypatch):
    now = [100.0]
    monkeypatch.setattr(progress.time, "perf_counter", lambda: now[0])
    bar = progress.Progress("large seed 0", 2400.0, enabled=False)
    now[0] = 137.0
    bar.start()  # the world's robots are up, 37 s later: its wall time counts from here
    now[0] = 140.0
    bar.update(1.0, "in slot 3/200")  # less than a period since
    now[0] = 137.0 + progress.PLAIN_EVERY_S
    bar.update(540.0, "in slot 150/200")
    err = capsys.readouterr().err
    assert err == f"large seed 0: t = 540.0/2400 s simulated, {progress.PLAIN_EVERY_S:.0f} s wall, in slot 150/200\n"
    quiet = progress.Progress("q", 10.0, enabled=False, plain=False)
    tty = progress.Progress("t", 10.0, enabled=True)
    now[0] += 2 * progress.PLAIN_EVERY_S
    quiet.update(5.0)
    tty.update(5.0)
    err = capsys.readouterr().err
    assert "q:" not in err and "t: t =" not in err and err.startswith("\rt [")


def test_a_realtime_window_gives_its_late_fraction_at_its_end():
    w = LateWindow(ticks=3)
    assert w.add(7, 7) is None and w.add(7, 7) is None
    assert w.add(0, 6) == pytest.approx(14 / 20)  # dead robots are not expected
    assert [w.add(0, 7), w.add(1, 7), w.add(0, 0)] == [None, None, pytest.approx(1 / 14)]  # a fresh window


def test_a_summary_lists_the_runs_disturbances_with_their_re_formation():
    s, _ = run_inproc(load_scenario("obstacles"), 0, duration_s=1.0)
    assert "disturbances   " not in format_summary(s)
    s["disturbances"] = [{"kind": "died", "time_s": 40.0, "text": "robot 0 died (kill)", "time_to_reform_s": 25.7},
                         {"kind": "leader", "time_s": 44.9, "text": "robot 1 leads now (was 0)",
                          "time_to_reform_s": None}]
    text = format_summary(s)
    assert "  disturbances   40.0 s robot 0 died (kill): re-formed after 25.7 s\n" in text
    assert "\n                 44.9 s robot 1 leads now (was 0): not re-formed" in text


def test_writes_held_behind_a_terminal_that_takes_none_come_out_in_order_up_to_the_cap(monkeypatch):
    import io
    import threading

    class Stopped(io.BytesIO):  # a terminal after Ctrl-S: a write waits for Ctrl-Q
        def __init__(self):
            super().__init__()
            self.waiting, self.q = threading.Event(), threading.Event()

        def write(self, data):
            self.waiting.set()
            self.q.wait()
            return super().write(data)

    monkeypatch.setattr(progress, "HELD_WRITES", 50)
    under = Stopped()
    behind = progress._Behind(under)
    behind.write(b"0,")
    assert under.waiting.wait(10)  # the first is being written
    for i in range(1, 80):  # none of them waits
        behind.write(f"{i},".encode())
    under.q.set()
    behind.finish()
    assert under.getvalue().decode() == "".join(f"{i}," for i in range(51))  # the first and 50 held


def test_a_world_summary_cut_short_is_none_as_one_not_written(tmp_path):
    """A world out of disk space as it wrote its summary left part of it, and the launcher failed on it."""
    path = tmp_path / "world-summary.json"
    assert world_summary(path) is None
    path.write_text('{"scenario": "obstacles", "seed": 0, "ro')
    assert world_summary(path) is None
    path.write_text("")
    assert world_summary(path) is None
    path.write_text('{"scenario": "obstacles", "ticks": 3}')
    assert world_summary(path) == {"scenario": "obstacles", "ticks": 3}


def test_a_summary_says_why_the_run_ended_where_it_did():
    """A summary with success "no" did not say whether the run ran out of its time limit or was cut short by
    --duration; one that formed, whether it stopped there or (faults, --keep-going) went on past its formation."""
    def ended(sim_time_s, formed_at_s=None, duration_s=None, past=False, **more):
        s = {"sim_time_s": sim_time_s, "formed_at_s": formed_at_s, **more}
        note_ending(s, 180.0, duration_s, past)
        return s["ended"], s["time_limit_s"]

    assert ended(180.0) == ("time limit", 180.0)
    assert ended(146.2, formed_at_s=136.2) == ("formed", 180.0)
    assert ended(180.0, formed_at_s=136.2, past=True) == ("time limit", 180.0)  # on past it, to the end
    assert ended(20.0, duration_s=20.0) == ("duration", 180.0)
    assert ended(180.0, duration_s=200.0) == ("time limit", 180.0)  # the limit came first
    assert ended(180.0, formed_at_s=150.0, duration_s=180.0, past=True) == ("duration", 180.0)
    assert ended(33.3, interrupted=True) == ("interrupted", 180.0)
    assert ended(12.0, error="the world wrote no summary (it stopped at t = 12.0 s)") == (None, 180.0)
    s, _ = run_inproc(load_scenario("obstacles"), 0, duration_s=1.0)
    note_ending(s, 30.0, None, False)
    assert s["ended"] is None and "simulated      1.0 s in " in format_summary(s)  # stopped by none of them
    # its V as it was then: a run with faults formed, and at its time limit had none in slot, "success yes" above it
    assert f"in slot        {s['in_slot']}/6 followers at the end; left " in format_summary(s)
    for why, words in (("time limit", "1.0 s (to its time limit, 30 s) in "), ("duration", "1.0 s (to --duration) in "),
                       ("formed", "1.0 s (formed and held) in "), ("interrupted", "1.0 s (interrupted) in ")):
        assert f"simulated      {words}" in format_summary({**s, "ended": why}), why

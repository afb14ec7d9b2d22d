"""agent/process.py Steering: the robot's answer to each frame, given in the thread that delivers it. Publishers and
samples are stand-ins here (the logic around Zenoh); real runs: test_process_swarm.py."""

import queue
import threading
import time
from dataclasses import replace
from types import SimpleNamespace

import msgpack

from agent.codec import pack_observation, unpack_broadcast, unpack_command, unpack_frame
from agent.controller import initial_memory
from agent.leads_file import LeadsFile
from agent.process import Steering
from agent.wire import LEADER
from world.scenario import load_scenario
from world.step import BroadcastTable, WorldConfig, initial_state, sense


class _Pub:
    def __init__(self, sent: list, name: str, fail: bool = False):
        self.sent, self.name, self.fail = sent, name, fail

    def put(self, payload: bytes) -> None:
        if self.fail:
            raise RuntimeError("publisher undeclared")
        self.sent.append((self.name, payload))


def _sample(payload: bytes):
    return SimpleNamespace(payload=SimpleNamespace(to_bytes=lambda: payload))


INSTANCE = 42  # the robot process's, as its token names it: the world addresses its frames to it


def _frames(ticks: int, stamps=None, to: int | None = INSTANCE) -> list[bytes]:
    """Robot 1's sensor frames of obstacles, seed 0, ticks 0..ticks-1 of a swarm held still (stamps: realtime's
    (sent_s, due_s) of each), for the process instance to."""
    s = load_scenario("obstacles")
    cfg, state = WorldConfig.from_scenario(s), initial_state(s, 0)
    return [pack_observation(sense(replace(state, tick=k, time_s=k * s.params.dt_s), BroadcastTable(cfg.n), cfg)[1],
                             stamps[k] if stamps else None, to) for k in range(ticks)]


def _steering(fail: bool = False, leads: bool = False, lead: LeadsFile | None = None):
    s = load_scenario("obstacles")
    sent: list = []
    wake: queue.SimpleQueue = queue.SimpleQueue()
    steer = Steering(1, initial_memory(1, leads, 0), s.params, INSTANCE, _Pub(sent, "cmd", fail), _Pub(sent, "bcast"),
                     threading.Event(), wake, lead or LeadsFile(None, print))
    return steer, sent, wake


def test_each_new_frame_is_answered_broadcast_then_command_and_the_watchdog_told():
    steer, sent, _ = _steering()
    steer.stopped_wheels = True  # as the watchdog leaves it
    for raw in _frames(3):
        steer.on_frame(_sample(raw))
    assert [name for name, _ in sent] == ["bcast", "cmd"] * 3
    assert [unpack_command(p)[0].tick for name, p in sent if name == "cmd"] == [0, 1, 2]
    assert [unpack_broadcast(p)[0] for name, p in sent if name == "bcast"] == [0, 1, 2]
    assert steer.last_tick == 2 and steer.last_frame is not None and not steer.stopped_wheels


def test_garbage_and_duplicate_frames_are_counted_not_answered():
    steer, sent, wake = _steering()
    frames = _frames(3)
    for raw in (frames[1], b"\x00garbage", msgpack.packb({"tick": "x"}), frames[1], frames[2], frames[2]):
        steer.on_frame(_sample(raw))
    assert [unpack_command(p)[0].tick for name, p in sent if name == "cmd"] == [1, 2]
    assert (steer.bad_frames, steer.stale_frames, steer.restarted) == (2, 2, None) and wake.empty()


def test_an_older_frame_for_this_process_is_a_world_restarted_under_its_run_id():
    """The world sends each process each tick once, in order: a frame older than the last answered is a new
    world's, and the main loop is woken to say so and exit (answering none: they all looked like duplicates)."""
    steer, sent, wake = _steering()
    frames = _frames(3)
    for raw in (frames[2], frames[0], frames[1]):
        steer.on_frame(_sample(raw))
    assert steer.restarted == (2, 0) and wake.get_nowait() is None and wake.empty()  # woken once
    assert [unpack_command(p)[0].tick for name, p in sent if name == "cmd"] == [2] and steer.stale_frames == 2


def test_frames_for_another_process_or_for_none_are_counted_not_answered():
    """Only the world's frames for this very process are answered: one of the far future from elsewhere (a stray
    publisher, or the fuzz) made every later frame of the world look old, and the robot answered none again."""
    steer, sent, _ = _steering()
    future = _frames(1, to=INSTANCE + 1)[0].replace(b"\xa4tick\x00", b"\xa4tick\xcd\x03\xe8")  # tick 1000
    assert unpack_frame(future)[0].tick == 1000
    for raw in (_frames(1, to=None)[0], future, *_frames(3)):
        steer.on_frame(_sample(raw))
    assert [unpack_command(p)[0].tick for name, p in sent if name == "cmd"] == [0, 1, 2]
    assert (steer.foreign_frames, steer.stale_frames, steer.bad_frames) == (2, 0, 0)


def test_frames_for_one_other_process_on_end_say_this_one_was_replaced():
    """The world sends the id's frames to the process holding it: REPLACED_FRAMES on end for one other process, and
    none for this one, wake the main loop to exit. Frames for others at random (a stray publisher) or one for this
    process between them do not."""
    from agent.process import REPLACED_FRAMES

    steer, sent, wake = _steering()
    for k in range(REPLACED_FRAMES - 1):
        steer.on_frame(_sample(_frames(1, to=k)[0]))  # every one for another made-up process
    steer.on_frame(_sample(_frames(1)[0]))  # one for this process
    for _ in range(REPLACED_FRAMES - 1):
        steer.on_frame(_sample(_frames(1, to=7)[0]))
    assert steer.replaced_run == REPLACED_FRAMES - 1 and wake.empty()
    steer.on_frame(_sample(_frames(1, to=7)[0]))
    assert steer.replaced_run == REPLACED_FRAMES and steer.replaced_by == 7 and wake.get_nowait() is None
    assert len([name for name, _ in sent if name == "cmd"]) == 1


def test_a_realtime_frame_come_past_its_deadline_is_skipped_and_the_newer_one_answered():
    """Frames 1 and 2 waited while this robot was behind: 1 came past its deadline (a frame of the quickest transit
    first sets what on time is), 2 with time left. The watchdog hears the skipped one all the same."""
    now = time.perf_counter()
    stamps = [(now, now + 0.07), (now - 0.2, now - 0.13), (now - 0.1, now + 5.0)]
    steer, sent, _ = _steering()
    frames = _frames(3, stamps)
    steer.on_frame(_sample(frames[0]))
    heard = steer.last_frame
    steer.on_frame(_sample(frames[1]))
    assert steer.late_frames == 1 and steer.last_frame > heard and steer.last_tick == 0
    steer.on_frame(_sample(frames[2]))
    assert [unpack_command(p)[0].tick for name, p in sent if name == "cmd"] == [0, 2]
    assert steer.late_frames == 1 and steer.stale_frames == 0


def test_a_failed_decision_ends_the_robot_and_none_after_it_or_after_the_end_is_answered():
    steer, sent, wake = _steering(fail=True)
    frames = _frames(3)
    steer.on_frame(_sample(frames[0]))
    assert steer.error is not None and steer.error[0] == 0 and "publisher undeclared" in steer.error[1]
    assert wake.get_nowait() is None  # the main loop woken to say so and exit
    steer.on_frame(_sample(frames[1]))
    assert [name for name, _ in sent] == ["bcast"]  # nothing more once failed
    ending, sent2, _ = _steering(fail=True)
    ending.done = True  # the main thread is ending: a put that fails then is no failure, and none is made
    ending.on_frame(_sample(frames[0]))
    assert ending.error is None and sent2 == []


def test_the_warm_up_frames_take_a_robot_into_the_v_and_nothing_is_kept():
    """The made-up frames exercise what a run's first ticks do (parts, targets, the l-phi law), not only the
    search; warm_up's decisions are thrown away (the memory is frozen: its own is untouched)."""
    from agent.controller import decide, initial_memory
    from agent.params import ControllerParams
    from agent.warmup import WARMUP_TICKS, _frame, warm_up
    from agent.wire import LEFT, RIGHT, S3_FORM

    p = ControllerParams()
    memory = initial_memory(5, False, 0)
    warm_up(5, memory, p)
    assert memory == initial_memory(5, False, 0)
    m = memory
    for tick in range(WARMUP_TICKS):
        _, bc, m = decide(_frame(tick, 5, p), m, p)
    assert bc.role in (LEFT, RIGHT) and bc.target_id >= 0 and bc.state == S3_FORM
    warm_up(0, initial_memory(0, True, 0), p)  # the leader too


def test_python_m_agent_warmup_times_each_decision_it_is_asked_for():
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "agent.warmup", "--decisions", "5"], capture_output=True, text=True,
                         timeout=60, check=True).stdout.split()
    assert out[-1] == "ms" and len(out) == 6 and all(float(ms) > 0 for ms in out[:-1])


def test_a_robot_s_leads_file_is_there_while_its_broadcasts_say_it_leads(tmp_path):
    """vform kill leader on a host of vform robots only reads these files (the world's status is on its host)."""
    said: list[str] = []
    path = tmp_path / "robot-1.leads"
    path.touch()  # left by a robot before this one, killed while it led
    follower = LeadsFile(str(path), said.append)
    assert not path.exists()
    steer, sent, _ = _steering(lead=follower)
    steer.on_frame(_sample(_frames(1)[0]))
    assert sent and not path.exists()  # answered, as a follower
    leader = LeadsFile(str(path), said.append)
    steer, sent, _ = _steering(leads=True, lead=leader)
    steer.on_frame(_sample(_frames(1)[0]))
    assert unpack_broadcast(sent[0][1])[1].role == LEADER and path.exists()
    leader.set(False)  # it stopped leading, or it ends
    assert not path.exists() and not said
    nowhere = LeadsFile(str(tmp_path / "no-such-folder" / "robot-1.leads"), said.append)
    nowhere.set(True)
    nowhere.set(False)
    nowhere.set(True)
    assert len(said) == 1 and "cannot write" in said[0] and "no-such-folder" in said[0]  # said once, and on it goes

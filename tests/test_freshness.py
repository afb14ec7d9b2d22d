"""agent/freshness.py: a realtime frame that came past its tick's deadline, by the world's stamp on its own clock."""

from agent.freshness import FrameAge


def test_age_is_the_transit_over_the_least_one_seen():
    age = FrameAge()
    assert age.age_s(0.003) == 0.0  # the first frame sets the least transit
    assert abs(age.age_s(0.05) - 0.047) < 1e-12
    assert age.age_s(0.001) == 0.0  # a quicker one lowers it
    assert abs(age.age_s(0.021) - 0.020) < 1e-12


def test_a_frame_past_its_deadline_is_too_late_and_one_with_time_left_is_not():
    # sent at 10.0 s for a deadline at 10.072 s; the quickest transit 2 ms
    age = FrameAge()
    assert not age.too_late(10.002, 10.0, 10.072)
    assert not age.too_late(10.073, 10.0, 10.072)  # 71 ms over the quickest: 1 ms left
    assert age.too_late(10.075, 10.0, 10.072)  # 73 ms over it: past the deadline
    assert not age.too_late(10.102, 10.1, 10.172)  # the next one, on time


def test_another_machines_clock_offset_changes_nothing():
    frames = [(0.002, 0.0, 0.07), (0.15, 0.1, 0.17), (0.31, 0.2, 0.27), (0.303, 0.3, 0.37)]
    here, there = FrameAge(), FrameAge()
    same = [here.too_late(a, s, d) for a, s, d in frames]
    offset = [there.too_late(a + 5000.0, s, d) for a, s, d in frames]  # a robot's clock 5,000 s ahead
    assert same == offset == [False, False, True, False]


def test_a_world_behind_its_clock_is_answered_however_late_the_frame():
    """The deadline passed before the frame went out: skipping such frames froze every robot's command."""
    age = FrameAge()
    age.too_late(1.001, 1.0, 1.07)
    assert not age.too_late(5.0, 2.0, 1.9)


def test_a_bad_stamp_is_forgotten_within_two_windows():
    """A frame stamped far in the future makes every later one look late, until its window has gone by."""
    age = FrameAge(window_frames=4)
    assert not age.too_late(0.001, 1000.0, 1000.07)  # transit -999.999 s: the least now
    late = [age.too_late(t + 0.002, t, t + 0.07) for t in (0.1 * k for k in range(1, 10))]
    assert late[:7] == [True] * 7 and late[7:] == [False, False]

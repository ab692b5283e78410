import numpy as np
import pytest

from skills import Demo, InvalidArgument, segment
from skills.segment import gripper_events, summary


def demo_with(gripper, orientations=False):
    n = len(gripper)
    pos = np.cumsum(np.full((n, 3), 0.01), axis=0)
    q = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)) if orientations else None
    return Demo(pos, q, np.asarray(gripper, dtype=float), 0.05, "t")


def test_split_at_every_toggle_with_subgoals_at_toggle_frames():
    g = [-1] * 10 + [1] * 10 + [-1] * 10
    demo = demo_with(g, orientations=True)
    segs = segment(demo)
    assert [(s.start, s.end) for s in segs] == [(0, 10), (10, 20), (20, 29)]
    assert [s.gripper for s in segs] == [1.0, -1.0, 0.0]
    for s in segs:
        np.testing.assert_array_equal(s.subgoal, demo.positions[s.end])
        np.testing.assert_array_equal(s.orientation, demo.orientations[s.end])


def test_never_toggling_gripper_gives_one_segment_and_says_so():
    demo = demo_with([-1] * 12)
    segs = segment(demo)
    assert len(segs) == 1 and segs[0].end == 11 and segs[0].gripper == 0.0
    assert "never toggles" in summary(demo, segs)


def test_any_number_of_segments():
    g = ([-1] * 6 + [1] * 6) * 4
    assert len(segment(demo_with(g))) == 8


def test_short_flicker_is_noise_not_a_subgoal():
    g = [-1] * 10 + [1] * 2 + [-1] * 10 + [1] * 10
    assert gripper_events(np.array(g, dtype=float), min_hold=3) == [22]
    assert len(segment(demo_with(g), min_hold=3)) == 2
    assert gripper_events(np.array(g, dtype=float), min_hold=2) == [10, 12, 22]


def test_event_on_last_frame_ends_the_final_segment():
    g = [-1] * 10 + [1]
    segs = segment(demo_with(g))
    assert [(s.start, s.end, s.gripper) for s in segs] == [(0, 10, 1.0)]


def test_min_hold_must_be_positive():
    with pytest.raises(InvalidArgument):
        gripper_events(np.ones(5), min_hold=0)

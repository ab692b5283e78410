"""Extra subgoals where a segment loops (skills/loops.py)."""

from dataclasses import replace

import numpy as np
import pytest

from skills.fidelity import Fidelity
from skills.loops import hull_depth, monotone, split_loops, split_strayed
from skills.segment import Segment


def looping_path(wiggle=0.03, rise=0.05):
    """Out to (0.1, 0, 0), once around the start at 10 cm, then off to the goal."""
    out = np.linspace([0, 0, 0], [0.1, 0, 0], 10)
    t = np.linspace(0, 2 * np.pi, 60)[1:]
    circle = np.stack([0.1 * np.cos(t), 0.1 * np.sin(t), wiggle * np.sin(3 * t)], axis=1)
    leave = np.linspace([0.1, 0, 0], [0.3, 0.02, rise], 20)[1:]
    return np.concatenate([out, circle, leave])


def whole(positions, gripper=1.0):
    return [Segment(0, len(positions) - 1, positions[-1].copy(), None, gripper)]


def test_hull_depth_inside_and_outside():
    cube = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    assert abs(hull_depth(np.array([0.5, 0.5, 0.5]), cube, 0.01) - 0.5) < 1e-6
    assert hull_depth(np.array([2.0, 0.5, 0.5]), cube, 0.01) < 0
    square = cube[cube[:, 2] == 0]                  # flat: its inside is the square's inside
    assert abs(hull_depth(np.array([0.5, 0.3, 0.0]), square, 0.01) - 0.3) < 1e-6
    assert hull_depth(np.array([0.5, 0.3, 0.2]), square, 0.01) < 0       # off its plane
    assert hull_depth(np.array([0.2, 0.0, 0.0]), square[:2], 0.01) < 0.01  # on a segment's end region


@pytest.mark.parametrize("wiggle, rise", [(0.03, 0.05), (0.0, 0.0)])    # a 3-D loop, a flat one
def test_a_looping_segment_is_split_into_monotone_pieces(wiggle, rise):
    x = looping_path(wiggle, rise)
    assert not monotone(x, 0.003)
    pieces = split_loops(x, None, whole(x), 0.003)
    assert len(pieces) >= 2
    assert pieces[0].start == 0 and pieces[-1].end == len(x) - 1
    for a, b in zip(pieces, pieces[1:]):
        assert a.end == b.start and a.gripper == 0.0
        np.testing.assert_array_equal(a.subgoal, x[a.end])
    assert pieces[-1].gripper == 1.0
    for p in pieces:
        assert monotone(x[p.start:p.end + 1], 0.003)


def test_a_demo_that_does_not_loop_is_left_alone():
    s = np.linspace(0, 1, 80)[:, None]
    arch = np.concatenate([0.3 * s, 0.05 * s, 0.15 * np.sin(np.pi * s)], axis=1)   # lift, carry, lower
    arch += np.random.default_rng(0).normal(0, 0.001, arch.shape)                 # 1 mm tremor
    segments = whole(arch)
    assert split_loops(arch, None, segments, 0.003) == segments


def test_training_says_where_it_split():
    from skills import TrainConfig, learn
    from skills.demo import Demo

    x = looping_path()
    demo = Demo(positions=x, orientations=None, gripper=np.full(len(x), -1.0), dt=0.05, source="loop")
    trained = learn.train(demo, TrainConfig(epochs=30, certificate_points=10_000, select_snapshots=2))
    assert len(trained.segments) >= 2
    assert "extra subgoals at frames" in trained.summary and "loops" in trained.summary
    off = learn.train(demo, TrainConfig(epochs=30, select_snapshots=2, loop_margin=0.0, fidelity_splits=0))
    assert len(off.segments) == 1


def swing_out(n=120):
    """2-D: starts 10 cm from its goal, swings out to ~20 cm while turning 216 degrees, then
    turns in. No loop (hull-monotone), but V's roundness and rate bend the flow off it."""
    s = np.linspace(0, 1, n)
    r = (0.1 + 0.2 * np.sin(np.pi * s)) * (1 - s)
    return np.stack([r * np.cos(1.2 * np.pi * s), r * np.sin(1.2 * np.pi * s)], axis=1)


def strayed(at_fraction, deviation=0.05, reached=True):
    return Fidelity(deviation, deviation / 2, (0.0, 0.0), 0.0, at_fraction, reached, 0.0)


def test_a_segment_that_strayed_is_split_where_it_strayed_most():
    x = swing_out()
    seg = whole(x)
    (a, b) = split_strayed(x, None, seg, [strayed(0.5)], 0.02, 0.008)
    assert (a.start, a.end, b.start, b.end) == (0, 60, 60, 119)    # round(0.5 * 119)
    np.testing.assert_array_equal(a.subgoal, x[60])
    assert a.gripper == 0.0 and b.gripper == seg[0].gripper
    assert split_strayed(x, None, seg, [strayed(0.5, reached=False, deviation=0.01)], 0.02, 0.008) != seg
    for kept in (strayed(0.5, deviation=0.01),    # within tolerance
                 strayed(0.05),                   # a part shorter than END_SHARE of the segment
                 strayed(0.97)):
        assert split_strayed(x, None, seg, [kept], 0.02, 0.008) == seg
    assert split_strayed(x, None, seg, [strayed(0.5)], 0.02, 1.0) == seg    # the executor would switch at once


def test_training_splits_a_segment_its_flow_did_not_follow_and_says_so():
    from skills import TrainConfig, learn
    from skills.demo import Demo

    x = swing_out()
    demo = Demo(positions=x, orientations=None, gripper=np.full(len(x), -1.0), dt=0.05, source="swing")
    cfg = TrainConfig(epochs=1000, fidelity_splits=2)
    once = learn.train(demo, replace(cfg, fidelity_splits=0))
    assert len(once.segments) == 1 and once.fidelity[0].max_deviation_m > cfg.fidelity_tolerance
    split = learn.train(demo, cfg)
    assert len(split.segments) == 2 and "strayed" in split.summary
    assert all(f.within(cfg.fidelity_tolerance) for f in split.fidelity)
    first, second = split.segments
    assert 0 < first.end < len(x) - 1 and second.start == first.end and second.end == len(x) - 1
    bc = learn.train(demo, replace(cfg, method="bc-seg", epochs=200))      # no projection: nothing to split for
    assert len(bc.segments) == 1

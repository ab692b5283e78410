"""The evaluation's stall judge (tools/evaluate.py: Stall)."""

from types import SimpleNamespace

import numpy as np

from tools.evaluate import STALL_RADIUS, STALL_STEPS, Stall

SEGMENT = SimpleNamespace(subgoal=np.zeros(3), epsilon=0.008)
FAR = np.array([0.2, 0.0, 0.0])


def run(stall, positions, moving=True, pending=False):
    return [stall.update(x, SEGMENT, moving, pending) for x in positions]


def test_an_arm_held_still_far_from_its_subgoal_stalls_after_the_window():
    verdicts = run(Stall(0.01), [FAR] * (STALL_STEPS + 1))
    assert not any(verdicts[:STALL_STEPS]) and verdicts[STALL_STEPS]


def test_motion_beyond_the_radius_restarts_the_window():
    positions = [FAR] * (STALL_STEPS // 2) + [FAR + [2 * STALL_RADIUS, 0, 0]] * STALL_STEPS
    assert not any(run(Stall(0.01), positions))


def test_no_stall_near_the_subgoal_while_a_shove_is_due_or_outside_the_moving_phase():
    near = np.array([0.008 + 0.02, 0.0, 0.0])      # within eps + 3 sigma (1 cm) + margin
    assert not any(run(Stall(0.01), [near] * (3 * STALL_STEPS)))
    assert any(run(Stall(0.0), [near] * (3 * STALL_STEPS)))   # noise-free: the estimate is exact
    assert not any(run(Stall(0.01), [FAR] * (3 * STALL_STEPS), pending=True))
    assert not any(run(Stall(0.01), [FAR] * (3 * STALL_STEPS), moving=False))

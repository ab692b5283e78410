"""The driver's motion limits: every velocity sent is within v_max, a_max and j_max of the last,
a stream already within them passes unchanged, and a stop ramps down instead of stepping."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robots.mock.config import MockConfig
from robots.mock.driver import MockDriver
from robots.motion_limits import A_MAX, J_MAX, V_MAX, Motion, MotionLimits, limit
from robots.panda.config import PandaConfig

ARM = PandaConfig()
SLACK = 1 + 1e-6


def panda(rate_hz: float) -> MotionLimits:
    return MotionLimits.of(ARM.v_max, ARM.a_max, ARM.j_max, 1.0 / rate_hz)


def run(targets, limits: MotionLimits) -> np.ndarray:
    """The velocities sent for `targets`, from rest, with the rest velocity first."""
    motion, sent = Motion.rest(len(limits.v_max)), [np.zeros(len(limits.v_max))]
    for target in targets:
        motion = limit(np.asarray(target, dtype=float), motion, limits).motion
        sent.append(motion.velocity)
    return np.array(sent)


def assert_within(sent: np.ndarray, limits: MotionLimits) -> None:
    a = np.diff(sent, axis=0) / limits.dt
    jerk = np.diff(np.vstack([np.zeros(len(limits.v_max)), a]), axis=0) / limits.dt
    assert np.all(np.abs(sent) <= limits.v_max * SLACK)
    assert np.all(np.abs(a) <= limits.a_max * SLACK)
    assert np.all(np.abs(jerk) <= limits.j_max * SLACK)


held_targets = st.lists(  # piecewise-constant commands, as a controller's goals and stops are
    st.tuples(st.lists(st.floats(-0.9, 0.9), min_size=7, max_size=7), st.integers(1, 40)), min_size=1, max_size=6)


@settings(max_examples=60, deadline=None)
@given(rate=st.sampled_from([20.0, 100.0, 1000.0]), held=held_targets)
def test_every_velocity_sent_is_within_the_limits(rate, held):
    limits = panda(rate)
    targets = [np.array(fractions) * limits.v_max for fractions, n in held for _ in range(n)]
    assert_within(run(targets, limits), limits)


@settings(max_examples=60, deadline=None)
@given(rate=st.sampled_from([20.0, 100.0, 1000.0]), held=held_targets)
def test_a_stream_already_within_the_limits_passes_bit_for_bit(rate, held):
    limits = panda(rate)
    targets = [np.array(fractions) * limits.v_max for fractions, n in held for _ in range(n)]
    limited = run(targets, limits)[1:]
    np.testing.assert_array_equal(run(limited, limits)[1:], limited)


@pytest.mark.parametrize("rate", [20.0, 100.0, 1000.0])
def test_a_velocity_step_ramps_up_and_a_stop_ramps_down_without_overshoot(rate):
    limits, n = panda(rate), int(rate)
    top = limits.v_max * np.array([1, 1, -1, 1, 0.5, 0.1, 0])
    sent = run([top] * n + [np.zeros(7)] * n, limits)
    assert_within(sent, limits)
    np.testing.assert_array_equal(sent[n], top)          # reached within a second ...
    assert not sent[-1].any()                             # ... and stopped within the next
    direction = np.sign(top)
    assert np.all(sent * direction >= -1e-12) and np.all(sent * direction <= np.abs(top) + 1e-12)
    assert np.abs(sent[n + 1] - top).max() > 0            # the stop did not happen in one tick


def test_the_probes_step_is_limited_to_a_max_dt_and_named():
    limits = panda(20.0)
    out = limit(np.array([2.175, 0, 0, 0, 0, 0, 0]), Motion.rest(7), limits)
    assert out.motion.velocity[0] == pytest.approx(ARM.a_max[0] * 0.05)   # 0.75 rad/s, not 2.175
    assert out.bound == (A_MAX,)


def test_over_v_max_the_target_is_scaled_as_a_whole_first():
    limits = MotionLimits.of(ARM.v_max, (), (), 0.01)                      # no a_max/j_max known
    out = limit(np.array([10.0, 5.0, 0, 0, 0, 0, -1.0]), Motion.rest(7), limits)
    assert out.bound == (V_MAX,) and out.motion.velocity[0] == pytest.approx(ARM.v_max[0])
    np.testing.assert_allclose(out.motion.velocity / out.motion.velocity[0], [1, 0.5, 0, 0, 0, 0, -0.1])


def test_at_a_high_rate_the_jerk_limit_shapes_the_start():
    limits = panda(1000.0)
    first = limit(np.full(7, 1.0), Motion.rest(7), limits)
    np.testing.assert_allclose(first.motion.acceleration, limits.j_max * limits.dt)   # j dt, not a_max
    assert J_MAX in first.bound


def test_the_mock_driver_writes_through_the_limits_and_reports_what_it_sent():
    driver = MockDriver(MockConfig(rate_hz=20.0))
    assert driver.configure().ok and driver.activate().ok
    written = driver.write([2.175, 0, 0, 0, 0, 0, 0], -1.0)
    assert written.ok and written.qdot_sent[0] == pytest.approx(0.75) and written.limited == (A_MAX,)
    driver.advance(0.05)
    assert driver.read().qd[0] == pytest.approx(0.75)
    braking = driver.write([np.nan] * 7, -1.0)                             # malformed: brakes, no step
    assert not braking.ok and braking.qdot_sent[0] == pytest.approx(0.0) and "braking" in braking.message
    driver.write([1.0] * 7, -1.0)
    assert driver.deactivate().ok and driver.activate().ok                 # a transition: from rest again
    assert driver.write([2.175, 0, 0, 0, 0, 0, 0], -1.0).qdot_sent[0] == pytest.approx(0.75)

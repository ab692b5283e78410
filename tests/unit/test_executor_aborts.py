"""The executor's abort verdicts: non-finite output, divergence, segment timeouts; a shove or noise alone is none."""

import numpy as np
import pytest

from robots.ik import IKConfig
from service.estimator import EstimatorConfig
from service.executor import GRIPPING, MOVING, Executor, ExecutorConfig, Observation
from skills.policy import Policy
from tests import command_limits
from tests.command_limits import RATES, TOL, at_rest, config_at

# The shared fixtures, bound here for pytest to find (imported, they would read as unused).
model, panda, cascade = command_limits.model, command_limits.panda, command_limits.cascade


def test_a_non_finite_policy_output_aborts_and_the_command_ramps_down(model, cascade, panda, monkeypatch):
    executor = Executor(cascade, model, ExecutorConfig(joints=panda))
    for n in range(5):
        moving = executor.step(at_rest(model, 0.05 * n))
    assert not moving.abort and np.any(moving.qdot != 0.0)
    monkeypatch.setattr(Policy, "velocity_at", lambda self, x: np.full(3, np.nan))
    stopping = executor.step(at_rest(model, 0.25))
    assert stopping.abort.startswith("POLICY_NONFINITE: segment 0") and stopping.phase == MOVING
    assert np.all(np.abs(stopping.qdot - moving.qdot) <= panda.a_max * np.array(0.05) + TOL)
    later = [executor.step(at_rest(model, 0.25 + 0.05 * n)) for n in range(1, 20)]
    assert all(c.abort == stopping.abort for c in later) and np.all(later[-1].qdot == 0.0)


@pytest.mark.parametrize("noise", [0.0, 0.01])
def test_a_policy_pushed_ever_farther_from_its_subgoal_aborts_as_diverged(model, cascade, noise):
    """The arm drifts away from the subgoal at 5 cm/s whatever the executor commands (encoders
    and the position sensor, noisy or not, agree): V rises window after window."""
    rng = np.random.default_rng(3)
    seg = cascade.segments[0]
    start, _ = model.fk(model.q_rest)
    away = 0.05 * (start - seg.subgoal) / np.linalg.norm(start - seg.subgoal)
    qd = np.linalg.pinv(model.jacobian(model.q_rest)[:3]) @ away
    executor = Executor(cascade, model, ExecutorConfig(estimator=EstimatorConfig.for_sensor(noise)))
    verdict, t = "", 0.0
    while not verdict and t < 10.0:
        q = model.q_rest + qd * t
        pos, quat = model.fk(q)
        obs = Observation(t, q, qd, pos + rng.normal(0.0, noise, 3) if noise else pos, quat, 0.08)
        verdict, t = executor.step(obs).abort, t + 0.05
    assert verdict.startswith("POLICY_DIVERGED: segment 0: V rose")
    windows = executor.plan.config.divergence
    assert windows.windows * windows.window_s <= t <= (windows.windows + 2) * windows.window_s


def closed_loop(executor, model, shove_speed: float, rate: float = 20.0, seconds: float = 30.0):
    """A kinematic arm (q += qdot dt) under the executor, shoved once at `shove_speed` m/s for
    0.5 s (about 10 cm at 0.2 m/s, 20 cm at 0.4 m/s) a second into the first segment, away from
    its subgoal, the executor's commands overridden meanwhile (as the evaluator's shoves).
    The commands, and the most consecutive windows in which V rose beyond the noise."""
    from robots.ik import solve

    q, qd, dt, log, rising = model.q_rest.copy(), np.zeros(7), 1.0 / rate, [], 0
    subgoal = executor.plan.cascade.segments[0].subgoal
    for n in range(int(seconds * rate)):
        pos, quat = model.fk(q)
        width = 0.0 if executor.state.gripper > 0 else 0.08
        command = executor.step(Observation(n * dt, q, qd, pos, quat, width))
        log.append(command)
        rising = max(rising, executor.state.watch.rising if executor.state.watch else 0)
        if command.abort or (command.phase == "done"):
            break
        qd = command.qdot
        if 1.0 <= n * dt < 1.5:
            away = (pos - subgoal) / np.linalg.norm(pos - subgoal)
            qd = solve(model, q, shove_speed * away, np.zeros(3), executor.plan.config.ik).qdot
        q = np.clip(q + qd * dt, model.q_min, model.q_max)
    return log, rising


@pytest.mark.parametrize("shove", [0.2, 0.4])
@pytest.mark.parametrize("rate", RATES)
def test_a_shove_raises_v_for_a_while_but_does_not_abort(model, cascade, panda, shove, rate):
    executor = Executor(cascade, model, config_at(rate, panda))
    log, rising = closed_loop(executor, model, shove, rate)
    assert rising >= 1, "the shove raised V beyond the noise"
    assert not any(c.abort for c in log), [c.abort for c in log if c.abort][:1]
    assert log[-1].phase == "done", "the cascade finished after the shove"


def test_noise_alone_on_an_arm_held_still_never_aborts(model, cascade):
    """A sensor with 1 cm noise and an arm that does not move (held off its subgoal, say by a
    fixture) for 40 s: V of the estimate wanders, it does not rise."""
    rng = np.random.default_rng(7)
    executor = Executor(cascade, model, ExecutorConfig())
    pos, quat = model.fk(model.q_rest)
    for n in range(800):
        measured = pos + rng.normal(0, 0.01, 3)
        command = executor.step(Observation(0.05 * n, model.q_rest, np.zeros(7), measured, quat, 0.08))
        assert not command.abort or command.abort.startswith("SEGMENT_TIMEOUT")
    assert executor.state.phase == MOVING


@pytest.mark.parametrize("rate", RATES)
def test_a_segment_times_out_after_its_duration_in_seconds_whatever_the_rate(model, cascade, rate):
    """The floor of 2 s applies here (0.1 x 3.1 s is less): 40 ticks at 20 Hz, 2000 at 1 kHz;
    at 1 kHz the old limit of 1000 control steps would have fired after 1 s."""
    cfg = ExecutorConfig(segment_timeout_factor=0.1, segment_timeout_min_s=2.0, ik=IKConfig(dt=1.0 / rate))
    executor, far = Executor(cascade, model, cfg), at_rest(model, 0.0)
    ticks = 0
    while True:
        ticks += 1
        command = executor.step(Observation((ticks - 1) / rate, far.q, far.qd, far.ee_position,
                                            far.ee_orientation, far.gripper_width))
        if command.abort:
            break
    assert ticks == round(2.0 * rate)
    assert command.abort.startswith("SEGMENT_TIMEOUT: segment 0 of 0-2") and "within 2 s" in command.abort


def test_the_timeout_scales_with_the_segment_demo_duration(model, cascade):
    cfg = ExecutorConfig(segment_timeout_factor=2.0, segment_timeout_min_s=0.1)
    demo_seconds = (cascade.segments[0].end_frame - cascade.segments[0].start_frame) * 0.05
    executor, far, ticks = Executor(cascade, model, cfg), at_rest(model, 0.0), 0
    while not executor.step(Observation(ticks * 0.05, far.q, far.qd, far.ee_position, far.ee_orientation,
                                        0.08)).abort:
        ticks += 1
    assert ticks + 1 == round(2.0 * demo_seconds / 0.05)


def test_the_gripping_phase_counts_toward_the_timeout_and_ends_in_it(model, cascade):
    """An arm that arrives at its subgoal late, whose fingers then never settle: the segment's
    clock runs on through the gripping phase."""
    seg = cascade.segments[0]
    cfg = ExecutorConfig(segment_timeout_factor=0.1, segment_timeout_min_s=1.0, grip_timeout_s=5.0,
                         grip_settle_width=1e-9)
    executor, (_, quat) = Executor(cascade, model, cfg), model.fk(model.q_rest)
    phases = []
    for n in range(40):
        width = 0.08 - 0.001 * n      # always closing
        command = executor.step(Observation(0.05 * n, model.q_rest, np.zeros(7), seg.subgoal, quat, width))
        phases.append(command.phase)
        if command.abort:
            break
    assert GRIPPING in phases and command.phase == GRIPPING
    assert command.abort.startswith("SEGMENT_TIMEOUT") and len(phases) == 20

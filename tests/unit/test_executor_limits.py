"""The executor's commands within the limits: joint v, a, j and positions, speed caps, workspace, singularities."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from service.executor import MOVING, Executor, ExecutorConfig, ExecutorState, Observation, step, stopping
from service.limits import RETURN_S, Box, Singularity
from tests import command_limits
from tests.command_limits import RATES, TOL, assert_within, at_rest, config_at, stretched

# The shared fixtures, bound here for pytest to find (imported, they would read as unused).
model, panda, cascade = command_limits.model, command_limits.panda, command_limits.cascade


def random_observation(model, rng, t: float, near) -> Observation:
    q = rng.uniform(model.q_min, model.q_max)
    return Observation(t, q, rng.normal(0.0, 1.0, 7), np.asarray(near) + rng.normal(0.0, 0.2, 3),
                       rng.normal(size=4), float(rng.choice([0.0, 0.04, 0.08])))


@pytest.mark.parametrize("rate", RATES)
@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31), steps=st.integers(2, 60), segment=st.integers(0, 2),
       smooth=st.booleans())
def test_every_command_sequence_is_within_the_joint_limits(model, panda, cascade, rate, seed, steps, segment, smooth):
    """Random observations, each unrelated to the last or a random walk: whatever the IK asks,
    the commands of a goal ramp up from zero and stay within v_max, a_max and j_max."""
    rng = np.random.default_rng(seed)
    plan = Executor(cascade, model, config_at(rate, panda)).plan
    state, dt, commands = ExecutorState(segment=segment), 1.0 / rate, []
    obs = random_observation(model, rng, 0.0, cascade.segments[segment].subgoal)
    for i in range(steps):
        if smooth and i:
            q = np.clip(obs.q + rng.normal(0.0, 0.02, 7), model.q_min, model.q_max)
            obs = Observation(i * dt, q, obs.qd, obs.ee_position + rng.normal(0.0, 0.005, 3), obs.ee_orientation,
                              obs.gripper_width)
        elif i:
            obs = random_observation(model, rng, i * dt, cascade.segments[segment].subgoal)
        state, command = step(plan, state, obs)
        assert np.all(np.isfinite(command.qdot))
        commands.append(command.qdot)
    assert_within(commands, dt, model.v_max, panda)
    assert np.all(np.abs(commands[0]) <= np.asarray(panda.a_max) * dt + TOL)


def exact_arm(model, cascade, config, q, seconds: float):
    """A kinematic arm that moves exactly as commanded (q += qdot dt, nothing clips it), seen
    exactly; (q, command) before each step's motion, until the goal ends."""
    executor, dt, qd = Executor(cascade, model, config), config.ik.dt, np.zeros(model.nq)
    for n in range(int(seconds / dt)):
        pos, quat = model.fk(q)
        command = executor.step(Observation(n * dt, q, qd, pos, quat, 0.08))
        yield q, command
        if command.abort or command.phase != MOVING:
            return
        qd = command.qdot
        q = q + dt * qd


@pytest.mark.parametrize("rate", [20.0, 100.0])
def test_joints_brake_in_time_for_their_position_limits(model, panda, cascade, rate):
    """Starts far from rest (some near a limit): the IK locks a joint at the band's edge, and
    the slew must still be able to stop it there. With a look-ahead of one period, joints ran
    up to 0.11 rad past their limits (the IK asked 0, the slew could only brake at a_max)."""
    rng, deepest = np.random.default_rng(7), -np.inf
    for _ in range(40):
        start = np.clip(model.q_rest + rng.normal(0.0, 2.0, 7), model.q_min + 0.06, model.q_max - 0.06)
        for q, _ in exact_arm(model, cascade, config_at(rate, panda), start, 10.0):
            deepest = max(deepest, np.max(np.maximum(q - model.q_max, model.q_min - q)))
    assert deepest <= 0.0, f"a joint went {deepest * 1000:.1f} mrad past its limit"


def test_the_commands_sent_keep_the_end_effector_within_the_speed_caps(model, panda, cascade):
    """Starts from rest: each joint held back by its own acceleration limit left the line from
    the last command to the IK's answer, and the end effector moved at 0.30 m/s under a 0.25 m/s
    cap (1.25x from these starts); the command sent, not only the twist asked of the IK, must be
    within the caps."""
    rng, cfg, fastest, turning = np.random.default_rng(8), config_at(20.0, panda), 0.0, 0.0
    for _ in range(40):
        start = np.clip(model.q_rest + rng.normal(0.0, 1.0, 7), model.q_min, model.q_max)
        for q, command in exact_arm(model, cascade, cfg, start, 3.0):
            twist = model.jacobian(q) @ command.qdot
            fastest = max(fastest, np.linalg.norm(twist[:3]) / cfg.max_speed)
            turning = max(turning, np.linalg.norm(twist[3:]) / cfg.max_angular_speed)
    assert fastest <= 1.01 and turning <= 1.01, (fastest, turning)
    assert fastest > 0.9      # the caps were reached


def test_the_angular_speed_is_capped(model, cascade):
    cfg = ExecutorConfig(max_angular_speed=0.2)
    executor = Executor(cascade, model, cfg)
    pos, quat = model.fk(model.q_rest)
    executor.step(Observation(0.0, model.q_rest, np.zeros(7), pos, quat, 0.08))
    # Turned 90 degrees about z from the orientation the segment started with: gain 2 asks ~3 rad/s.
    turned = np.array([0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4)])
    command = executor.step(Observation(0.05, model.q_rest, np.zeros(7), pos, turned, 0.08))
    assert "angular_speed" in command.clipped
    angular = model.jacobian(model.q_rest)[3:] @ command.qdot
    assert np.linalg.norm(angular) <= 0.2 + 1e-3


def test_commands_never_carry_the_end_effector_out_of_the_workspace(model, cascade):
    pos, _ = model.fk(model.q_rest)
    v = cascade.segments[0].policy.velocity_at(pos)
    # A box whose faces sit just beyond the arm, on the side the policy pulls it to.
    low, high = pos - 0.5, pos + 0.5
    high[v > 0], low[v < 0] = pos[v > 0] + 1e-3, pos[v < 0] - 1e-3
    executor = Executor(cascade, model, ExecutorConfig(workspace=Box(tuple(low), tuple(high))))
    command = executor.step(at_rest(model, 0.0))
    assert "workspace" in command.clipped
    assert np.all(np.abs(command.ee_velocity) <= 1e-3 / 0.05 + 1e-12)
    reached = pos + command.ee_velocity * 0.05
    assert np.all(reached <= high + 1e-12) and np.all(reached >= low - 1e-12)
    outside = Executor(cascade, model, ExecutorConfig(workspace=Box(tuple(pos + 0.1), tuple(pos + 0.5))))
    back = outside.step(at_rest(model, 0.0)).ee_velocity
    assert np.all(back >= 0.0), "outside the box, only motion back toward it is left"


def test_an_end_effector_found_outside_the_box_is_brought_back_while_the_policy_points_out(model, cascade):
    # A sagging arm (the PyBullet Panda under a tight box) crept 5 mm through the face in 50 s:
    # only the outward part of each command was cut, and nothing pulled the estimate back.
    pos, _ = model.fk(model.q_rest)
    box = Box((-0.3, -0.8, 0.0), (1.0, 0.8, float(pos[2]) - 0.01))      # the arm 1 cm above the ceiling
    executor = Executor(cascade, model, ExecutorConfig(workspace=box))
    assert cascade.segments[0].policy.velocity_at(pos)[2] > 0.0          # and the policy going up
    for k in range(40):
        command = executor.step(at_rest(model, 0.05 * k))
    assert "workspace" in command.clipped
    vz = float((model.jacobian(model.q_rest)[:3] @ command.qdot)[2])
    assert vz == pytest.approx(-0.01 / RETURN_S, rel=0.2)                 # down, at the return rate


def test_a_goal_whose_subgoal_lies_outside_the_workspace_is_refused(cascade):
    from service.refusals import Refused, check_reachable

    z = [float(s.subgoal[2]) for s in cascade.segments]
    floor = Box((-0.3, -0.8, min(z) + 0.01), (1.0, 0.8, 1.2))
    with pytest.raises(Refused, match=r"subgoal of segment \d .* is outside limits.workspace") as refused:
        check_reachable("pick", cascade, 0, floor)
    assert refused.value.code == "INVALID_ARGUMENT"
    check_reachable("pick", cascade, 0, Box())
    subgoals = np.array([s.subgoal[:3] for s in cascade.segments])
    for k in range(1, len(subgoals)):    # a goal started at k runs to the subgoals from k on only
        check_reachable("pick", cascade, k, Box(tuple(subgoals[k:].min(0) - 0.001), tuple(subgoals[k:].max(0) + 0.001)))


def test_near_a_singularity_the_task_slows_down_and_below_the_threshold_the_executor_halts(model, cascade):
    cfg = ExecutorConfig(singularity=Singularity(slow_below=0.08, halt_below=0.02))
    far = Executor(cascade, model, cfg).step(at_rest(model, 0.0))
    near_q = stretched(model, 0.05)
    near = Executor(cascade, model, cfg).step(at_rest(model, 0.0, near_q))
    unscaled = Executor(cascade, model, ExecutorConfig(singularity=Singularity(1e-6, 0.0))).step(
        at_rest(model, 0.0, near_q))
    assert "singularity" in near.clipped and "singularity" not in far.clipped and not near.abort
    assert np.max(np.abs(near.qdot) / model.v_max) < np.max(np.abs(unscaled.qdot) / model.v_max)
    sigma = np.linalg.svd(model.jacobian(near_q), compute_uv=False)[-1]
    assert np.linalg.norm(near.ee_velocity) <= np.linalg.norm(unscaled.ee_velocity) * (sigma - 0.02) / 0.06 + 1e-12
    halted = Executor(cascade, model, cfg).step(at_rest(model, 0.0, stretched(model, 0.01)))
    assert halted.abort.startswith("SINGULARITY: ") and np.all(halted.qdot == 0.0)


def test_an_aborted_goal_can_be_ramped_down_within_the_limits(model, cascade, panda):
    executor = Executor(cascade, model, config_at(1000.0, panda))
    commands = [executor.step(at_rest(model, 0.001 * n)).qdot for n in range(200)]
    assert np.max(np.abs(commands[-1])) > 0.05
    down = stopping(executor.plan, executor.state)
    assert np.all(down[-1] == 0.0) and len(down) > 1
    assert_within(commands + down, 0.001, model.v_max, panda)

"""Command-path motion limits (service/limits.py) and the executor's abort verdicts."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robots.kinematics import ArmModel
from robots.ik import IKConfig
from robots.panda.config import PandaConfig
from service.estimator import EstimatorConfig
from service.executor import GRIPPING, MOVING, Executor, ExecutorConfig, ExecutorState, Observation, step, stopping
from service.limits import RETURN_S, Box, JointLimits, Singularity, _reach, cap, keep_inside, ramp_down, slew
from skills import TrainConfig, learn
from skills.errors import InvalidArgument
from skills.policy import Policy

RATES = (20.0, 1000.0)
TOL = 1e-9


@pytest.fixture(scope="module")
def model():
    return ArmModel.panda()


@pytest.fixture(scope="module")
def panda(model):
    return JointLimits(PandaConfig().a_max, PandaConfig().j_max)


@pytest.fixture(scope="module")
def cascade(tmp_path_factory, example_demo):
    return learn.save(learn.train(example_demo, TrainConfig(epochs=1500)), tmp_path_factory.mktemp("store"), "pick")


def config_at(rate: float, joints: JointLimits, **values) -> ExecutorConfig:
    return ExecutorConfig(joints=joints, ik=IKConfig(dt=1.0 / rate), **values)


def assert_within(commands, dt: float, v_max, limits: JointLimits) -> None:
    """Every command within v_max, every change within a_max dt, every change of acceleration
    within j_max dt; the sequence starts from rest (zero velocity and acceleration)."""
    v = np.vstack([np.zeros(len(v_max)), np.asarray(commands)])
    a = np.vstack([np.zeros(len(v_max)), np.diff(v, axis=0) / dt])
    assert np.all(np.abs(v) <= np.asarray(v_max) + TOL)
    assert np.all(np.abs(a[1:]) <= np.asarray(limits.a_max) * (1 + TOL) + TOL)
    assert np.all(np.abs(np.diff(a, axis=0)) <= np.asarray(limits.j_max) * dt * (1 + 1e-6) + 1e-6)


# --- the joint-space limiter -----------------------------------------------------------------

def brake(a: float, dt: float, j: float) -> float:
    """The velocity change of holding a for dt, then lowering it by j dt a period while positive."""
    total = 0.0
    while a > 0.0:
        total += a * dt
        a -= j * dt
    return total


@settings(max_examples=300, deadline=None)
@given(d=st.floats(0.0, 10.0), dt=st.sampled_from([0.05, 0.01, 0.001]), j=st.floats(10.0, 1e4))
def test_reach_is_the_largest_acceleration_that_can_still_be_braked_within_d(d, dt, j):
    a = _reach(d, dt, j)
    assert brake(a, dt, j) <= d * (1 + 1e-9) + 1e-12
    assert brake(a * (1 + 1e-6) + 1e-9, dt, j) > d


@pytest.mark.parametrize("rate", RATES)
@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31), steps=st.integers(2, 120))
def test_slew_keeps_random_targets_within_velocity_acceleration_and_jerk_limits(model, panda, rate, seed, steps):
    rng = np.random.default_rng(seed)
    v_max, dt = model.v_max.tolist(), 1.0 / rate
    v, a, out = (0.0,) * 7, (0.0,) * 7, []
    hold = int(rng.integers(1, 30))     # targets that jump, and hold for a while
    for i in range(steps):
        if i % hold == 0:
            target = (rng.uniform(-1, 1, 7) * model.v_max * rng.choice([0.1, 1.0])).tolist()
        v, a, _ = slew(target, v, a, dt, v_max, panda)
        out.append(v)
    assert_within(out, dt, v_max, panda)


@pytest.mark.parametrize("rate", RATES)
def test_slew_reaches_a_constant_target_exactly_and_says_what_held_it_back(model, panda, rate):
    dt, target = 1.0 / rate, (0.5 * model.v_max).tolist()
    v, a, out, held = (0.0,) * 7, (0.0,) * 7, [], set()
    for _ in range(int(2.0 * rate)):
        v, a, names = slew(target, v, a, dt, model.v_max.tolist(), panda)
        out.append(v)
        held |= set(names)
    assert v == target and not any(a)
    assert_within(out, dt, model.v_max, panda)
    assert held == ({"acceleration", "jerk"} if rate == 1000.0 else {"acceleration"})


def test_slew_without_known_limits_passes_the_target_through(model):
    target = (0.9 * model.v_max).tolist()
    assert slew(target, (0.0,) * 7, (0.0,) * 7, 0.05, model.v_max.tolist(), JointLimits())[0] == target


@pytest.mark.parametrize("rate", RATES)
def test_ramp_down_stops_from_full_speed_within_the_limits(model, panda, rate):
    dt, v, a = 1.0 / rate, (0.0,) * 7, (0.0,) * 7
    up = []
    for _ in range(int(rate)):
        v, a, _ = slew(model.v_max.tolist(), v, a, dt, model.v_max.tolist(), panda)
        up.append(v)
    down = ramp_down(v, a, dt, model.v_max, panda)
    assert down[-1] == [0.0] * 7
    assert_within(up + down, dt, model.v_max, panda)
    assert len(down) * dt <= max(model.v_max / panda.a_max) + 0.1     # no slower than it must be


def test_joint_limits_are_checked():
    with pytest.raises(InvalidArgument, match="a_max"):
        JointLimits((1.0, -2.0))
    with pytest.raises(InvalidArgument, match="j_max has 2 values"):
        JointLimits((), (1.0, 2.0)).check(7)


# --- Cartesian helpers -----------------------------------------------------------------------

def test_cap_shortens_keeping_the_direction():
    assert cap(0.3, 0.4, 0.0, 1.0) == (0.3, 0.4, 0.0, False)
    x, y, z, capped = cap(3.0, 4.0, 0.0, 1.0)
    assert capped and math.isclose(math.hypot(x, y, z), 1.0) and math.isclose(x / y, 0.75)


def test_keep_inside_cuts_only_what_would_leave_the_box():
    box, dt = Box((0.0, 0.0, 0.0), (1.0, 1.0, 1.0)), 0.1
    v, clipped = keep_inside([0.5, 0.5, 0.5], (0.2, -0.2, 0.1), box, dt)
    assert v == (0.2, -0.2, 0.1) and not clipped
    v, clipped = keep_inside([0.99, 0.005, 0.5], (0.2, -0.2, 0.1), box, dt)   # would cross two faces
    assert clipped and v[0] == pytest.approx(0.1) and v[1] == pytest.approx(-0.05) and v[2] == 0.1
    # outside: brought back at (face - position) / RETURN_S at least, whatever the policy asks
    v, clipped = keep_inside([1.2, -0.1, 0.5], (0.3, 0.3, 0.0), box, dt)
    assert clipped and v == pytest.approx((-0.2 / RETURN_S, 0.3, 0.0))
    v, clipped = keep_inside([1.2, -0.1, 0.5], (-0.6, 0.6, 0.0), box, dt)    # already coming back faster
    assert not clipped and v == (-0.6, 0.6, 0.0)
    with pytest.raises(InvalidArgument, match="low"):
        Box((0.0, 0.0, 1.0), (1.0, 1.0, 1.0))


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


def test_the_default_workspace_holds_every_task_with_room_to_spare():
    """The expert demos of all five tasks stay within x 0.29..0.54, |y| < 0.22, 0.018 < z < 0.49
    (measured on demo seeds 0, 1, 5); the default box leaves over 10 cm on every side but the
    table's (z = 0, the table top)."""
    box = Box()
    assert np.all(np.array(box.low) <= [0.29 - 0.1, -0.22 - 0.1, 0.0])
    assert np.all(np.array(box.high) >= [0.54 + 0.1, 0.22 + 0.1, 0.49 + 0.1])


def stretched(model, sigma_wanted: float) -> np.ndarray:
    """An elbow nearly straight (joint 4 near 0): sigma_min(J) falls as it straightens."""
    for q4 in np.linspace(-0.8, -0.0, 400):
        q = np.array([0.0, 0.3, 0.0, q4, 0.0, 1.5, 0.785])
        if np.linalg.svd(model.jacobian(q), compute_uv=False)[-1] <= sigma_wanted:
            return q
    raise AssertionError(f"no stretched posture with sigma_min <= {sigma_wanted}")


def test_singularity_scale_falls_with_sigma_min_and_is_one_far_from_it(model):
    s = Singularity(slow_below=0.08, halt_below=0.02)
    assert s.scale(model.jacobian(model.q_rest)) == (1.0, 0.08)     # the screen proves sigma > 0.08
    q = stretched(model, 0.05)
    factor, sigma = s.scale(model.jacobian(q))
    assert sigma == pytest.approx(np.linalg.svd(model.jacobian(q), compute_uv=False)[-1], rel=1e-9)
    assert factor == pytest.approx((sigma - 0.02) / 0.06)
    assert s.scale(model.jacobian(stretched(model, 0.01)))[0] == 0.0
    with pytest.raises(InvalidArgument, match="halt_below"):
        Singularity(slow_below=0.02, halt_below=0.05)


# --- through the executor --------------------------------------------------------------------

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


def at_rest(model, t: float, q=None, width: float = 0.08) -> Observation:
    q = model.q_rest if q is None else q
    pos, quat = model.fk(q)
    return Observation(t, np.array(q, float), np.zeros(7), pos, quat, width)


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


def test_an_aborted_goal_can_be_ramped_down_within_the_limits(model, cascade, panda):
    executor = Executor(cascade, model, config_at(1000.0, panda))
    commands = [executor.step(at_rest(model, 0.001 * n)).qdot for n in range(200)]
    assert np.max(np.abs(commands[-1])) > 0.05
    down = stopping(executor.plan, executor.state)
    assert np.all(down[-1] == 0.0) and len(down) > 1
    assert_within(commands + down, 0.001, model.v_max, panda)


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

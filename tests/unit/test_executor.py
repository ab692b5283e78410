"""The executor on real kinematics (Pinocchio Panda) with a kinematic plant: q += qdot dt."""

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robots.kinematics import ArmModel
from robots.ik import IKConfig
from robots.mock.driver import MockDriver
from robots.panda.config import PandaConfig
from robots.protocol.description import driver_info
from robots.pybullet_panda.config import PandaDriverConfig
from robots.pybullet_panda.driver import describe as describe_sim
from service.config import Limits
from service.driver_settings import executor_config
from service.executor import DONE, GRIPPING, Executor, ExecutorConfig, Observation, resumed_state, step
from service.limits import JointLimits
from skills import InvalidArgument, TrainConfig, learn

DT = 0.05


@pytest.fixture(scope="module")
def model():
    return ArmModel.panda()


@pytest.fixture(scope="module")
def cascade(tmp_path_factory, example_demo):
    trained = learn.train(example_demo, TrainConfig(epochs=1500))
    return learn.save(trained, tmp_path_factory.mktemp("store"), "pick")


class KinematicArm:
    """Integrates the commanded joint velocities; fingers move 1 cm/step toward the command."""

    def __init__(self, model, q, noise=0.0, seed=0):
        self.model, self.q, self.noise = model, np.array(q, float), noise
        self.qd, self.width, self.t = np.zeros(model.nq), 0.08, 0.0
        self.rng = np.random.default_rng(seed)

    def observe(self):
        pos, quat = self.model.fk(self.q)
        measured = pos + self.rng.normal(0.0, self.noise, 3) if self.noise else pos
        return Observation(self.t, self.q.copy(), self.qd.copy(), measured, quat, self.width), pos

    def apply(self, command):
        self.qd = command.qdot
        self.q = self.q + DT * command.qdot
        target = 0.0 if command.gripper > 0 else 0.08
        self.width += float(np.clip(target - self.width, -0.01, 0.01))
        self.t += DT


def run(executor, arm, steps):
    log = []
    for _ in range(steps):
        obs, true_pos = arm.observe()
        command = executor.step(obs)
        log.append((command, true_pos))
        arm.apply(command)
        if command.phase == DONE and np.linalg.norm(true_pos - executor.plan.cascade.segments[-1].subgoal) < 0.004:
            break
    return log


def test_an_arm_of_six_joints_runs_the_same_cascade(cascade):
    """The joint count is the arm model's (the driver's description), not the Panda's 7: the
    Panda with its redundant elbow joint (panda_joint3) locked is a 6-joint arm."""
    arm, keep = PandaConfig(), [0, 1, 3, 4, 5, 6]
    six = ArmModel(arm.urdf_text(), [arm.joint_names[i] for i in keep], arm.ee_frame,
                   *(np.asarray(values)[keep] for values in (arm.q_min, arm.q_max, arm.v_max, arm.q_rest)))
    executor = Executor(cascade, six)
    log = run(executor, KinematicArm(six, six.q_rest), 3000)
    assert all(c.qdot.shape == (6,) and np.all(np.abs(c.qdot) <= six.v_max) for c, _ in log)
    assert log[-1][0].phase == DONE
    assert np.linalg.norm(log[-1][1] - cascade.segments[-1].subgoal) < 0.004


@pytest.mark.parametrize("noise", [0.0, 0.01])
def test_cascade_reaches_every_subgoal_in_order_with_gripper_actions(model, cascade, noise):
    executor = Executor(cascade, model)
    arm = KinematicArm(model, model.q_rest, noise=noise, seed=3)
    log = run(executor, arm, 3000)
    segments_seen = [c.segment for c, _ in log]
    assert segments_seen == sorted(segments_seen) and segments_seen[-1] == 2
    grips = [c.gripper for c, _ in log]
    changes = [g for a, g in zip(grips, grips[1:]) if g != a]
    assert changes == [1.0, -1.0]
    for k, seg in enumerate(cascade.segments[:2]):
        i = next(i for i, (c, _) in enumerate(log) if c.segment == k and c.phase == GRIPPING)
        # the filtered estimate that switched trails the true position by about the last tick's motion
        lag = max(1e-3, float(np.linalg.norm(log[i][1] - log[i - 1][1])))
        assert np.linalg.norm(log[i][1] - seg.subgoal) < seg.epsilon + 3 * noise / 2 + lag
    assert log[-1][0].phase == DONE


def test_a_split_subgoal_is_passed_through_to_the_next_segment(model, example_demo, tmp_path):
    """A subgoal with no gripper action (a stray split, skills/loops.py) switches to the next
    segment at eps: the cascade ends only at its last subgoal, gripping only at the demo's events."""
    trained = learn.train(example_demo, TrainConfig(epochs=1500, fidelity_splits=1, fidelity_tolerance=0.006))
    split = learn.save(trained, tmp_path, "split")
    actions = [s.gripper for s in split.segments]
    assert len(actions) > 3 and 0.0 in actions[:-1], "the tight tolerance splits a segment of the demo"
    executor = Executor(split, model)
    log = run(executor, KinematicArm(model, model.q_rest), 4000)
    segments_seen = [c.segment for c, _ in log]
    assert segments_seen == sorted(segments_seen) and set(segments_seen) == set(range(len(actions)))
    assert [c.phase for c, _ in log].index(DONE) > segments_seen.index(len(actions) - 1)
    grips = [c.gripper for c, _ in log]
    assert [g for a, g in zip(grips, grips[1:]) if g != a] == [1.0, -1.0]
    assert np.linalg.norm(log[-1][1] - split.segments[-1].subgoal) < 0.004
    resumed = [resumed_state(split, k).gripper for k in range(1, len(actions))]
    assert resumed == [next(g for g in reversed(actions[:k]) if g != 0.0) if any(actions[:k]) else -1.0
                       for k in range(1, len(actions))]


class HoldingArm(KinematicArm):
    """Its fingers stop on an object 5 cm wide when they close."""

    def apply(self, command):
        super().apply(command)
        if command.gripper > 0:
            self.width = max(self.width, 0.05)


def ended(executor, arm, steps=3000):
    """The last command: at DONE, at an abort, or after `steps`."""
    for _ in range(steps):
        command = executor.step(arm.observe()[0])
        arm.apply(command)
        if command.abort or command.phase == DONE:
            break
    return command


def test_a_grasp_that_closes_on_nothing_aborts_and_one_that_holds_goes_on(model, cascade):
    # A grasp shoved off its object closed the hand to 0 mm, carried nothing on, and the goal
    # was logged a success.
    held = replace(cascade, segments=[replace(s, held_width=0.05 if s.gripper > 0 else None) for s in cascade.segments])
    empty = ended(Executor(held, model), KinematicArm(model, model.q_rest))
    assert empty.abort == ("GRASP_EMPTY: segment 0's grasp closed the hand to 0.0 mm, where the demo's held "
                           "50.0 mm: it took nothing (a missed or shoved grasp)")
    assert empty.segment == 0 and np.all(np.isfinite(empty.qdot))
    holding = ended(Executor(held, model), HoldingArm(model, model.q_rest))
    assert holding.phase == DONE and not holding.abort
    # no width to check by (a demo without finger widths, an object held 0 mm wide), or the check off
    assert ended(Executor(cascade, model), KinematicArm(model, model.q_rest)).phase == DONE
    off = ExecutorConfig(empty_grasp_width=0.0)
    assert ended(Executor(held, model, off), KinematicArm(model, model.q_rest)).phase == DONE


def test_a_grasp_is_judged_only_where_the_drivers_width_can_tell(model, cascade):
    # The mock's fingers close on no objects and a Franka without a Hand reads 0 mm: with the
    # check on, every grasp of a skill taught on a real hand aborted there.
    held = replace(cascade, segments=[replace(s, held_width=0.05 if s.gripper > 0 else None) for s in cascade.segments])
    pybullet = driver_info(describe_sim(PandaDriverConfig()), "r0")
    assert pybullet.grasp_sensing and not driver_info(MockDriver().description, "r0").grasp_sensing
    settings = {name: executor_config(limits, info) for name, limits, info in [
        ("sensed", Limits(), pybullet),
        ("mock", Limits(), driver_info(MockDriver().description, "r0")),
        ("off", Limits(empty_grasp_width=0.0), pybullet)]}
    outcomes = {name: ended(Executor(held, model, cfg), KinematicArm(model, model.q_rest))
                for name, cfg in settings.items()}
    assert outcomes["sensed"].abort.startswith("GRASP_EMPTY")
    assert outcomes["mock"].phase == DONE and outcomes["off"].phase == DONE


def test_the_arm_holds_still_while_the_fingers_settle(model, cascade):
    executor = Executor(cascade, model)
    log = run(executor, KinematicArm(model, model.q_rest), 3000)
    gripping = [c for c, _ in log if c.phase == GRIPPING]
    assert len(gripping) >= 2 * int(0.3 / DT)
    assert all(np.all(c.qdot == 0.0) for c in gripping)


def test_estimator_filters_centimetre_noise_at_rest(model, cascade):
    executor = Executor(cascade, model)
    arm = KinematicArm(model, model.q_rest, noise=0.01, seed=1)
    truth = model.fk(arm.q)[0]
    errors = []
    for _ in range(80):
        obs, _ = arm.observe()
        executor.step(obs)
        errors.append(np.linalg.norm(executor.state.estimate.position - truth))
    assert np.median(errors[-20:]) < 0.004 and errors[0] > 0.002


def test_bad_observation_is_a_typed_error_and_changes_nothing(model, cascade):
    executor = Executor(cascade, model)
    obs, _ = KinematicArm(model, model.q_rest).observe()
    executor.step(obs)
    before = executor.state
    with pytest.raises(InvalidArgument, match="ee_position"):
        executor.step(replace(obs, ee_position=np.array([np.nan, 0.0, 0.0])))
    with pytest.raises(InvalidArgument, match="q"):
        executor.step(replace(obs, q=np.zeros(6)))
    for t, width in ((None, 0.08), ("0.05", 0.08), (10**400, 0.08), (0.05, None)):    # were untyped
        with pytest.raises(InvalidArgument, match="observation.t and observation.gripper_width"):
            executor.step(replace(obs, t=t, gripper_width=width))
    assert executor.state is before


def test_states_a_hair_apart_are_one_instant_not_a_crash(model, cascade):
    # 1e-170 s after t = 0: the slew's braking sums divide by j dt^2 (ZeroDivisionError, OverflowError).
    from service.limits import JointLimits
    from robots.panda.config import PandaConfig

    executor = Executor(cascade, model, ExecutorConfig(joints=JointLimits(PandaConfig().a_max, PandaConfig().j_max)))
    arm = KinematicArm(model, model.q_rest)
    obs, _ = arm.observe()
    first = executor.step(replace(obs, t=0.0))
    for t in (1e-170, 5e-324, 1e-160, 1e-7):
        command = executor.step(replace(obs, t=t))
        assert np.array_equal(command.qdot, first.qdot)        # the command stands


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31), spread=st.floats(0.0, 3.0), segment=st.integers(0, 2))
def test_every_command_is_finite_and_within_limits(model, cascade, seed, spread, segment):
    rng = np.random.default_rng(seed)
    q = rng.uniform(model.q_min, model.q_max)
    cfg = ExecutorConfig()
    obs = Observation(1.0, q, rng.normal(0, 2.0, 7), rng.normal(0.4, spread, 3) + 0.0,
                      np.array([1.0, 0.0, 0.0, 0.0]), 0.04)
    plan = Executor(cascade, model, cfg).plan
    from service.executor import ExecutorState

    _, command = step(plan, ExecutorState(segment=segment), obs)
    assert np.all(np.isfinite(command.qdot)) and np.all(np.abs(command.qdot) <= model.v_max + 1e-12)
    assert np.linalg.norm(command.ee_velocity) <= cfg.max_speed + 1e-12


def test_two_dimensional_cascades_are_refused(model, tmp_path):
    from skills import Demo

    t = np.linspace(0, 1, 30)
    demo = Demo(np.stack([t, t * t], 1), None, np.full(30, -1.0), 0.05, "2d")
    cascade = learn.save(learn.train(demo, TrainConfig(epochs=20)), tmp_path, "flat")
    with pytest.raises(InvalidArgument, match="3-D"):
        Executor(cascade, model)


def test_the_hot_path_state_copy_is_a_replace(model, cascade):
    """_with builds the state without the dataclass's __init__; it must equal what replace builds."""
    from dataclasses import fields

    from service.contact import Window
    from service.executor import ExecutorState, _with

    executor = Executor(cascade, model, ExecutorConfig(joints=JointLimits(PandaConfig().a_max, PandaConfig().j_max)))
    run(executor, KinematicArm(model, model.q_rest), 90)          # a state with every field set
    state = replace(executor.state, grip_since=1.5, last_width=0.03, abort="SEGMENT_TIMEOUT: test",
                    contact=Window(1.0, (0.001, 0.0, 0.0), (0.0, 0.0, -0.002)))
    assert state.qdot and state.acceleration and state.watch is not None and state.segment_since is not None
    estimate = replace(state.estimate, t=state.estimate.t + 1.0)
    assert _with(state, estimate=estimate) == replace(state, estimate=estimate)
    assert _with(state, estimate=estimate, qdot=(0.0,) * 7) == replace(state, estimate=estimate, qdot=(0.0,) * 7)
    assert len(fields(ExecutorState)) == 14


def test_one_point_policy_query_equals_the_batched_equations(cascade):
    """velocity_at (the executor's query, hand-fused 1-D code) against snds.forward on a batch."""
    X = np.random.default_rng(0).normal(0.4, 0.3, (50, 3))
    for seg in cascade.segments:
        batched = seg.policy.velocity(X)                 # N > 1: the batched snds.forward path
        one = np.array([seg.policy.velocity_at(x) for x in X])
        np.testing.assert_allclose(one, batched, rtol=1e-12, atol=1e-14)


# --- The hot path against reference forms of its pieces --------------------------------------
# Each fast piece (the fused one-point policy, the shifted-Cholesky screen and Python-float
# bookkeeping of the IK, the scalar Kalman update) is swapped for the plain vector form it
# replaced, and the executor replays recorded closed-loop observations; commands must agree to
# 1e-9 rad/s, with the same decisions.

def reference_dls(J, r, z, config):
    """robots.ik._dls as it was: always the eigen-decomposition."""
    from scipy.linalg import lapack

    A = J @ J.T
    sigma2 = max(float(lapack.dsyev(A, compute_v=0)[0][0]), 0.0)
    lam2 = config.damping * config.damping
    eps2 = config.singular_threshold * config.singular_threshold
    if sigma2 >= eps2:
        return z + J.T @ lapack.dposv(A + lam2 * np.eye(6), r - J @ z)[1], math.sqrt(lam2)
    lam2 += (1.0 - sigma2 / eps2) * config.damping_max * config.damping_max
    w, U, _ = lapack.dsyev(A)
    B = J.T @ U
    z = z - B @ ((z @ B) / np.maximum(w, max(1e-10 * float(w[-1]), 1e-300)))
    return z + B @ ((r @ U) / (w + lam2)), math.sqrt(lam2)


def reference_update(cfg, prior, measured, velocity, t):
    from service.estimator import Estimate

    r = cfg.measurement_noise ** 2
    if prior is None:
        return Estimate(measured.copy(), r, t)
    dt = max(t - prior.t, 0.0)
    x = prior.position + velocity * dt
    p = prior.variance + cfg.process_noise ** 2 * dt
    k = p / (p + r)
    return Estimate(x + k * (measured - x), (1.0 - k) * p, t)


def reference_velocity_at(policy, x):
    from skills import snds

    z = ((x - policy.goal) / policy.length)[None, None]
    return snds.forward(policy.params, policy.constants, policy.structure, z)[0, 0] * policy.length / policy.duration


def reference_joint_velocities(model, q, twist, J, config):
    from robots.ik import solve

    qdot = solve(model, q, twist[:3], twist[3:], config, jacobian=J).qdot
    return np.clip(qdot, -model.v_max, model.v_max)


@pytest.mark.parametrize("noise", [0.0, 0.01])
def test_the_hot_path_equals_reference_forms_on_a_recorded_closed_loop(model, cascade, noise, monkeypatch):
    import robots.ik
    import service.executor as executor_module
    from skills.policy import Policy

    rng = np.random.default_rng(11)
    episodes = []
    for q0 in (model.q_rest, model.q_rest + rng.normal(0.0, 0.1, 7), rng.uniform(model.q_min, model.q_max)):
        executor, arm = Executor(cascade, model), KinematicArm(model, np.clip(q0, model.q_min, model.q_max),
                                                               noise=noise, seed=5)
        recorded = []
        for _ in range(400):
            obs, _ = arm.observe()
            command = executor.step(obs)
            recorded.append((obs, command))
            arm.apply(command)
        episodes.append(recorded)
    phases = {c.phase for recorded in episodes for _, c in recorded}
    assert {GRIPPING, "moving"} <= phases

    monkeypatch.setattr(robots.ik, "_dls", reference_dls)
    monkeypatch.setattr(executor_module, "update", reference_update)
    monkeypatch.setattr(executor_module, "joint_velocities", reference_joint_velocities)
    monkeypatch.setattr(Policy, "velocity_at", reference_velocity_at)
    for recorded in episodes:
        executor = Executor(cascade, model)
        for obs, fast in recorded:
            ref = executor.step(obs)
            assert (ref.segment, ref.phase, ref.gripper) == (fast.segment, fast.phase, fast.gripper)
            np.testing.assert_allclose(fast.qdot, ref.qdot, rtol=0, atol=1e-9)
            np.testing.assert_allclose(fast.ee_velocity, ref.ee_velocity, rtol=0, atol=1e-12)
            np.testing.assert_array_equal(fast.estimate, ref.estimate)
            assert np.all(np.abs(fast.qdot) <= model.v_max)          # exactly, not to rounding


def test_the_cholesky_screen_takes_the_undamped_branch_only_where_the_eigenvalues_do(model):
    """Random and nearly stretched arms (sigma_min around the threshold): same branch, same qdot."""
    from robots.ik import _dls

    config, rng, damped = IKConfig(), np.random.default_rng(2), 0
    for i in range(400):
        q = rng.uniform(model.q_min, model.q_max)
        if i % 2:
            q[[1, 3, 5]] = rng.uniform([-0.2, -0.5, 0.0], [0.2, -0.07, 0.6])   # near the stretched singularity
        J = model.jacobian(q)
        r, z = rng.normal(0.0, 0.3, 6), rng.normal(0.0, 0.3, 7)
        fast, lam = _dls(J, r, z, config)
        ref, lam_ref = reference_dls(J, r, z, config)
        assert lam == lam_ref
        np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-12)
        damped += lam > config.damping
    assert 20 < damped < 380          # both branches were exercised

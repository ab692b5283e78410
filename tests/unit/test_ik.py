"""robots.ik (differential IK) and robots.orientation (SLERP, orientation error)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation, Slerp

from robots.errors import KinematicsError
from robots.ik import IKConfig, solve
from robots.kinematics import ArmModel
from robots.orientation import OrientationPlan, angular_velocity_toward

CONFIG = IKConfig()
MODEL = ArmModel.panda()
ZERO3 = np.zeros(3)


def margin_bounds(q, config=CONFIG):
    return MODEL.q_min + config.limit_margin, MODEL.q_max - config.limit_margin


def assert_safe(q, qdot, config=CONFIG):
    """Finite, within velocity limits, and never further out of the margin-shrunk band."""
    assert np.all(np.isfinite(qdot))
    assert np.all(np.abs(qdot) <= MODEL.v_max * (1 + 1e-12))
    lo, hi = margin_bounds(q, config)
    q_next = q + qdot * config.dt
    tol = 1e-9
    inside = (q >= lo) & (q <= hi)
    assert np.all(q_next[inside] >= lo[inside] - tol) and np.all(q_next[inside] <= hi[inside] + tol)
    assert np.all(qdot[q < lo] >= 0.0) and np.all(qdot[q > hi] <= 0.0)


@pytest.mark.parametrize("direction", [[1, 0, 0], [0, 1, 0], [0, 0, -1], [0.6, -0.48, 0.64]])
def test_tracking_a_linear_velocity_moves_the_end_effector_that_way(direction):
    v = 0.05 * np.array(direction, dtype=float)
    q = MODEL.q_rest.copy()
    start, start_quat = MODEL.fk(q)
    steps = 20
    for _ in range(steps):
        previous = MODEL.fk(q)[0]
        result = solve(MODEL, q, v, ZERO3, CONFIG)
        assert not result.limited
        q = q + result.qdot * CONFIG.dt
        np.testing.assert_allclose(MODEL.fk(q)[0] - previous, v * CONFIG.dt, atol=2e-5)
    np.testing.assert_allclose(MODEL.fk(q)[0] - start, v * CONFIG.dt * steps, atol=1e-4)
    drift = (Rotation.from_quat(MODEL.fk(q)[1]) * Rotation.from_quat(start_quat).inv()).magnitude()
    assert drift < 1e-3


def test_tracking_an_angular_velocity_turns_the_end_effector():
    omega = np.array([0.0, 0.0, 0.3])
    q = MODEL.q_rest.copy()
    start, start_quat = MODEL.fk(q)
    for _ in range(20):
        q = q + solve(MODEL, q, ZERO3, omega, CONFIG).qdot * CONFIG.dt
    position, quaternion = MODEL.fk(q)
    turned = (Rotation.from_quat(quaternion) * Rotation.from_quat(start_quat).inv()).as_rotvec()
    np.testing.assert_allclose(turned, omega * 20 * CONFIG.dt, atol=1e-3)
    np.testing.assert_allclose(position, start, atol=1e-3)


def test_velocity_limits_scale_the_whole_command_keeping_the_direction():
    v = np.array([3.0, -2.0, 1.0])  # m/s: beyond what the arm can do
    result = solve(MODEL, MODEL.q_rest, v, ZERO3, CONFIG)
    assert result.limited and 0 < result.scale < 1 and not result.locked
    assert np.isclose(np.max(np.abs(result.qdot) / MODEL.v_max), 1.0)
    achieved = result.twist[:3]
    assert achieved @ v / (np.linalg.norm(achieved) * np.linalg.norm(v)) > 0.999
    np.testing.assert_allclose(result.twist, MODEL.jacobian(MODEL.q_rest) @ result.qdot, atol=1e-12)


def test_a_joint_at_its_limit_is_not_pushed_further():
    q = MODEL.q_rest.copy()
    q[3] = MODEL.q_max[3] - 0.01  # joint 4 inside its upper margin
    for v in ([0.0, 0.0, 0.2], [0.2, 0.0, 0.0], [-0.2, 0.0, -0.2], [0.0, 0.3, 0.0]):
        result = solve(MODEL, q, v, ZERO3, CONFIG)
        assert_safe(q, result.qdot)


def test_near_singular_stretched_arm_gives_bounded_qdot():
    q = np.array([0.0, 0.0, 0.0, -0.08, 0.0, 0.3, 0.0])  # nearly straight up: elbow almost stretched
    assert np.linalg.svd(MODEL.jacobian(q), compute_uv=False)[-1] < CONFIG.singular_threshold
    for v in ([0.0, 0.0, 0.01], [0.01, 0.0, 0.0], [0.0, 0.01, 0.0], [0.0, 0.0, 10.0]):
        result = solve(MODEL, q, v, ZERO3, CONFIG)
        assert result.damping > CONFIG.damping
        assert_safe(q, result.qdot)
        if np.linalg.norm(v) < 1:
            assert result.scale == 1.0 and np.linalg.norm(result.qdot) < 1.0
    # the null-space pull toward rest (joint 4 is 2.3 rad away) must not leak into the task
    still = solve(MODEL, q, ZERO3, ZERO3, CONFIG)
    assert np.linalg.norm(still.twist) < 1e-6


def test_absurd_but_finite_joint_positions_give_a_safe_command():
    for q in (np.full(7, 1e300), np.full(7, -1e150), MODEL.q_rest + 50.0):
        result = solve(MODEL, q, [0.1, 0.0, 0.0], ZERO3, CONFIG)
        assert_safe(q, result.qdot)


def test_the_same_inputs_give_the_same_outputs_and_are_not_modified():
    q, v, w = MODEL.q_rest + 0.1, np.array([0.1, 0.2, -0.1]), np.array([0.0, 0.1, 0.0])
    copies = q.copy(), v.copy(), w.copy()
    first, second = solve(MODEL, q, v, w, CONFIG), solve(MODEL, q, v, w, CONFIG)
    np.testing.assert_array_equal(first.qdot, second.qdot)
    for original, copy in zip((q, v, w), copies):
        np.testing.assert_array_equal(original, copy)


@pytest.mark.parametrize("q, v, w", [
    ([np.nan] * 7, ZERO3, ZERO3),
    (None, [0.0, np.inf, 0.0], ZERO3),
    (None, ZERO3, [np.nan, 0.0, 0.0]),
    (None, [1.0, 2.0], ZERO3),
    (None, ZERO3, "x"),
])
def test_bad_inputs_raise_a_typed_error(q, v, w):
    with pytest.raises(KinematicsError) as info:
        solve(MODEL, MODEL.q_rest if q is None else q, v, w, CONFIG)
    assert info.value.code == "InvalidArgument"


def test_config_is_validated():
    with pytest.raises(KinematicsError, match="dt"):
        IKConfig(dt=0.0)
    with pytest.raises(KinematicsError, match="null_gain"):
        IKConfig(null_gain=float("nan"))


component = st.one_of(st.floats(-2.0, 2.0), st.floats(-1e300, 1e300), st.sampled_from([0.0, 1e-300, -1e308]))


@settings(max_examples=300, deadline=None)
@given(
    unit=st.lists(st.floats(0.0, 1.0), min_size=7, max_size=7),
    linear=st.lists(component, min_size=3, max_size=3),
    angular=st.lists(component, min_size=3, max_size=3),
    dt=st.sampled_from([1 / 240, 0.01, 0.05]),
)
def test_every_command_is_finite_and_within_limits(unit, linear, angular, dt):
    config = IKConfig(dt=dt)
    q = MODEL.q_min + np.array(unit) * (MODEL.q_max - MODEL.q_min)
    result = solve(MODEL, q, linear, angular, config)
    assert_safe(q, result.qdot, config)
    assert np.all(np.isfinite(result.twist)) and 0.0 <= result.scale <= 1.0


# ---- orientation ---------------------------------------------------------------------------

def slerp_reference(q0, q1, s):
    """Textbook quaternion SLERP on the short arc, written independently of the module."""
    q0, q1 = q0 / np.linalg.norm(q0), q1 / np.linalg.norm(q1)
    if q0 @ q1 < 0:
        q1 = -q1
    theta = np.arccos(np.clip(q0 @ q1, -1.0, 1.0))
    return (np.sin((1 - s) * theta) * q0 + np.sin(s * theta) * q1) / np.sin(theta)


def same_rotation(a, b, atol=1e-9):
    return (Rotation.from_quat(a) * Rotation.from_quat(b).inv()).magnitude() < atol


def test_slerp_endpoints_and_midpoint():
    start = Rotation.from_euler("xyz", [0.3, -0.2, 1.0]).as_quat()
    goal = Rotation.from_euler("xyz", [-0.5, 0.4, -2.0]).as_quat()
    plan = OrientationPlan(start, goal)
    assert same_rotation(plan.at(0.0), start) and same_rotation(plan.at(1.0), goal)
    assert same_rotation(plan.at(-3.0), start) and same_rotation(plan.at(7.0), goal)
    for s in (0.25, 0.5, 0.9):
        assert same_rotation(plan.at(s), slerp_reference(start, goal, s))
        scipy_mid = Slerp([0, 1], Rotation.from_quat([start, goal]))(s).as_quat()
        assert same_rotation(plan.at(s), scipy_mid)
    half = (Rotation.from_quat(plan.at(0.5)) * Rotation.from_quat(start).inv()).magnitude()
    assert np.isclose(half, plan.angle / 2)


def test_slerp_takes_the_short_way_for_a_sign_flipped_goal():
    start = Rotation.from_euler("z", 0.4).as_quat()
    plan = OrientationPlan(start, -Rotation.from_euler("z", 0.6).as_quat())
    assert np.isclose(plan.angle, 0.2)
    assert same_rotation(plan.at(0.5), Rotation.from_euler("z", 0.5).as_quat())


def test_angular_velocity_points_at_the_target_in_the_world_frame():
    current = Rotation.from_euler("xyz", [0.2, 1.1, -0.7])
    turn = np.array([0.1, -0.3, 0.25])
    target = Rotation.from_rotvec(turn) * current  # a world-frame turn applied to current
    omega = angular_velocity_toward(current.as_quat(), target.as_quat(), gain=2.0)
    np.testing.assert_allclose(omega, 2.0 * turn, atol=1e-12)
    assert np.allclose(angular_velocity_toward(current.as_quat(), current.as_quat(), 2.0), 0.0)


@pytest.mark.parametrize("bad", [[0.0, 0.0, 0.0, 0.0], [np.nan, 0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
def test_bad_quaternions_raise_a_typed_error(bad):
    with pytest.raises(KinematicsError):
        OrientationPlan(bad, [0.0, 0.0, 0.0, 1.0])
    with pytest.raises(KinematicsError):
        angular_velocity_toward(bad, [0.0, 0.0, 0.0, 1.0], 1.0)


def test_the_pinocchio_path_matches_scipy_rotations_on_random_orientations():
    """The executor's per-tick path (quaternion_at + a pin.Quaternion target) against scipy."""
    rng = np.random.default_rng(5)
    for _ in range(200):
        start, goal, current = Rotation.random(3, random_state=rng.integers(1 << 30))
        scale = rng.uniform(0.1, 3.0)            # unnormalised inputs are allowed
        plan = OrientationPlan(scale * start.as_quat(), -goal.as_quat())
        s = rng.uniform(0, 1)
        expected = Slerp([0, 1], Rotation.concatenate([start, goal]))(s)
        assert same_rotation(plan.at(s), expected.as_quat(), atol=1e-12)
        assert same_rotation(plan.quaternion_at(s).coeffs(), expected.as_quat(), atol=1e-12)
        reference = 2.0 * (expected * current.inv()).as_rotvec()
        for target in (plan.at(s), plan.quaternion_at(s)):
            np.testing.assert_allclose(angular_velocity_toward(current.as_quat(), target, 2.0), reference,
                                       atol=1e-11)


def test_a_jacobian_passed_in_gives_the_same_command():
    rng = np.random.default_rng(2)
    for _ in range(50):
        q = np.clip(MODEL.q_rest + rng.uniform(-0.5, 0.5, 7), MODEL.q_min, MODEL.q_max)
        v, w = rng.uniform(-0.2, 0.2, 3), rng.uniform(-1, 1, 3)
        config = IKConfig(dt=0.05)
        a = solve(MODEL, q, v, w, config)
        b = solve(MODEL, q, v, w, config, jacobian=MODEL.jacobian(q))
        assert np.array_equal(a.qdot, b.qdot) and a.locked == b.locked


def test_stoppable_speeds_travel_exactly_the_room_left_when_held_then_braked():
    from robots.ik import stoppable
    room, dt, braking = np.array([0.0, 0.01, 0.3, -0.2]), 0.05, (4.0, 4.0, 10.0, 4.0)
    v = stoppable(room, dt, braking)
    assert np.allclose(v * dt + v * v / (2.0 * np.array(braking)), np.maximum(room, 0.0))
    assert np.array_equal(stoppable(room, dt, ()), np.maximum(room, 0.0) / dt)    # not braking: one period

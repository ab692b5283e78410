"""robots.kinematics against PyBullet on the same URDF, and robots.panda.PandaConfig against the URDF."""

import numpy as np
import pinocchio as pin
import pybullet as p
import pytest
from scipy.spatial.transform import Rotation

from robots.errors import KinematicsError
from robots.kinematics import ArmModel
from robots.panda import PandaConfig

EE_LINK = 11          # panda_grasptarget in PyBullet
FINGER_JOINTS = (9, 10)


@pytest.fixture(scope="module")
def model():
    return ArmModel.panda()


@pytest.fixture(scope="module")
def bullet():
    client = p.connect(p.DIRECT)
    body = p.loadURDF(PandaConfig().urdf_path, useFixedBase=True, physicsClientId=client)
    yield client, body
    p.disconnect(client)


def set_bullet(bullet, q, fingers=0.02):
    client, body = bullet
    for j, value in enumerate(q):
        p.resetJointState(body, j, float(value), physicsClientId=client)
    for j in FINGER_JOINTS:
        p.resetJointState(body, j, fingers, physicsClientId=client)


def random_configurations(model, n, seed=0):
    return np.random.default_rng(seed).uniform(model.q_min, model.q_max, (n, model.nq))


def test_config_limits_are_the_urdf_limits(model):
    cfg = PandaConfig()
    full = pin.buildModelFromUrdf(cfg.urdf_path)
    arm = [full.getJointId(name) - 1 for name in cfg.joint_names]
    np.testing.assert_allclose(cfg.q_min, full.lowerPositionLimit[arm], atol=1e-12)
    np.testing.assert_allclose(cfg.q_max, full.upperPositionLimit[arm], atol=1e-12)
    np.testing.assert_allclose(cfg.v_max, full.velocityLimit[arm], atol=1e-12)
    fingers = [full.getJointId(name) - 1 for name in cfg.finger_joint_names]
    np.testing.assert_allclose(full.lowerPositionLimit[fingers], cfg.finger_min)
    np.testing.assert_allclose(full.upperPositionLimit[fingers], cfg.finger_max)
    assert model.nq == 7 and model.within_limits(cfg.q_rest)


def test_joint_order_is_pybullets(model, bullet):
    client, body = bullet
    names = [p.getJointInfo(body, j, physicsClientId=client)[1].decode() for j in range(7)]
    assert tuple(names) == model.joint_names == PandaConfig().joint_names
    assert p.getJointInfo(body, EE_LINK, physicsClientId=client)[12].decode() == "panda_grasptarget"


def test_fk_matches_pybullet(model, bullet):
    client, body = bullet
    worst_m, worst_rad = 0.0, 0.0
    for q in random_configurations(model, 60):
        set_bullet(bullet, q)
        state = p.getLinkState(body, EE_LINK, computeForwardKinematics=True, physicsClientId=client)
        position, quaternion = model.fk(q)
        worst_m = max(worst_m, np.linalg.norm(position - np.array(state[4])))
        relative = Rotation.from_quat(quaternion) * Rotation.from_quat(state[5]).inv()
        worst_rad = max(worst_rad, relative.magnitude())
        assert abs(np.linalg.norm(quaternion) - 1.0) < 1e-12
    assert worst_m <= 1e-6 and worst_rad <= 1e-6, (worst_m, worst_rad)


def test_jacobian_matches_pybullet(model, bullet):
    client, body = bullet
    for q in random_configurations(model, 20, seed=1):
        set_bullet(bullet, q)
        positions = [float(v) for v in q] + [0.02, 0.02]  # every movable joint, fingers included
        linear, angular = p.calculateJacobian(body, EE_LINK, [0.0, 0.0, 0.0], positions,
                                              [0.0] * 9, [0.0] * 9, physicsClientId=client)
        expected = np.vstack([np.array(linear)[:, :7], np.array(angular)[:, :7]])
        np.testing.assert_allclose(model.jacobian(q), expected, atol=1e-9)


def test_jacobian_is_the_derivative_of_fk(model):
    q = random_configurations(model, 1, seed=2)[0]
    J = model.jacobian(q)
    h = 1e-6
    for j in range(7):
        dq = np.zeros(7)
        dq[j] = h
        (p1, r1), (p0, r0) = model.fk(q + dq), model.fk(q - dq)
        np.testing.assert_allclose((p1 - p0) / (2 * h), J[:3, j], atol=1e-7)
        rotvec = (Rotation.from_quat(r1) * Rotation.from_quat(r0).inv()).as_rotvec()
        np.testing.assert_allclose(rotvec / (2 * h), J[3:, j], atol=1e-7)


def test_results_are_not_views_of_scratch_data(model):
    q1, q2 = random_configurations(model, 2, seed=3)
    position, quaternion = model.fk(q1)
    J = model.jacobian(q1)
    kept = position.copy(), quaternion.copy(), J.copy()
    model.fk(q2)
    model.jacobian(q2)
    for before, after in zip(kept, (position, quaternion, J)):
        np.testing.assert_array_equal(before, after)


@pytest.mark.parametrize("q", [[np.nan] + [0.0] * 6, [0.0] * 6 + [np.inf], [0.0] * 6, "abc", [[0.0] * 7]])
def test_bad_joint_positions_raise_a_typed_error(model, q):
    with pytest.raises(KinematicsError) as info:
        model.fk(q)
    assert info.value.code == "InvalidArgument"
    with pytest.raises(KinematicsError):
        model.jacobian(q)


def test_config_rejects_inconsistent_values():
    with pytest.raises(ValueError, match="q_rest"):
        PandaConfig(q_rest=(0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0))  # joint 4 above its 0 upper limit
    with pytest.raises(ValueError, match="v_max"):
        PandaConfig(v_max=(1.0,) * 6)

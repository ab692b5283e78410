"""The driver interface, on the kinematic mock: lifecycle, honest writes, integration, limits."""

import hashlib

import numpy as np
import pytest

from robots.driver import ACTIVE, INACTIVE, UNCONFIGURED, DriverConfigError, DriverError
from robots.kinematics import ArmModel
from robots.mock.config import MockConfig
from robots.mock.driver import MockDriver
from robots.panda.config import PandaConfig


@pytest.fixture(scope="module")
def model() -> ArmModel:
    return ArmModel.panda()


@pytest.fixture
def driver() -> MockDriver:
    """An arm whose acceleration and jerk limits never bind, so these tests see the integration
    and v_max alone (tests/unit/test_motion_limits.py covers the slew)."""
    d = MockDriver(MockConfig(rate_hz=100.0, arm=PandaConfig(a_max=(1e9,) * 7, j_max=(1e12,) * 7)))
    assert d.configure().ok and d.activate().ok
    return d


def test_lifecycle_goes_unconfigured_inactive_active_and_refuses_wrong_transitions():
    d = MockDriver()
    assert d.mode == UNCONFIGURED
    for wrong in ("activate", "deactivate"):
        result = d.transition(wrong)
        assert not result.ok and result.mode == UNCONFIGURED and "needs mode" in result.message
    assert d.configure() == d.configure().__class__(True, INACTIVE) and d.mode == INACTIVE
    refused = d.configure()
    assert not refused.ok and d.mode == INACTIVE and "unconfigured" in refused.message
    assert d.activate().ok and d.mode == ACTIVE
    assert not d.activate().ok and d.mode == ACTIVE
    assert d.deactivate().ok and d.mode == INACTIVE
    assert not d.transition("cleanup").ok and d.mode == INACTIVE


def test_read_and_advance_need_a_configured_driver():
    d = MockDriver()
    with pytest.raises(DriverError, match="configure"):
        d.read()
    with pytest.raises(DriverError, match="configure"):
        d.advance(0.01)


def test_description_names_the_arm_and_the_urdf_hash():
    desc = MockDriver(MockConfig(rate_hz=50.0, stepping="lockstep")).description
    assert desc.driver == "mock" and desc.n_joints == 7 and desc.joint_names[0] == "panda_joint1"
    assert desc.rate_hz == 50.0 and desc.period == 0.02 and desc.stepping == "lockstep"
    assert desc.urdf.lstrip().startswith("<?xml") and "panda_grasptarget" in desc.urdf   # the text itself
    assert desc.urdf_sha256 == hashlib.sha256(desc.urdf.encode()).hexdigest() and desc.ee_frame == "panda_grasptarget"


def test_velocity_is_integrated_and_the_pose_is_the_model_fk(driver, model):
    q0 = driver.read().q
    qdot = np.array([0.2, -0.1, 0.0, 0.3, 0.0, 0.1, -0.2])
    written = driver.write(qdot, -1.0)
    assert written.ok and np.array_equal(written.qdot_sent, qdot)
    for _ in range(10):
        driver.advance(0.01)
    r = driver.read()
    np.testing.assert_allclose(r.q, q0 + 0.1 * qdot, atol=1e-12)
    np.testing.assert_allclose(r.qd, qdot, atol=1e-9)
    assert r.t == pytest.approx(0.1)
    position, orientation = model.fk(r.q)
    np.testing.assert_allclose(r.ee_position, position, atol=1e-12)
    np.testing.assert_allclose(r.ee_orientation_xyzw, orientation, atol=1e-12)


def test_write_scales_into_v_max_keeping_the_direction(driver):
    qdot = np.array([10.0, 5.0, 0.0, 0.0, 0.0, 0.0, -1.0])
    written = driver.write(qdot, -1.0)
    v_max = np.array(driver.description.v_max)
    assert written.ok and np.all(np.abs(written.qdot_sent) <= v_max + 1e-12)
    assert abs(written.qdot_sent[0]) == pytest.approx(v_max[0])
    np.testing.assert_allclose(written.qdot_sent / np.linalg.norm(written.qdot_sent), qdot / np.linalg.norm(qdot))


@pytest.mark.parametrize("bad", [[np.nan] + [0.0] * 6, [np.inf] + [0.0] * 6, [0.1] * 6, "fast"])
def test_malformed_or_non_finite_writes_send_zero(driver, bad):
    driver.write([0.5] * 7, -1.0)
    written = driver.write(bad, -1.0)
    assert not written.ok and not written.qdot_sent.any() and written.message
    q0 = driver.read().q
    driver.advance(0.1)
    np.testing.assert_array_equal(driver.read().q, q0)


def test_an_inactive_driver_sends_zero_and_stops_what_was_moving(driver):
    driver.write([0.5] * 7, -1.0)
    assert driver.deactivate().ok
    q0 = driver.read().q
    written = driver.write([0.5] * 7, 1.0)
    assert not written.ok and not written.qdot_sent.any() and "inactive" in written.message
    driver.advance(0.1)
    r = driver.read()
    np.testing.assert_array_equal(r.q, q0)
    assert not r.qd.any() and r.gripper_width == pytest.approx(0.08)


def test_joints_stop_at_their_position_limits(driver):
    driver.write([0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0], -1.0)   # joint 4: from -2.356 up to its q_max 0
    for _ in range(150):
        driver.advance(0.01)
    r = driver.read()
    assert r.q[3] == driver.description.q_max[3]
    assert r.qd[3] == 0.0


def test_gripper_closes_and_opens_at_a_finite_speed(driver):
    assert driver.read().gripper_width == pytest.approx(0.08)
    assert driver.write(np.zeros(7), 1.0).gripper_sent == 1.0
    driver.advance(0.2)
    assert driver.read().gripper_width == pytest.approx(0.06)       # 0.1 m/s
    driver.advance(1.0)
    assert driver.read().gripper_width == 0.0
    driver.write(np.zeros(7), -1.0)
    driver.advance(0.3)
    assert driver.read().gripper_width == pytest.approx(0.03)


@pytest.mark.parametrize("changes", [dict(rate_hz=0.0), dict(rate_hz=1e-300), dict(rate_hz=1e300), dict(stepping="hardware"), dict(q0=(0.0,) * 3),
                                     dict(q0=(0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0)), dict(gripper_speed=float("nan"))])
def test_bad_settings_are_refused_by_name(changes):
    with pytest.raises(DriverConfigError, match="MockConfig"):
        MockConfig(**changes)


@pytest.mark.parametrize("field, value", [("v_max", float("inf")), ("v_max", float("nan")), ("v_max", 0.0),
                                          ("v_max", -2.0), ("q_min", float("-inf")), ("q_max", -3.0)])
def test_a_description_whose_limits_would_hold_nothing_is_refused(field, value):
    from dataclasses import replace

    description = MockDriver().description
    limits = list(getattr(description, field))
    limits[0] = value
    with pytest.raises(DriverConfigError, match=field.replace("q_max", "q_min < q_max")):
        replace(description, **{field: tuple(limits)})
    with pytest.raises(DriverConfigError, match="position_sigma"):
        replace(description, position_sigma=float("nan"))

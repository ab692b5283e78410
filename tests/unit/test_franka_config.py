"""FrankaConfig's validation, the description the Franka driver builds from what an arm reports
(no arm needed: a URDF text and a TCP), and the `cascade driver` / `cascade franka-sim` flags
that are refused before anything connects."""

import math

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robots.driver import DriverConfigError
from robots.franka.config import READY_POSE, FrankaConfig
from robots.franka.description import _rpy, describe, with_tcp
from robots.franka.fr3 import FR3
from robots.kinematics import ArmModel
from robots.protocol.description import driver_info
from service.plausibility import arm_model
from tools.cli import main


def test_defaults_are_a_cautious_start_for_a_real_arm():
    c = FrankaConfig(host="172.16.0.2")
    assert (c.rate_hz, c.relative_dynamics_factor, c.realtime_config) == (50.0, 0.2, "enforce")
    assert c.collision_torque_nm == (20.0,) * 7 and c.collision_force_n == (30.0,) * 6
    assert c.command_hold_ms == 100 and c.q_rest == READY_POSE
    assert 2 * c.period <= c.command_hold_s <= 1.0


@pytest.mark.parametrize("overrides, field", [
    (dict(host=""), "host"),
    (dict(rate_hz=0.0), "rate_hz"),
    (dict(rate_hz=2000.0), "rate_hz"),
    (dict(rate_hz=math.nan), "rate_hz"),
    (dict(relative_dynamics_factor=0.0), "relative_dynamics_factor"),
    (dict(relative_dynamics_factor=1.5), "relative_dynamics_factor"),
    (dict(command_hold_s=0.02), "command_hold_s"),          # under two periods at 50 Hz
    (dict(command_hold_s=2.0), "command_hold_s"),
    (dict(state_timeout_s=0.01), "state_timeout_s"),
    (dict(state_timeout_s=59.0), "state_timeout_s"),           # a frozen link reported a minute late
    (dict(collision_torque_nm=(20.0, 20.0)), "collision_torque_nm"),
    (dict(collision_torque_nm=-1.0), "collision_torque_nm"),
    (dict(collision_torque_nm=2000.0), "collision_torque_nm"),          # a typo of 20: detection off, silently
    (dict(collision_torque_nm=(20.0,) * 6 + (200.0,)), "collision_torque_nm"),
    (dict(collision_force_n=30000.0), "collision_force_n"),
    (dict(collision_force_n=(30.0,) * 7), "collision_force_n"),
    (dict(gripper_speed=0.5), "gripper_speed"),
    (dict(gripper_force=500.0), "gripper_force"),
    (dict(realtime_config="sometimes"), "realtime_config"),
    (dict(q_rest=(0.0, math.inf, 0, 0, 0, 0, 0)), "q_rest"),
    (dict(rate_hz=True), "rate_hz"),                        # a bool is not a rate, though Python counts it as 1
    (dict(collision_force_n=(True,) * 6), "collision_force_n"),
    (dict(gripper="no"), "gripper"),                        # any truthy value used to mean a Hand
    (dict(q_rest=None), "q_rest"), (dict(q_rest=5.0), "q_rest"), (dict(collision_torque_nm=None), "collision_torque"),
    (dict(connect_timeout_s=0.0), "connect_timeout_s"), (dict(stop_timeout_s=3600.0), "stop_timeout_s"),
])
def test_each_bad_setting_is_refused_by_name(overrides, field):
    with pytest.raises(DriverConfigError, match=field):
        FrankaConfig(**{"host": "172.16.0.2", **overrides})


def test_thresholds_take_one_value_or_one_per_axis():
    c = FrankaConfig(host="h", collision_torque_nm=(20, 20, 18, 18, 16, 14, 12), collision_force_n=25)
    assert c.collision_torque_nm == (20.0, 20.0, 18.0, 18.0, 16.0, 14.0, 12.0) and c.collision_force_n == (25.0,) * 6


# --- the description, from a URDF text and a TCP --------------------------------------------------
def chain_urdf(name: str = "fr3") -> str:
    """A 7-joint chain shaped like franky's hand-less model: link0..link7, then link8 fixed."""
    parts = [f'<?xml version="1.0" ?>\n<robot name="{name}">\n  <link name="link0"/>\n']
    for i in range(1, 8):
        axis = "0 0 1" if i % 2 else "0 1 0"
        parts.append(f'  <joint name="joint{i}" type="revolute">\n    <origin xyz="0 0.0{i} 0.1" rpy="0.{i} 0 0"/>\n'
                     f'    <parent link="link{i - 1}"/>\n    <child link="link{i}"/>\n    <axis xyz="{axis}"/>\n'
                     f'    <limit lower="-2.8" upper="2.8" velocity="2.6" effort="87"/>\n  </joint>\n'
                     f'  <link name="link{i}"/>\n')
    parts.append('  <joint name="joint8" type="fixed">\n    <origin xyz="0 0 0.107"/>\n    <parent link="link7"/>\n'
                 '    <child link="link8"/>\n  </joint>\n  <link name="link8"/>\n</robot>\n')
    return "".join(parts)


V, A, J = (2.175,) * 4 + (2.61,) * 3, (15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0), (5000.0,) * 7
TCP = ((0.0, 0.0, 0.1034), (0.0, 0.0, -0.38268343236, 0.92387953251))   # franky-sim's F_T_EE: the hand's


def test_the_tcp_becomes_a_frame_on_the_flange_and_fk_lands_on_it():
    d = describe(chain_urdf(), TCP, V, A, J, FrankaConfig(host="h", relative_dynamics_factor=0.5))
    assert d.ee_frame == "fr3_ee" and d.joint_names == tuple(f"joint{i}" for i in range(1, 8))
    assert d.v_max == tuple(min(0.5 * v, 2.6) for v in V)
    # franky reports the Panda's 15-20 rad/s^2 (and 7500-10000 rad/s^3) for an FR3 too: the FR3's 10 and 5000 hold
    assert d.a_max == tuple(0.5 * min(a, 10.0) for a in A) and d.j_max == (2500.0,) * 7
    assert (d.q_min, d.q_max) == (tuple(max(-2.8, q) for q in FR3.q_min), tuple(min(2.8, q) for q in FR3.q_max))
    other = describe(chain_urdf("another_arm"), TCP, V, A, J, FrankaConfig(host="h", relative_dynamics_factor=0.5))
    assert other.a_max == tuple(0.5 * a for a in A) and (other.q_min, other.q_max) == ((-2.8,) * 7, (2.8,) * 7)
    # a Hand's width tells a held object from none; without one it reads 0 and tells nothing
    assert d.grasp_sensing and not describe(chain_urdf(), TCP, V, A, J, FrankaConfig(host="h", gripper=False)).grasp_sensing
    model = ArmModel.of(d)
    q = np.array([0.3, -0.5, 0.2, -1.9, 0.4, 1.6, 0.7])
    pin.forwardKinematics(model.model, model.data, q)
    pin.updateFramePlacements(model.model, model.data)
    o_t_flange = model.data.oMf[model.model.getFrameId("link8")]
    expected = o_t_flange * pin.XYZQUATToSE3(np.array(TCP[0] + TCP[1]))     # O_T_EE = O_T_F * F_T_EE
    position, quaternion = model.fk(q)
    np.testing.assert_allclose(position, expected.translation, atol=1e-12)
    assert abs(abs(np.dot(quaternion, pin.Quaternion(expected.rotation).coeffs())) - 1) < 1e-12
    info_model, why = arm_model(driver_info(d, "fr0"))
    assert info_model is not None, why


def test_a_urdf_that_is_not_a_franka_is_refused():
    with pytest.raises(DriverConfigError, match="does not parse"):
        with_tcp("<robot", *TCP)
    with pytest.raises(DriverConfigError, match="already has a link"):
        with_tcp(chain_urdf().replace('<link name="link0"/>', '<link name="link0"/><link name="fr3_ee"/>'), *TCP)
    six = chain_urdf().replace('type="revolute">\n    <origin xyz="0 0.07', 'type="fixed">\n    <origin xyz="0 0.07')
    with pytest.raises(DriverConfigError, match="6 movable joints"):
        describe(six, TCP, V, A, J, FrankaConfig(host="h"))
    with pytest.raises(DriverConfigError, match="q_rest"):
        describe(chain_urdf(), TCP, V, A, J, FrankaConfig(host="h", q_rest=(0.0, 0, 0, -3.0, 0, 0, 0)))


unit = st.tuples(*[st.floats(-1, 1, allow_nan=False)] * 4).filter(lambda q: sum(v * v for v in q) > 1e-3)


@settings(max_examples=300, deadline=None)
@given(unit)
def test_every_tcp_orientation_survives_the_urdf_rpy(q):
    """URDF rpy of any unit quaternion, read back the way the URDF parser reads it, is the
    same rotation (gimbal lock included)."""
    quaternion = np.array(q) / np.linalg.norm(q)
    x, y, z, w = quaternion
    expected = pin.Quaternion(w, x, y, z).toRotationMatrix()
    np.testing.assert_allclose(pin.rpy.rpyToMatrix(*_rpy(quaternion)), expected, atol=1e-9)


@pytest.mark.parametrize("pitch", [math.pi / 2, -math.pi / 2])
def test_gimbal_lock_orientations_survive_too(pitch):
    rotation = pin.rpy.rpyToMatrix(0.3, pitch, -0.4)
    quaternion = pin.Quaternion(rotation).coeffs()
    np.testing.assert_allclose(pin.rpy.rpyToMatrix(*_rpy(quaternion)), rotation, atol=1e-9)


# --- flags refused before anything connects --------------------------------------------------------
@pytest.mark.parametrize("argv, message", [
    (["driver", "--kind", "mock", "--robot", "r0", "--host", "172.16.0.2"], "only --kind franka"),
    (["driver", "--kind", "franka", "--robot", "r0"], "needs --host"),
    (["driver", "--kind", "franka", "--robot", "r0", "--host", "h", "--lockstep"], "--lockstep"),
    (["driver", "--kind", "franka", "--robot", "r0", "--host", "h", "--collision-torque", "a,b"], "--collision-torque"),
    (["driver", "--kind", "franka", "--robot", "r0", "--host", "h", "--relative-dynamics-factor", "3"],
     "relative_dynamics_factor"),
    (["franka-sim", "--host", "10.0.0.7"], "not a loopback address"),
    (["driver", "--kind", "franka", "--robot", "r0", "--host", "h", "--no-gripper", "--gripper-speed", "0.05"],
     "--no-gripper says there is none"),
    (["driver", "--kind", "franka", "--robot", "r0", "--host", "h", "--connect-timeout", "nan"], "connect_timeout_s"),
    (["driver", "--kind", "mock", "--robot", "r0", "--connect-timeout", "5"], "only --kind franka"),
])
def test_bad_flags_are_refused_with_the_reason(argv, message, capsys):
    assert main(argv) == 2
    assert message in capsys.readouterr().err

"""The checks a robot state passes before the executor acts on it (service/plausibility.py)."""

import math

import msgspec
import numpy as np
import pytest

from robots.driver import urdf_sha256
from robots.kinematics import ArmModel
from robots.mock.config import MockConfig
from robots.mock.driver import MockDriver
from robots.protocol.description import driver_info
from robots.protocol import messages as m
from service.plausibility import CODES, Throttle, arm_model, check


@pytest.fixture(scope="module")
def model():
    return ArmModel.panda()


def state(model, q=None, qd=None, position=None, quaternion=None, t=1.0, mode="active"):
    q = np.array(model.q_rest if q is None else q, dtype=float)
    p, o = model.fk(q)
    p = p if position is None else position
    o = o if quaternion is None else quaternion
    return m.RobotState(timestamp=m.now(), seq=1, t=t,
                        joints=m.JointStates(list(model.joint_names), q.tolist(),
                                             [0.0] * 7 if qd is None else list(qd)),
                        ee_pose=m.PoseInFrame(m.now(), "world", m.Pose(m.Vector3(*map(float, p)),
                                                                      m.Quaternion(*map(float, o)))),
                        gripper_width=0.08, mode=mode)


def code(reason: str) -> str:
    assert reason.partition(":")[0] in CODES, reason
    return reason.partition(":")[0]


def test_a_true_state_passes(model):
    assert check(state(model), model, None, None) == ""
    assert check(state(model, t=2.0), model, None, 1.0) == ""


def test_the_probes_states_are_refused_with_their_reason(model):
    far = np.array([100.0, 0.0, 0.5])
    cases = {
        "STATE_QUATERNION": state(model, quaternion=(1.0, 1.0, 1.0, 1.0)),
        "STATE_POSE": state(model, position=far),
        "STATE_JOINT_LIMITS": state(model, q=np.array(model.q_rest) + np.array([0, 0, 0, 0, 0, 0, 1e3])),
        "STATE_JOINT_SPEED": state(model, qd=[0, 0, 0, 0, 0, 0, 50.0]),
    }
    for expected, s in cases.items():
        assert code(check(s, model, None, None)) == expected
    huge = state(model, position=np.array([1e308, 0.0, 0.0]))
    assert code(check(huge, model, None, None)) == "STATE_POSE"


def test_during_a_goal_a_state_with_no_description_to_check_it_by_is_refused(model):
    assert check(state(model), None, None, None) == ""        # before a goal: the description may still come
    assert code(check(state(model, t=2.0), None, None, 1.0)) == "STATE_UNDESCRIBED"


def test_during_a_goal_time_must_not_run_back_and_the_driver_must_be_active(model):
    assert code(check(state(model, t=0.5), model, None, 1.0)) == "STATE_TIME_BACKWARDS"
    assert check(state(model, t=1.0), model, None, 1.0) == ""          # a republished state
    assert code(check(state(model, mode="inactive"), model, None, -math.inf)) == "STATE_NOT_ACTIVE"
    assert check(state(model, mode="inactive"), model, None, None) == ""   # idle: any mode


def test_the_pose_tolerance_follows_the_drivers_sensor(model):
    q = np.array(model.q_rest)
    p, _ = model.fk(q)
    off = state(model, position=p + np.array([0.05, 0.0, 0.0]))
    assert code(check(off, model, _info(0.0), None)) == "STATE_POSE"
    assert check(off, model, _info(0.01), None) == ""      # 5 cm is within 2 cm + 6 sigma of a 1 cm sensor


def test_throttle_admits_one_per_period_and_counts_the_rest():
    t = Throttle(period_s=1.0)
    assert t.admit("A", 0.0) == 0
    assert [t.admit("A", 0.1 * i) for i in range(1, 10)] == [None] * 9
    assert t.admit("B", 0.5) == 0                       # another reason has its own budget
    assert t.admit("A", 1.0) == 9
    assert t.admit("A", 1.5) is None


def test_the_state_timeout_is_a_few_driver_periods_unless_configured():
    from service.driver_settings import state_timeout

    def info(rate, stepping):
        return msgspec.structs.replace(_info(), rate_hz=rate, stepping=stepping)

    assert state_timeout(None, info(5.0, "realtime")) == pytest.approx(0.4)         # two periods
    assert state_timeout(None, info(20.0, "realtime")) == pytest.approx(0.25)       # the jitter floor
    assert state_timeout(None, info(1000.0, "hardware")) == pytest.approx(0.25)
    assert state_timeout(None, info(20.0, "lockstep")) == pytest.approx(0.5)
    assert state_timeout(None, None) == pytest.approx(1.0)                          # no description yet
    assert state_timeout(0.3, info(20.0, "realtime")) == pytest.approx(0.3)


def _info(sigma: float = 0.0) -> m.DriverInfo:
    info = driver_info(MockDriver(MockConfig(rate_hz=20.0)).description, "r", mode="active")
    return msgspec.structs.replace(info, position_sigma=sigma)


def _refusal(info: m.DriverInfo) -> str:
    model, reason = arm_model(info)
    assert (model is None) == bool(reason)
    return reason


def test_a_description_the_service_cannot_act_on_is_refused_whole():
    good = _info()
    model, reason = arm_model(good)
    assert reason == "" and model.nq == 7 and model.ee_frame == "panda_grasptarget"
    bad = [("v_max", good.v_max[:6]), ("j_max", [5e-324] * 7), ("position_sigma", 1e308), ("rate_hz", 5e-324),
           ("q_min", good.q_max), ("joint_names", good.joint_names[:6]), ("q_rest", [0.0] * 3),
           ("q_rest", [*good.q_rest[:6], 8.9e307])]     # a rest posture beyond the limits (found by the fuzz bench)
    for field, value in bad:
        assert _refusal(msgspec.structs.replace(good, **{field: value})), (field, value)
    assert _refusal(msgspec.structs.replace(good, a_max=[], j_max=[])) == ""   # unknown: fine


def test_a_description_whose_urdf_does_not_fit_it_is_refused_with_the_reason():
    good = _info()
    forged = good.urdf.replace('name="panda_joint7"', 'name="wrist"')
    cases = {
        "urdf_sha256 is not the hash": msgspec.structs.replace(good, urdf=forged),
        "does not parse": msgspec.structs.replace(good, urdf="<robot", urdf_sha256=urdf_sha256("<robot")),
        "no joint panda_joint7": msgspec.structs.replace(good, urdf=forged, urdf_sha256=urdf_sha256(forged)),
        "no frame 'tcp'": msgspec.structs.replace(good, ee_frame="tcp"),
        "beyond the URDF's": msgspec.structs.replace(good, q_max=[3.5] * 7),
        "above the URDF's": msgspec.structs.replace(good, v_max=[3.0] * 7),
    }
    for expected, info in cases.items():
        assert expected in _refusal(info), expected

"""Shared by the limits tests: the Panda's model and joint limits, a trained cascade, and command checks."""

import numpy as np
import pytest

from robots.ik import IKConfig
from robots.kinematics import ArmModel
from robots.panda.config import PandaConfig
from service.executor import ExecutorConfig, Observation
from service.limits import JointLimits
from skills import TrainConfig, learn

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


def stretched(model, sigma_wanted: float) -> np.ndarray:
    """An elbow nearly straight (joint 4 near 0): sigma_min(J) falls as it straightens."""
    for q4 in np.linspace(-0.8, -0.0, 400):
        q = np.array([0.0, 0.3, 0.0, q4, 0.0, 1.5, 0.785])
        if np.linalg.svd(model.jacobian(q), compute_uv=False)[-1] <= sigma_wanted:
            return q
    raise AssertionError(f"no stretched posture with sigma_min <= {sigma_wanted}")


def at_rest(model, t: float, q=None, width: float = 0.08) -> Observation:
    q = model.q_rest if q is None else q
    pos, quat = model.fk(q)
    return Observation(t, np.array(q, float), np.zeros(7), pos, quat, width)

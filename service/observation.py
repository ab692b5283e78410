"""What the executor observes of the arm, checked before a step uses it.

`observation(state)` turns a driver's RobotState into one; the in-process evaluator builds its
own from the simulated world. `check_observation` is the step's first act: every field of the
right shape and finite, or InvalidArgument naming the field, so a NaN pose changes nothing.
"""

import math
from dataclasses import dataclass

import numpy as np

from robots.protocol import messages as m
from robots.protocol.description import ee_pose_of
from skills.errors import InvalidArgument


@dataclass(frozen=True)
class Observation:
    t: float
    q: np.ndarray                # (nq,) joint positions, nq the arm model's
    qd: np.ndarray               # (nq,) joint velocities
    ee_position: np.ndarray      # (3,) as the controller receives it (may be noisy)
    ee_orientation: np.ndarray   # (4,) xyzw
    gripper_width: float         # m



def observation(state: m.RobotState) -> Observation:
    position, orientation = ee_pose_of(state)
    return Observation(state.t, np.array(state.joints.position), np.array(state.joints.velocity),
                       np.array(position), np.array(orientation), state.gripper_width)


def check_observation(obs: Observation, nq: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """q, qd (nq joints each), ee_position, ee_orientation as float arrays, or InvalidArgument
    naming the field."""
    try:
        q, qd = np.asarray(obs.q, dtype=float), np.asarray(obs.qd, dtype=float)
        p, o = np.asarray(obs.ee_position, dtype=float), np.asarray(obs.ee_orientation, dtype=float)
        # One finite sum proves every entry finite; anything else (a bad shape, a NaN, an
        # overflowing sum of finite values) goes to the field-by-field check below.
        if (q.shape == (nq,) and qd.shape == (nq,) and p.shape == (3,) and o.shape == (4,)
                and math.isfinite(sum(q.tolist()) + sum(qd.tolist()) + sum(p.tolist()) + sum(o.tolist())
                                  + obs.t + obs.gripper_width)):
            return q, qd, p, o
    except (TypeError, ValueError, OverflowError):
        pass
    return _check_each_field(obs, nq)


def _check_each_field(obs: Observation, nq: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    arrays = []
    for name, size in (("q", nq), ("qd", nq), ("ee_position", 3), ("ee_orientation", 4)):
        try:
            value = np.asarray(getattr(obs, name), dtype=float)
        except (TypeError, ValueError):
            value = None
        # A finite sum proves every entry finite; np.isfinite only settles the rare rest (overflow).
        if (value is None or value.shape != (size,)
                or not (math.isfinite(sum(value.tolist())) or np.isfinite(value).all())):
            raise InvalidArgument(f"observation.{name}: expected ({size},) finite values, got {value!r}")
        arrays.append(value)
    try:
        scalars_finite = math.isfinite(obs.t) and math.isfinite(obs.gripper_width)
    except (TypeError, OverflowError):      # None, a string, an int beyond any float
        scalars_finite = False
    if not scalars_finite:
        raise InvalidArgument(f"observation.t and observation.gripper_width must be finite numbers, got "
                              f"{repr(obs.t)[:40]} and {repr(obs.gripper_width)[:40]}")
    return tuple(arrays)

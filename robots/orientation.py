"""Orientation along a segment: SLERP from the start orientation to the subgoal's, and the
angular velocity that turns the end effector toward a target orientation.

Quaternions are xyzw (scipy's and PyBullet's order) and need not be normalised.
"""

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from robots.errors import KinematicsError, float_array


def _rotation(quaternion, name: str) -> Rotation:
    q = float_array(quaternion, (4,), f"{name} (x, y, z, w)")
    if not np.isfinite(q).all() or not np.linalg.norm(q) > 1e-9:
        raise KinematicsError(f"{name} must be a finite, non-zero quaternion, got {q}")
    return Rotation.from_quat(q)


class OrientationPlan:
    """Shortest-arc SLERP from `q_start` (s = 0) to `q_goal` (s = 1)."""

    def __init__(self, q_start, q_goal):
        self.start = _rotation(q_start, "q_start")
        self.goal = _rotation(q_goal, "q_goal")
        self._slerp = Slerp([0.0, 1.0], Rotation.concatenate([self.start, self.goal]))

    def at(self, s: float) -> np.ndarray:
        """Orientation xyzw at progress s; s is clipped to [0, 1] (NaN is an error)."""
        s = float(s)
        if s != s:
            raise KinematicsError("progress s must be a number, got NaN")
        return self._slerp(min(max(s, 0.0), 1.0)).as_quat()

    @property
    def angle(self) -> float:
        """Rotation angle (rad) from start to goal along the plan."""
        return float((self.goal * self.start.inv()).magnitude())


def angular_velocity_toward(q_current, q_target, gain: float) -> np.ndarray:
    """World-frame angular velocity (3,) = gain x rotation vector of R_target R_current^T.

    The rotation vector has angle <= pi, so this turns the short way round.
    """
    if not (np.isfinite(gain) and gain >= 0):
        raise KinematicsError(f"gain must be finite and >= 0, got {gain}")
    error = _rotation(q_target, "q_target") * _rotation(q_current, "q_current").inv()
    return gain * error.as_rotvec()

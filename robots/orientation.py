"""Orientation along a segment: SLERP from the start orientation to the subgoal's, and the
angular velocity that turns the end effector toward a target orientation.

Quaternions are xyzw (scipy's, PyBullet's and Pinocchio's coefficient order) and need not be
normalised. The algebra is Pinocchio's (Eigen's quaternions: `slerp`, `log3` on a quaternion):
the executor calls this every control tick, and scipy's `Rotation`/`Slerp` objects cost about
40 µs per construction, several times the whole tick budget.
"""

import math

import numpy as np
import pinocchio as pin

from robots.errors import KinematicsError, float_array


def _quaternion(quaternion, name: str) -> pin.Quaternion:
    """A unit `pin.Quaternion` from xyzw coefficients, or KinematicsError."""
    q = float_array(quaternion, (4,), f"{name} (x, y, z, w)")
    x, y, z, w = q.tolist()
    norm = math.hypot(x, y, z, w)   # NaN or inf for NaN or Inf entries
    if not (math.isfinite(norm) and norm > 1e-9):
        raise KinematicsError(f"{name} must be a finite, non-zero quaternion, got {q}")
    # Identity() and four setters cost 60 % of the constructor, whose boost.python overload
    # resolution tries every signature; the values are those of pin.Quaternion(q / norm).
    unit = pin.Quaternion.Identity()
    unit.x, unit.y, unit.z, unit.w = x / norm, y / norm, z / norm, w / norm
    return unit


class OrientationPlan:
    """Shortest-arc SLERP from `q_start` (s = 0) to `q_goal` (s = 1)."""

    def __init__(self, q_start, q_goal):
        self.start = _quaternion(q_start, "q_start")
        self.goal = _quaternion(q_goal, "q_goal")

    def quaternion_at(self, s: float) -> pin.Quaternion:
        """`at` as a `pin.Quaternion` (no copy into numpy), for callers that go on computing."""
        s = float(s)
        if s != s:
            raise KinematicsError("progress s must be a number, got NaN")
        # Eigen's slerp flips the sign of the goal when the dot product is negative: short arc.
        return self.start.slerp(min(max(s, 0.0), 1.0), self.goal)

    def at(self, s: float) -> np.ndarray:
        """Orientation xyzw at progress s; s is clipped to [0, 1] (NaN is an error)."""
        return self.quaternion_at(s).coeffs().copy()

    @property
    def angle(self) -> float:
        """Rotation angle (rad) from start to goal along the plan."""
        return float(self.start.angularDistance(self.goal))


def angular_velocity_toward(q_current, q_target, gain: float) -> np.ndarray:
    """World-frame angular velocity (3,) = gain x rotation vector of R_target R_current^T.

    `q_target` may also be a `pin.Quaternion` (as `OrientationPlan.quaternion_at` returns).
    The quaternion logarithm has angle <= pi, so this turns the short way round.
    """
    if not (math.isfinite(gain) and gain >= 0):
        raise KinematicsError(f"gain must be finite and >= 0, got {gain}")
    return gain * rotation_toward(q_current, q_target)


def rotation_toward(q_current, q_target) -> np.ndarray:
    """The rotation vector (3,) of R_target R_current^T, rad: `angular_velocity_toward` before
    the gain, for callers that scale it themselves (the executor, in Python floats)."""
    target = q_target if isinstance(q_target, pin.Quaternion) else _quaternion(q_target, "q_target")
    return pin.log3(target * _quaternion(q_current, "q_current").conjugate())

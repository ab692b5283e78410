"""Orientation along a segment: SLERP from the start orientation to the subgoal's, and the
angular velocity that turns the end effector toward a target orientation.

Quaternions are xyzw (scipy's, PyBullet's and Pinocchio's coefficient order) and need not be
normalised. The algebra is Pinocchio's (Eigen's quaternions: `slerp`, `log3` on a quaternion):
the executor calls this every control tick, and scipy's `Rotation`/`Slerp` objects cost about
40 µs per construction, several times the whole tick budget. `OrientationPlan.rotation_at`,
the executor's per-tick query, does the same algebra in Python floats: on 4 numbers each
Pinocchio call costs more than the arithmetic.
"""

import math

import numpy as np
import pinocchio as pin

from robots.errors import KinematicsError, float_array

_EPS = float(np.finfo(float).eps)
_SLERP_ONE = 1.0 - _EPS   # Eigen's slerp interpolates linearly from |start . goal| >= this on


def _unit(quaternion, name: str) -> tuple[float, float, float, float]:
    """Unit xyzw coefficients as floats, or KinematicsError."""
    q = float_array(quaternion, (4,), f"{name} (x, y, z, w)")
    x, y, z, w = q.tolist()
    norm = math.hypot(x, y, z, w)   # NaN or inf for NaN or Inf entries
    if not (math.isfinite(norm) and norm > 1e-9):
        raise KinematicsError(f"{name} must be a finite, non-zero quaternion, got {q}")
    return x / norm, y / norm, z / norm, w / norm


def _quaternion(quaternion, name: str) -> pin.Quaternion:
    """A unit `pin.Quaternion` from xyzw coefficients, or KinematicsError."""
    return _pin(_unit(quaternion, name))


def _pin(unit: tuple[float, float, float, float]) -> pin.Quaternion:
    # Identity() and four setters cost 60 % of the constructor, whose boost.python overload
    # resolution tries every signature; the values are those of pin.Quaternion(q / norm).
    quaternion = pin.Quaternion.Identity()
    quaternion.x, quaternion.y, quaternion.z, quaternion.w = unit
    return quaternion


class OrientationPlan:
    """Shortest-arc SLERP from `q_start` (s = 0) to `q_goal` (s = 1)."""

    def __init__(self, q_start, q_goal):
        self._start, self._goal = _unit(q_start, "q_start"), _unit(q_goal, "q_goal")
        self.start, self.goal = _pin(self._start), _pin(self._goal)
        # What Eigen's slerp derives from the two ends alone, once per plan.
        d = sum(a * b for a, b in zip(self._start, self._goal))
        self._sign = -1.0 if d < 0.0 else 1.0
        self._theta = math.acos(abs(d)) if abs(d) < _SLERP_ONE else None
        self._sin_theta = None if self._theta is None else math.sin(self._theta)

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

    def rotation_at(self, s: float, q_current) -> tuple[float, float, float]:
        """`rotation_toward(q_current, self.quaternion_at(s))` as three floats: Eigen's slerp
        and Pinocchio's quaternion log3, with the plan's constants computed once."""
        s = float(s)
        if s != s:
            raise KinematicsError("progress s must be a number, got NaN")
        s = 0.0 if s < 0.0 else 1.0 if s > 1.0 else s   # min(max(s, 0), 1), at a tenth of its cost
        if self._theta is None:
            scale0, scale1 = 1.0 - s, s
        else:
            scale0 = math.sin((1.0 - s) * self._theta) / self._sin_theta
            scale1 = math.sin(s * self._theta) / self._sin_theta
        scale1 *= self._sign
        (x0, y0, z0, w0), (x1, y1, z1, w1) = self._start, self._goal
        target = (scale0 * x0 + scale1 * x1, scale0 * y0 + scale1 * y1, scale0 * z0 + scale1 * z1,
                  scale0 * w0 + scale1 * w1)
        return _log3_of_product(target, _unit(q_current, "q_current"))


def _log3_of_product(a, b) -> tuple[float, float, float]:
    """log3(a * conjugate(b)) for unit xyzw quaternions, as Pinocchio computes it outside its
    Taylor branch (which only differs from it by rounding: it is taken where the series is exact
    to machine precision)."""
    (ax, ay, az, aw), (bx, by, bz, bw) = a, b
    # Hamilton product a * (-bx, -by, -bz, bw)
    w = aw * bw + ax * bx + ay * by + az * bz
    x = -aw * bx + ax * bw - ay * bz + az * by
    y = -aw * by + ay * bw - az * bx + ax * bz
    z = -aw * bz + az * bw - ax * by + ay * bx
    if w < 0.0:   # the same rotation with w >= 0: angle <= pi, the short way round
        w, x, y, z = -w, -x, -y, -z
    half = math.atan2(math.sqrt(x * x + y * y + z * z + _EPS * _EPS), w)
    gain = 2.0 * half / math.sin(half)
    return gain * x, gain * y, gain * z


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
    the gain."""
    target = q_target if isinstance(q_target, pin.Quaternion) else _quaternion(q_target, "q_target")
    return pin.log3(target * _quaternion(q_current, "q_current").conjugate())

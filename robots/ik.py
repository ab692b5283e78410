"""Differential inverse kinematics: one Cartesian twist -> joint velocities, as a pure function.

`solve` depends only on its arguments (the model's `pin.Data` is scratch space). Steps:

1. Damped least squares with null-space pull toward the rest posture `q_rest`:
       qdot = z + J^T (J J^T + lambda^2 I)^-1 (v - J z),   z = null_gain (q_rest - q),
   which equals J# v + (I - J# J) z for the damped pseudo-inverse J# = J^T (J J^T + lambda^2 I)^-1.
   lambda^2 = damping^2 + (1 - (sigma_min/threshold)^2) damping_max^2 while the smallest singular
   value sigma_min of J is below `singular_threshold`, else damping^2 (Chiaverini's scheme);
   in that damped case z is first projected onto the exact null space of J.
2. Joint limits: within dt no joint may cross [q_min + margin, q_max - margin], and a joint
   already outside that band may not move further out. Joints that would are locked at their
   bound and the task is re-solved with the free joints, until no free joint would.
3. Uniform scaling of the whole qdot so that |qdot_i| <= v_max_i; the achieved twist keeps its
   direction. The joint-limit bounds contain 0, so scaling never breaks step 2.
"""

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.linalg import lapack

from robots.errors import KinematicsError, float_array
from robots.kinematics import ArmModel

# Twists are shortened to this norm before solving: far above any reachable end-effector speed
# (so the direction stays the caller's), far below overflow of the 1/lambda^2 gain.
_TWIST_CAP = 1e3
_EYE6 = np.eye(6)


@dataclass(frozen=True)
class IKConfig:
    damping: float = 1e-3              # lambda_0, always present (keeps J J^T + lambda^2 I definite)
    damping_max: float = 0.05          # extra lambda reached at sigma_min = 0
    singular_threshold: float = 0.05   # sigma_min below which damping grows
    limit_margin: float = 0.05         # rad kept clear of each position limit
    null_gain: float = 0.5             # 1/s, pull toward the rest posture inside the null space
    orientation_gain: float = 2.0      # 1/s, rotation error -> angular velocity; used by the caller
    dt: float = 0.01                   # s, the control period of the limit look-ahead

    def __post_init__(self):
        for name in ("damping", "singular_threshold", "dt"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise KinematicsError(f"IKConfig.{name} must be finite and > 0, got {value}")
        for name in ("damping_max", "limit_margin", "null_gain", "orientation_gain"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise KinematicsError(f"IKConfig.{name} must be finite and >= 0, got {value}")


class IKResult(NamedTuple):
    qdot: np.ndarray   # (nq,) rad/s: finite, within velocity and margin-shrunk position limits
    twist: np.ndarray  # (6,) J qdot: the (linear, angular) twist this command achieves
    limited: bool      # a joint limit, a velocity limit or the twist cap changed the command
    scale: float       # the uniform factor (<= 1) applied for the velocity limits
    damping: float     # lambda of the first solve
    locked: tuple      # joints held at a position-limit bound


def _dls(J: np.ndarray, r: np.ndarray, z: np.ndarray, config: IKConfig) -> tuple[np.ndarray, float]:
    """z + J^T (J J^T + lambda^2 I)^-1 (r - J z), lambda adapted to the smallest singular value."""
    A = np.dot(J, J.T)
    sigma2 = max(float(lapack.dsyev(A, compute_v=0)[0][0]), 0.0)
    lam2 = config.damping * config.damping
    eps2 = config.singular_threshold * config.singular_threshold
    if sigma2 >= eps2:
        x = lapack.dposv(A + lam2 * _EYE6, r - np.dot(J, z))[1]
        return z + np.dot(J.T, x), math.sqrt(lam2)
    lam2 += (1.0 - sigma2 / eps2) * config.damping_max * config.damping_max
    # With a large lambda, I - J# J is no projector: up to lambda |z| / 2 of the null-space pull
    # would leak into the task. With A = U diag(w) U^T, B = J^T U has orthogonal columns of norm
    # sqrt(w): project z onto null(J) exactly, then solve the damped system in the same basis.
    w, U, _ = lapack.dsyev(A)
    B = np.dot(J.T, U)
    z = z - np.dot(B, np.dot(z, B) / np.maximum(w, max(1e-10 * float(w[-1]), 1e-300)))
    return z + np.dot(B, np.dot(r, U) / (w + lam2)), math.sqrt(lam2)


def _vector3(values, name: str) -> np.ndarray:
    return float_array(values, (3,), name)


def _twist(linear_velocity, angular_velocity) -> tuple[np.ndarray, bool]:
    """The 6-D twist, shortened to _TWIST_CAP; KinematicsError for NaN or Inf."""
    v = np.concatenate((_vector3(linear_velocity, "linear_velocity"),
                        _vector3(angular_velocity, "angular_velocity")))
    norm = math.hypot(*v.tolist())  # NaN or inf for NaN or Inf entries; no overflow below 1.3e308
    if norm <= _TWIST_CAP:
        return v, False
    if not np.isfinite(v).all():
        raise KinematicsError(f"twist must be finite, got {v}")
    v = v / np.abs(v).max()
    return v * (_TWIST_CAP / math.hypot(*v.tolist())), True


def _respect_limits(model, q, J, v, z, qdot, config) -> tuple[np.ndarray, tuple]:
    """Lock the joints that would leave the band at their bound and re-solve with the rest."""
    inv_dt = 1.0 / config.dt
    lower = np.minimum((model.q_min + config.limit_margin - q) * inv_dt, 0.0)
    upper = np.maximum((model.q_max - config.limit_margin - q) * inv_dt, 0.0)
    outside = (qdot < lower) | (qdot > upper)
    free = np.ones(model.nq, dtype=bool)
    while outside.any():
        free &= ~outside
        qdot = np.clip(qdot, lower, upper)
        if not free.any():
            break
        qdot_free = _dls(J * free, v - J @ (qdot * ~free), z * free, config)[0]
        qdot = np.where(free, qdot_free, qdot)
        outside = free & ((qdot < lower) | (qdot > upper))
    return qdot, tuple(int(i) for i in np.flatnonzero(~free))


def _velocity_scale(model: ArmModel, qdot: np.ndarray) -> float:
    """The largest factor <= 1 that brings every |qdot_i| within v_max_i (0 for NaN)."""
    worst = max((np.abs(qdot) / model.v_max).tolist())  # list max: a third of numpy's call cost
    if worst <= 1.0:
        return 1.0
    # NaN or inf only come from overflow (q of absurd size); no motion is then the safe command.
    return 1.0 / worst if math.isfinite(worst) else 0.0


def solve(model: ArmModel, q, linear_velocity, angular_velocity, config: IKConfig,
          jacobian: np.ndarray | None = None) -> IKResult:
    """Joint velocities that realise the world-frame twist (m/s, rad/s) at joint positions q.

    `jacobian`: `model.jacobian(q)` when the caller already has it (the executor needs it for
    its estimator too); it must be the Jacobian at this q, which is not checked."""
    q = model.check_q(q)
    v, limited = _twist(linear_velocity, angular_velocity)
    J = model.jacobian_unchecked(q) if jacobian is None else jacobian
    z = config.null_gain * (model.q_rest - q)
    qdot, damping = _dls(J, v, z, config)

    # Scaling first as well, so that the joint-limit look-ahead sees velocities the arm can reach.
    scale = _velocity_scale(model, qdot)
    if scale == 0.0:
        return IKResult(np.zeros(model.nq), np.zeros(6), True, 0.0, damping, ())
    if scale < 1.0:
        qdot, v, z = qdot * scale, v * scale, z * scale
        limited = True
    locked = ()
    # Cheap test: q + qdot dt inside [q_min + margin, q_max - margin]? Only if not, find bounds.
    overshoot = max((np.abs(q + qdot * config.dt - model.q_mid) - model.q_half_range).tolist())
    if overshoot > -config.limit_margin:
        qdot, locked = _respect_limits(model, q, J, v, z, qdot, config)
        if locked:
            limited = True
            rescale = _velocity_scale(model, qdot)
            qdot, scale = qdot * rescale, scale * rescale
    return IKResult(qdot, np.dot(J, qdot), limited, scale, damping, locked)

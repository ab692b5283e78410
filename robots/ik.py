"""Differential inverse kinematics: one Cartesian twist -> joint velocities, as a pure function.

`solve` depends only on its arguments (the model's `pin.Data` is scratch space). Steps:

1. Damped least squares with null-space pull toward the rest posture `q_rest`:
       qdot = z + J^T (J J^T + lambda^2 I)^-1 (v - J z),   z = null_gain (q_rest - q),
   which equals J# v + (I - J# J) z for the damped pseudo-inverse J# = J^T (J J^T + lambda^2 I)^-1.
   lambda^2 = damping^2 + (1 - (sigma_min/threshold)^2) damping_max^2 while the smallest singular
   value sigma_min of J is below `singular_threshold`, else damping^2 (Chiaverini's scheme);
   in that damped case z is first projected onto the exact null space of J. The eigenvalue is
   only computed when a cheaper test cannot prove sigma_min >= singular_threshold (see _dls).
2. Joint limits: no joint may move so fast toward [q_min + margin, q_max - margin]'s edge that
   it could not stop there: travelling dt at qdot and then braking at `braking` (rad/s^2; with
   none given, within dt), |qdot| dt + qdot^2 / (2 braking) <= the room left. A joint already
   outside that band may not move further out. Joints that would are locked at their bound and
   the task is re-solved with the free joints, until no free joint would. (A caller slewing
   within acceleration limits cannot stop a joint in one period: the executor sets `braking`.)
3. Uniform scaling of the whole qdot so that |qdot_i| <= v_max_i; the achieved twist keeps its
   direction. The joint-limit bounds contain 0, so scaling never breaks step 2. The result is
   within the velocity limits exactly (not to rounding): callers need not clip it again.
"""

import math
import operator
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.linalg import blas, lapack

from robots.errors import KinematicsError, float_array
from robots.kinematics import ArmModel

# Twists are shortened to this norm before solving: far above any reachable end-effector speed
# (so the direction stays the caller's), far below overflow of the 1/lambda^2 gain.
_TWIST_CAP = 1e3
_EYE6 = np.eye(6)
# The shifted-Cholesky test in _dls proves sigma_min^2 > threshold^2 + margin, margin this
# fraction of threshold^2; the rounding it must absorb is ~1e-14 trace(J J^T) (see there).
_MARGIN = 1e-6
_ROUNDING = 1e-12


@dataclass(frozen=True)
class IKConfig:
    damping: float = 1e-3              # lambda_0, always present (keeps J J^T + lambda^2 I definite)
    damping_max: float = 0.05          # extra lambda reached at sigma_min = 0
    singular_threshold: float = 0.05   # sigma_min below which damping grows
    limit_margin: float = 0.05         # rad kept clear of each position limit
    null_gain: float = 0.5             # 1/s, pull toward the rest posture inside the null space
    orientation_gain: float = 2.0      # 1/s, rotation error -> angular velocity; used by the caller
    dt: float = 0.01                   # s, the control period of the limit look-ahead
    braking: tuple[float, ...] = ()    # rad/s^2 per joint each can be relied on to brake at; () = in dt

    def __post_init__(self):
        for name in ("damping", "singular_threshold", "dt"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise KinematicsError(f"IKConfig.{name} must be finite and > 0, got {value}")
        for name in ("damping_max", "limit_margin", "null_gain", "orientation_gain"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise KinematicsError(f"IKConfig.{name} must be finite and >= 0, got {value}")
        braking = tuple(float(b) for b in self.braking)
        if not all(math.isfinite(b) and b > 0 for b in braking):
            raise KinematicsError(f"IKConfig.braking needs finite values > 0, got {self.braking}")
        object.__setattr__(self, "braking", braking)
        # Per-tick constants of _solve and _dls, made once (not fields: they follow from the
        # fields). The matrices are Fortran-ordered like dsyrk's result: numpy's loop over two
        # arrays of different orders, and f2py's conversion to Fortran order, cost twice as much.
        # A 0-d array multiplies faster than a Python float, which numpy converts on every call.
        eps2 = self.singular_threshold * self.singular_threshold
        lam2 = self.damping * self.damping
        object.__setattr__(self, "_damped_eye", np.asfortranarray(lam2 * _EYE6))
        object.__setattr__(self, "_shift_eye", np.asfortranarray((eps2 * (1.0 + _MARGIN) + lam2) * _EYE6))
        object.__setattr__(self, "_max_trace", eps2 * _MARGIN / _ROUNDING)
        object.__setattr__(self, "_lambda0", math.sqrt(lam2))
        object.__setattr__(self, "_null_gain", np.array(self.null_gain))
        object.__setattr__(self, "_half_inv_braking", 0.5 / np.array(braking) if braking else 0.0)

    def stopping_points(self, q, qdot) -> np.ndarray:
        """Where joints at `q` moving at `qdot` come to rest when the command is held for dt and
        then braked at `braking` (held dt alone without it): what the limit look-ahead counts on."""
        q, qdot = np.asarray(q, dtype=float), np.asarray(qdot, dtype=float)
        return q + qdot * self.dt + qdot * np.abs(qdot) * self._half_inv_braking


class IKResult(NamedTuple):
    qdot: np.ndarray   # (nq,) rad/s: finite, within velocity and margin-shrunk position limits
    twist: np.ndarray  # (6,) J qdot: the (linear, angular) twist this command achieves
    limited: bool      # a joint limit, a velocity limit or the twist cap changed the command
    scale: float       # the uniform factor (<= 1) applied for the velocity limits
    damping: float     # lambda of the first solve
    locked: tuple      # joints held at a position-limit bound


def _dls(J: np.ndarray, r: np.ndarray, z: np.ndarray, config: IKConfig) -> tuple[np.ndarray, float]:
    """z + J^T (J J^T + lambda^2 I)^-1 (r - J z), lambda adapted to the smallest singular value."""
    # C = J J^T + lambda_0^2 I in one BLAS call: dsyrk fills the upper triangle, all that dpotrf
    # and dposv read; given J^T, which is Fortran-ordered, with trans = 1, J is not copied.
    C = blas.dsyrk(1.0, J.T, 1.0, config._damped_eye, 1)
    # A - s I has a Cholesky factor iff every eigenvalue of A = J J^T exceeds s. With s =
    # threshold^2 (1 + _MARGIN), a factor proves that the eigenvalue test below takes the
    # undamped branch, at a fifth of dsyev's cost. Rounding: forming C and C - (s + lambda_0^2) I
    # and factoring are exact for a matrix within ~100 u trace(A) of A - s I (u = 1.1e-16;
    # Higham, Accuracy and Stability of Numerical Algorithms, thm 10.3), and dsyev's smallest
    # eigenvalue is as close to A's; the margin threshold^2 _MARGIN covers both a hundred times
    # over while trace(C) <= _max_trace (2.5e3 for the defaults, far above any arm's, whose
    # Jacobian columns have norm ~1).
    if not (lapack.dpotrf(C - config._shift_eye)[1] == 0
            and sum(C.diagonal().tolist()) <= config._max_trace):
        A = J.dot(J.T)
        sigma2 = max(float(lapack.dsyev(A, compute_v=0)[0][0]), 0.0)
        if sigma2 < config.singular_threshold * config.singular_threshold:
            return _damped(A, J, r, z, sigma2, config)
    # Undamped. dposv may overwrite C and the right-hand side, both made here (positional
    # flags: lower, overwrite_a, overwrite_b).
    qdot = lapack.dposv(C, r - J.dot(z), 0, 1, 1)[1].dot(J)   # J^T x
    qdot += z
    return qdot, config._lambda0


def _damped(A, J, r, z, sigma2, config) -> tuple[np.ndarray, float]:
    eps2 = config.singular_threshold * config.singular_threshold
    lam2 = config.damping * config.damping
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
    return _capped(np.concatenate((_vector3(linear_velocity, "linear_velocity"),
                                   _vector3(angular_velocity, "angular_velocity"))))


def _capped(v: np.ndarray) -> tuple[np.ndarray, bool]:
    norm = math.hypot(*v.tolist())  # NaN or inf for NaN or Inf entries; no overflow below 1.3e308
    if norm <= _TWIST_CAP:
        return v, False
    if not np.isfinite(v).all():
        raise KinematicsError(f"twist must be finite, got {v}")
    v = v / np.abs(v).max()
    return v * (_TWIST_CAP / math.hypot(*v.tolist())), True


def stoppable(room: np.ndarray, dt: float, braking) -> np.ndarray:
    """The largest speeds v >= 0 that travel `room` (rad, clipped at 0) or less when held for
    dt and then braked at `braking`: v dt + v^2 / (2 braking) = room; room / dt with none."""
    room = np.maximum(room, 0.0)
    if not braking:
        return room / dt
    b = np.asarray(braking)
    return b * (np.sqrt(dt * dt + 2.0 * room / b) - dt)


def _respect_limits(model, q, J, v, z, qdot, config) -> tuple[np.ndarray, tuple]:
    """Lock the joints that would leave the band at their bound and re-solve with the rest."""
    lower = -stoppable(q - model.q_min - config.limit_margin, config.dt, config.braking)
    upper = stoppable(model.q_max - config.limit_margin - q, config.dt, config.braking)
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
    """The largest factor <= 1 that brings every |qdot_i| within v_max_i (0 for NaN or Inf)."""
    ratios = (qdot / model.v_max).tolist()   # |a| / b = |a / b|: one numpy call, not two
    # NaN or inf only come from overflow (q of absurd size); no motion is then the safe command.
    # max() can step over a NaN, sum() cannot (and an overflowing sum only costs the exact test).
    if not (math.isfinite(sum(ratios)) or np.isfinite(qdot).all()):
        return 0.0
    worst = max(map(abs, ratios))
    return 1.0 if worst <= 1.0 else 1.0 / worst   # 1 / inf = 0 for an overflowing ratio


def _may_leave_band(model: ArmModel, q: np.ndarray, qdot: np.ndarray, config: IKConfig) -> bool:
    """False only if no joint, moving dt at qdot and then braking, can leave [q_min + margin,
    q_max - margin], for a qdot within the velocity limits. Cheapest test first, on q alone in
    Python floats: a joint inside `clear_band` cannot leave at any velocity the scaling lets
    through, which settles most ticks; then the stopping point itself."""
    lower, upper = model.clear_band(config.limit_margin, config.dt, config.braking)
    q_list = q.tolist()
    if all(map(operator.lt, lower, q_list)) and all(map(operator.lt, q_list, upper)):
        return False
    stop = config.stopping_points(q, qdot)
    overshoot = max((np.abs(stop - model.q_mid) - model.q_half_range).tolist())
    return overshoot > -config.limit_margin


def solve(model: ArmModel, q, linear_velocity, angular_velocity, config: IKConfig,
          jacobian: np.ndarray | None = None) -> IKResult:
    """Joint velocities that realise the world-frame twist (m/s, rad/s) at joint positions q.

    `jacobian`: `model.jacobian(q)` when the caller already has it (the executor needs it for
    its estimator too); it must be the Jacobian at this q, which is not checked."""
    q = model.check_q(q)
    v, limited = _twist(linear_velocity, angular_velocity)
    J = model.jacobian_unchecked(q) if jacobian is None else jacobian
    qdot, scaled, scale, damping, locked = _solve(model, q, v, J, config)
    return IKResult(qdot, np.dot(J, qdot), limited or scaled, scale, damping, locked)


def joint_velocities(model: ArmModel, q: np.ndarray, twist: np.ndarray, jacobian: np.ndarray,
                     config: IKConfig) -> np.ndarray:
    """`solve(...).qdot` for inputs the caller has already checked (the executor's hot path):
    `q` accepted by `model.check_q`, `twist` the (6,) float (linear, angular) twist, `jacobian`
    = J(q); only the twist's finiteness is checked (it is shortened as `solve` does)."""
    return _solve(model, q, _capped(twist)[0], jacobian, config)[0]


def _solve(model, q, v, J, config) -> tuple[np.ndarray, bool, float, float, tuple]:
    """qdot, whether a limit changed it, the velocity scale, lambda and the locked joints."""
    z = model.q_rest - q
    z *= config._null_gain
    qdot, damping = _dls(J, v, z, config)

    # Scaling first as well, so that the joint-limit look-ahead sees velocities the arm can reach.
    scale = _velocity_scale(model, qdot)
    if scale == 0.0:
        return np.zeros(model.nq), True, 0.0, damping, ()
    limited = scale < 1.0
    if limited:
        qdot, v, z = qdot * scale, v * scale, z * scale
    locked = ()
    if _may_leave_band(model, q, qdot, config):
        qdot, locked = _respect_limits(model, q, J, v, z, qdot, config)
        if locked:
            limited = True
            rescale = _velocity_scale(model, qdot)
            qdot, scale = qdot * rescale, scale * rescale
    if scale < 1.0:
        # qdot * (1 / worst) may pass a limit by an ulp. An unscaled qdot cannot: in floating
        # point |a| / b <= 1 implies |a| <= b, so the clip is only needed here.
        qdot = np.maximum(np.minimum(qdot, model.v_max), -model.v_max)
    return qdot, limited, scale, damping, locked

"""The motion limits every driver enforces on what it sends, whoever commanded it.

A real Franka aborts a motion (libfranka's reflex) when the commanded joint velocity jumps: a
goal that starts with 0 -> 2.175 rad/s in one 50 ms tick asks 43.5 rad/s^2 of a joint that
allows 15, and a command that runs out of time-to-live must not stop the arm in one tick either.
So the driver limits every velocity it sends, per joint, against the velocity and acceleration
it sent last: within `v_max`, within `a_max * dt` of the last velocity, and with the
acceleration within `j_max * dt` of the last acceleration. The service limits its commands too
(service/limits.py); this is the last line, in front of the hardware, for any sender.

A target that can be reached within the limits is sent exactly as given (a stream the service
already limited passes bit for bit). One that cannot is approached as fast as the limits allow;
with a jerk limit the acceleration starts to fall early enough to arrive without overshooting
by more than a rounding of `j_max * dt^2`, since a joint cannot stop accelerating at once either.
Joints are limited each on their own: while a limit binds the joint-space direction can differ
from the command's for a few ticks, the price of keeping every joint inside its limits.
"""

from dataclasses import dataclass

import numpy as np

_TOLERANCE = 1e-9          # relative slack on the checks, so a stream limited elsewhere passes unchanged
V_MAX, A_MAX, J_MAX = "v_max", "a_max", "j_max"


@dataclass(frozen=True)
class MotionLimits:
    """Per-joint limits and the control period; `inf` where a limit is unknown (no limit)."""

    v_max: np.ndarray       # rad/s
    a_max: np.ndarray       # rad/s^2
    j_max: np.ndarray       # rad/s^3
    dt: float               # s between two sent velocities (the driver's period)

    @classmethod
    def of(cls, v_max, a_max, j_max, dt: float) -> "MotionLimits":
        """From a driver description's tuples; an empty `a_max` or `j_max` is no limit."""
        n = len(v_max)
        unknown = np.full(n, np.inf)
        return cls(np.array(v_max, dtype=float), np.array(a_max, dtype=float) if len(a_max) else unknown,
                   np.array(j_max, dtype=float) if len(j_max) else unknown, float(dt))


@dataclass(frozen=True)
class Motion:
    """What was sent last: the velocity, the acceleration that led to it, and which joints are
    still on their way to a target they could not reach at once."""

    velocity: np.ndarray
    acceleration: np.ndarray
    approaching: np.ndarray     # bool per joint

    @classmethod
    def rest(cls, n: int) -> "Motion":
        return cls(np.zeros(n), np.zeros(n), np.zeros(n, dtype=bool))


@dataclass(frozen=True)
class Limited:
    motion: Motion          # what to send, and the acceleration it implies
    bound: tuple[str, ...]  # the limits that changed the target: V_MAX, A_MAX, J_MAX


def limit(target: np.ndarray, last: Motion, limits: MotionLimits) -> Limited:
    """The velocity to send for `target` after `last`, within `limits`.

    Over `v_max` the target is first scaled down as a whole, keeping the end effector's direction.
    A joint that can reach it within this period's acceleration and jerk gets it exactly. One
    that cannot, and one still approaching an earlier target, moves toward it as fast as the
    limits allow and brakes its acceleration in time (a one-step check alone would let it arrive
    at full acceleration, and the next period would then have to drop that at once)."""
    v0, a0, dt = last.velocity, last.acceleration, limits.dt
    bound = []
    worst = float(np.max(np.abs(target) / limits.v_max))
    if worst > 1.0:
        target = target / worst
        bound.append(V_MAX)
    wanted = (target - v0) / dt
    over_a = np.abs(wanted) > limits.a_max * (1 + _TOLERANCE)
    over_j = np.abs(wanted - a0) > limits.j_max * dt * (1 + _TOLERANCE)
    if not (over_a.any() or over_j.any() or last.approaching.any()):
        return Limited(Motion(target, wanted, last.approaching), tuple(bound))
    braking = _braking(np.abs(target - v0), limits)
    early = last.approaching & (np.abs(wanted) > braking * (1 + _TOLERANCE))
    settled = ~(over_a | over_j | early)
    if settled.all():
        return Limited(Motion(target, wanted, ~settled), tuple(bound))
    if over_a.any():
        bound.append(A_MAX)
    if (over_j | early).any():
        bound.append(J_MAX)
    magnitude = np.minimum(np.minimum(np.abs(wanted), braking), limits.a_max)
    a = np.clip(np.sign(wanted) * magnitude, a0 - limits.j_max * dt, a0 + limits.j_max * dt)
    v = np.where(settled, target, np.clip(v0 + a * dt, -limits.v_max, limits.v_max))
    return Limited(Motion(v, (v - v0) / dt, ~settled), tuple(bound))


def _braking(gap: np.ndarray, limits: MotionLimits) -> np.ndarray:
    """The largest acceleration from which, lowering it by `j_max * dt` each period down to
    zero, the velocity closes `gap` without passing it.

    In units of `j_max * dt` an acceleration m, ramped down over k = ceil(m) periods, covers
    k*m - k(k-1)/2 in units of `j_max * dt^2`; that is solved for m."""
    step = limits.j_max * limits.dt
    with np.errstate(invalid="ignore", divide="ignore"):
        g = gap / (step * limits.dt)
        k = np.maximum(np.ceil((np.sqrt(1.0 + 8.0 * g) - 1.0) / 2.0 - _TOLERANCE), 1.0)
        m = g / k + (k - 1.0) / 2.0
        return np.where(np.isfinite(limits.j_max), m * step, np.inf)

"""Command-path motion limits: the pure math the executor applies to every command it sends.

Joint space, `slew`: the command follows the desired joint velocities as closely as the joint
acceleration and jerk limits allow, one control period at a time. A command that only obeyed
|dv| <= a_max dt and |da| <= j_max dt could still be forced past v_max a few ticks later (an
acceleration cannot be brought to zero at once), or overshoot its target; so each tick's
acceleration is also bounded by what can still be braked to zero, at the jerk limit, before the
velocity reaches the target (soft: the target may move) or v_max (hard). With the braking sum
of `_reach` the bounds stay feasible from tick to tick (see there), so every command is within
v_max, a_max and j_max at once; libfranka refuses a motion that is not.

Cartesian: `cap` (speed caps on the linear and angular twist), `keep_inside` (the workspace
box), `Singularity.scale` (slow down, and finally halt, as sigma_min(J) shrinks: the damped
least squares of robots/ik.py otherwise drives the joints at v_max there).

Every function is pure and works in Python floats: on 3 or 7 numbers each numpy call costs more
than the arithmetic, and this runs on every control tick.
"""

import math
from dataclasses import dataclass
from itertools import repeat

import numpy as np
from scipy.linalg import blas, lapack

from skills.errors import InvalidArgument

# The names a Command lists in `clipped`: which limit changed it this tick.
LINEAR_SPEED, ANGULAR_SPEED, WORKSPACE = "linear_speed", "angular_speed", "workspace"
ACCELERATION, JERK, SINGULARITY = "acceleration", "jerk", "singularity"
_INF = math.inf


def _positive(values, name: str) -> tuple:
    values = tuple(float(v) for v in values)
    if not all(math.isfinite(v) and v > 0 for v in values):
        raise InvalidArgument(f"{name} needs finite values > 0, got {values}")
    return values


@dataclass(frozen=True)
class JointLimits:
    """Per-joint acceleration (rad/s^2) and jerk (rad/s^3) limits, from the driver's description;
    () = not known: that limit is not applied."""

    a_max: tuple[float, ...] = ()
    j_max: tuple[float, ...] = ()

    def __post_init__(self):
        object.__setattr__(self, "a_max", _positive(self.a_max, "JointLimits.a_max"))
        object.__setattr__(self, "j_max", _positive(self.j_max, "JointLimits.j_max"))

    @property
    def none(self) -> bool:
        return not (self.a_max or self.j_max)

    def check(self, joints: int) -> None:
        """InvalidArgument unless each known limit has one value per joint."""
        for name in ("a_max", "j_max"):
            values = getattr(self, name)
            if values and len(values) != joints:
                raise InvalidArgument(f"JointLimits.{name} has {len(values)} values for an arm of {joints} joints")


def _reach(d: float, dt: float, j: float) -> float:
    """The largest acceleration a such that holding it for dt and then lowering it to zero at
    the jerk limit j (a - j dt, a - 2 j dt, ... while positive, each for dt) changes the velocity
    by at most d >= 0.

    That change is f(a) = dt ((n + 1) a - j dt n (n + 1) / 2), n = floor(a / (j dt)): continuous,
    convex, increasing, and f(a - j dt) = f(a) - a dt. So a command whose acceleration a obeyed
    f(a) <= V - v (room left below v_max) can always take a - j dt next (within the jerk limit)
    and still obey it: the bound never becomes infeasible. Inverting piece m, where
    j dt^2 m (m + 1) / 2 <= d: a = d / ((m + 1) dt) + j dt m / 2."""
    jdt2 = j * dt * dt
    if d <= jdt2:                      # m = 0, and every d for an unknown jerk limit (j = inf)
        return d / dt
    m = math.floor((math.sqrt(1.0 + 8.0 * d / jdt2) - 1.0) * 0.5)
    return d / ((m + 1) * dt) + 0.5 * m * j * dt


def slew(desired: list, previous: tuple, acceleration: tuple, dt: float, v_max: list,
         limits: JointLimits, alone: frozenset = frozenset()) -> tuple[list, list, tuple]:
    """The joint velocities to command one period `dt` after `previous` (whose acceleration was
    `acceleration`), as close to `desired` (within v_max) as the limits allow; their
    acceleration; the names of the limits that held the command back (ACCELERATION, JERK).

    Every joint goes the same fraction of the way from `previous` to `desired`, the largest
    that suits them all: the command stays on the line between two commands that each obeyed
    the Cartesian speed caps, so it obeys them too (to the Jacobian's change over a period).
    Joints held back each by its own limit left that line, and the null-space pull of the IK
    leaked into the task: 0.30 m/s against a 0.25 m/s cap on a start from rest. The joints in
    `alone` (indices: those braking for a position limit) and, where no fraction suits every
    joint (an acceleration still being brought down at the jerk limit, at high rates), all
    joints go each as close to its own target as it can."""
    inv_dt = 1.0 / dt
    a_max = limits.a_max or repeat(_INF)
    j_max = limits.j_max or repeat(_INF)
    rows = list(zip(desired, previous, acceleration, v_max, a_max, j_max))
    # The common case: every desired velocity is reachable this tick, and the acceleration that
    # reaches it can be dropped to zero next tick (|a| <= j dt).
    for vd, v0, a0, v_lim, a_lim, j in rows:
        a, jdt = (vd - v0) * inv_dt, j * dt
        if not (-a_lim <= a <= a_lim and -jdt <= a - a0 <= jdt and -jdt <= a <= jdt and -v_lim <= vd <= v_lim):
            break
    else:
        return list(desired), [(vd - v0) * inv_dt for vd, v0 in zip(desired, previous)], ()
    bounds, lowest, highest = [], 0.0, 1.0
    for i, (vd, v0, a0, v_lim, a_lim, j) in enumerate(rows):
        jdt, e = j * dt, vd - v0
        target = _reach(e, dt, j) if e >= 0.0 else -_reach(-e, dt, j)
        hi = min(a_lim, a0 + jdt, _reach(max(v_lim - v0, 0.0), dt, j))
        lo = max(-a_lim, a0 - jdt, -_reach(max(v_lim + v0, 0.0), dt, j))
        bounds.append(min(max(target, lo), hi))
        # the fractions f whose acceleration f e / dt is within [lo, hi] and short of the target
        if i in alone:
            continue
        if e > 0.0:
            lowest, highest = max(lowest, lo * dt / e), min(highest, min(target, hi) * dt / e)
        elif e < 0.0:
            lowest, highest = max(lowest, hi * dt / e), min(highest, max(target, lo) * dt / e)
        elif not lo <= 0.0 <= hi:
            lowest = _INF
    together = lowest <= highest
    qdot, accel, by_acceleration, held = [], [], False, False
    for i, ((vd, v0, _, v_lim, a_lim, _), own) in enumerate(zip(rows, bounds)):
        a = highest * (vd - v0) * inv_dt if together and i not in alone else own
        v = min(max(v0 + a * dt, -v_lim), v_lim)   # only rounding (or an inconsistent start) clips here
        a = (v - v0) * inv_dt
        if v != vd:
            held = True
            by_acceleration |= abs(a) >= a_lim * (1.0 - 1e-12)
        qdot.append(v)
        accel.append(a)
    # Held back, but no joint at its acceleration limit: the jerk limit (or braking at it) held them.
    by_jerk = held and (not by_acceleration or any(
        abs(a - a0) >= j * dt * (1.0 - 1e-12) for a, (_, _, a0, _, _, j) in zip(accel, rows)))
    return qdot, accel, _NAMES[by_acceleration, by_jerk]


_NAMES = {(False, False): (), (True, False): (ACCELERATION,), (False, True): (JERK,),
          (True, True): (ACCELERATION, JERK)}


def ramp_down(previous, acceleration, dt: float, v_max, limits: JointLimits, max_steps: int = 100_000) -> list:
    """The commands, one per period dt, that bring `previous` (accelerating at `acceleration`)
    to rest within the limits; the last is all zeros. For whoever must stop an arm that was
    commanded by `slew` (a goal that ends) without a velocity step."""
    zeros = [0.0] * len(previous)
    v, a, out = list(previous), list(acceleration) or zeros, []
    for _ in range(max_steps):
        if not any(v):
            break
        v, a, _ = slew(zeros, v, a, dt, list(v_max), limits)
        out.append(v)
    return out


def cap(x: float, y: float, z: float, limit: float) -> tuple[float, float, float, bool]:
    """(x, y, z) shortened to norm `limit` if longer (direction kept); whether it was."""
    norm = math.hypot(x, y, z)
    if norm <= limit:
        return x, y, z, False
    s = limit / norm
    return x * s, y * s, z * s, True


@dataclass(frozen=True)
class Box:
    """An axis-aligned box in the world frame (m) the end effector is kept in."""

    low: tuple[float, float, float] = (-0.3, -0.8, 0.0)
    high: tuple[float, float, float] = (1.0, 0.8, 1.2)

    def __post_init__(self):
        low, high = tuple(float(v) for v in self.low), tuple(float(v) for v in self.high)
        if not (len(low) == len(high) == 3 and all(math.isfinite(v) for v in low + high)
                and all(a < b for a, b in zip(low, high))):
            raise InvalidArgument(f"workspace: low {low} and high {high} need 3 finite values each, low < high")
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)


RETURN_S = 0.5     # s: the time constant at which an end effector found outside the box is brought back


def outside(position, box: Box) -> bool:
    return any(not lo <= p <= hi for p, lo, hi in zip(position, box.low, box.high))


def keep_inside(position: list, velocity: tuple, box: Box, dt: float) -> tuple[tuple, bool]:
    """`velocity` with, on each axis, the component that would carry `position` beyond the box
    within dt cut to what reaches the face; whether any was changed.

    An end effector already outside on an axis (a joint that does not track its command, a
    shove, a start out there) is brought back toward the face at (face - position) / RETURN_S
    at least, whatever the policy asks: cutting the outward part alone let a sagging arm creep
    through the face for as long as the goal lasted. A component moving back faster is kept."""
    out, clipped = [], False
    for p, v, lo, hi in zip(position, velocity, box.low, box.high):
        if p > hi:
            back = min(v, (hi - p) / RETURN_S)
        elif p < lo:
            back = max(v, (lo - p) / RETURN_S)
        elif v > 0.0 and p + v * dt > hi:
            back = (hi - p) / dt
        elif v < 0.0 and p + v * dt < lo:
            back = (lo - p) / dt
        else:
            back = v
        clipped |= back != v
        out.append(back)
    return tuple(out), clipped


@dataclass(frozen=True)
class Singularity:
    """Below `slow_below` the twist asked of the IK is scaled by (sigma - halt) / (slow - halt),
    sigma = sigma_min(J) (J the 6 x n end-effector Jacobian, as the IK damps on it); below
    `halt_below` the executor halts. Joint speeds of the damped least squares grow like
    |v| / sigma near a singularity, so slowing the task keeps them well inside v_max."""

    slow_below: float = 0.08
    halt_below: float = 0.02

    def __post_init__(self):
        if not (math.isfinite(self.slow_below) and 0.0 <= self.halt_below < self.slow_below):
            raise InvalidArgument(f"singularity: need 0 <= halt_below < slow_below, got {self.halt_below}, "
                                  f"{self.slow_below}")
        # J J^T - s^2 I has a Cholesky factor iff sigma_min(J) > s: the screen that settles most
        # ticks for one dsyrk (which forms it from this -s^2 I) and one dpotrf; the eigenvalues
        # are only computed when it fails. Not a field.
        object.__setattr__(self, "_shift", np.asfortranarray(-self.slow_below ** 2 * np.eye(6)))

    def scale(self, J: np.ndarray) -> tuple[float, float]:
        """(factor in [0, 1] for the twist, sigma_min(J)); sigma is reported as slow_below when
        the screen proves it larger (it is then not computed)."""
        # J^T is Fortran-ordered (J is C-ordered): with trans = 1, dsyrk copies nothing.
        if lapack.dpotrf(blas.dsyrk(1.0, J.T, 1.0, self._shift, 1))[1] == 0:
            return 1.0, self.slow_below
        sigma = math.sqrt(max(float(lapack.dsyev(J.dot(J.T), compute_v=0)[0][0]), 0.0))
        if sigma >= self.slow_below:
            return 1.0, sigma
        factor = (sigma - self.halt_below) / (self.slow_below - self.halt_below)
        return (factor if factor > 0.0 else 0.0), sigma

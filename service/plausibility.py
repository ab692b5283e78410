"""Is a robot state fit to act on? The checks a state passes before the executor sees it.

A decodable state can still be nonsense: the probe of issue 11 got commands out of a non-unit
quaternion ((1, 1, 1, 1), silently normalised into a 2.61 rad/s command), an end effector
100 m away, x = 1e308, time running backwards and a state whose driver said `inactive`. Every
such state is refused with a reason code; during a goal a refused state aborts it (the robot's
state cannot be trusted), and nothing is commanded on it.

The strongest check is the model's own: the measured end-effector position must lie within a
noise-derived distance of the forward kinematics of the measured joints (~10 µs). The model and
the limits come from the driver's description (DriverInfo); before it has arrived only the
orientation can be checked, and no goal runs.
"""

import math
from dataclasses import dataclass

import numpy as np

from robots.driver import urdf_sha256
from robots.errors import KinematicsError
from robots.kinematics import ArmModel
from robots.protocol import messages as m

UNKNOWN_SENSOR_SIGMA = 0.01   # m, for a model given without its description (tests, tools)
LIMIT_RANGE = (1e-6, 1e9)     # what a velocity, acceleration or jerk limit may be
MAX_RATE_HZ = 100_000.0
MAX_SENSOR_SIGMA = 0.5        # m: beyond it no state could be told from nonsense
CODES = ("STATE_QUATERNION", "STATE_JOINTS", "STATE_JOINT_LIMITS", "STATE_JOINT_SPEED", "STATE_POSE",
         "STATE_TIME_BACKWARDS", "STATE_NOT_ACTIVE", "STATE_UNDESCRIBED", "STATE_MALFORMED", "STATE_STALE")


@dataclass(frozen=True)
class Plausibility:
    quaternion_tolerance: float = 1e-3   # | |q| - 1 | beyond this is not an orientation
    joint_margin: float = 0.05           # rad a joint may read beyond its limit (encoder, calibration)
    speed_factor: float = 2.0            # |qd| up to this times v_max (a shove can outrun the controller)
    pose_tolerance: float = 0.02         # m between measured and FK position, plus 6 sensor sigmas


def check(state: m.RobotState, model, info: m.DriverInfo | None, goal_t: float | None,
          cfg: Plausibility = Plausibility()) -> str:
    """"" if the state may be acted on, else "CODE: why" (CODE one of CODES). `model` and
    `info`: the arm the driver described, both None before it has. `goal_t`: the robot time
    of the previous state the running goal acted on, None when none runs (then any mode is
    fine, and time may start over: a simulator reset between episodes)."""
    if goal_t is not None and state.t < goal_t:
        return f"STATE_TIME_BACKWARDS: robot time {state.t:.6f} s after {goal_t:.6f} s"
    if goal_t is not None and state.mode != "active":
        return f"STATE_NOT_ACTIVE: the driver reports mode {state.mode!r} during a goal"
    o = state.ee_pose.pose.orientation
    norm = math.sqrt(o.x * o.x + o.y * o.y + o.z * o.z + o.w * o.w)
    if not abs(norm - 1.0) <= cfg.quaternion_tolerance:
        return f"STATE_QUATERNION: orientation norm {norm:.6g}, not a unit quaternion"
    if model is None:    # no goal starts without one; a new driver's token during a goal clears it
        return "" if goal_t is None else "STATE_UNDESCRIBED: no driver description to check it by during a goal"
    q, qd = state.joints.position, state.joints.velocity
    if not len(q) == len(qd) == model.nq:
        return f"STATE_JOINTS: {len(q)} positions and {len(qd)} velocities for {model.nq} joints"
    q_min, q_max, v_max = model.q_min, model.q_max, model.v_max
    q, qd = np.asarray(q, dtype=float), np.asarray(qd, dtype=float)
    outside = (q < np.asarray(q_min) - cfg.joint_margin) | (q > np.asarray(q_max) + cfg.joint_margin)
    if outside.any():
        j = int(np.argmax(outside))
        return f"STATE_JOINT_LIMITS: joint {j + 1} at {q[j]:.4g} rad, limits [{q_min[j]}, {q_max[j]}]"
    fast = np.abs(qd) > cfg.speed_factor * np.asarray(v_max)
    if fast.any():
        j = int(np.argmax(fast))
        return f"STATE_JOINT_SPEED: joint {j + 1} at {qd[j]:.4g} rad/s, limit {v_max[j]}"
    p = state.ee_pose.pose.position
    fk, _ = model.fk(q)
    off = math.hypot(p.x - fk[0], p.y - fk[1], p.z - fk[2])
    sigma = info.position_sigma if info else UNKNOWN_SENSOR_SIGMA
    if not off <= cfg.pose_tolerance + 6.0 * sigma:
        return (f"STATE_POSE: end effector measured {off:.3g} m from where the joints put it "
                f"(tolerance {cfg.pose_tolerance + 6.0 * sigma:.3g} m)")
    return ""


def arm_model(info: m.DriverInfo) -> tuple[ArmModel | None, str]:
    """(the kinematic model, "") of a driver's description the service can act on, else
    (None, why not). A description is trusted by every later step (the state checks, the
    executor's limits), so a bad one is refused here, whole: limits of the wrong length, not
    finite or absurd (v_max of 6 values, j_max = 5e-324, a 1e308 m sensor, a rest posture
    beyond the joint limits), a URDF that does not parse, lacks a joint or the end-effector
    frame, whose hash is not the one sent, or whose joint limits are narrower than the ones
    described (the model is cached by the URDF's hash: a driver that comes back costs no parse)."""
    wrong = _check_limits(info)
    if wrong:
        return None, wrong
    if urdf_sha256(info.urdf) != info.urdf_sha256:
        return None, "urdf_sha256 is not the hash of the URDF sent"
    try:
        model = ArmModel.of(info)
    except KinematicsError as e:
        return None, f"its URDF: {e}"
    lower, upper = model.model.lowerPositionLimit, model.model.upperPositionLimit
    speed = model.model.velocityLimit
    for j, name in enumerate(model.joint_names):
        if info.q_min[j] < lower[j] - 1e-6 or info.q_max[j] > upper[j] + 1e-6:
            return None, (f"{name}: limits [{info.q_min[j]}, {info.q_max[j]}] reach beyond the URDF's "
                          f"[{lower[j]:.6g}, {upper[j]:.6g}]")
        if speed[j] > 0 and info.v_max[j] > speed[j] + 1e-6:
            return None, f"{name}: v_max {info.v_max[j]} is above the URDF's {speed[j]:.6g} rad/s"
    return model, ""


def _check_limits(info: m.DriverInfo) -> str:
    n = len(info.joint_names)
    for name in ("q_min", "q_max", "v_max", "a_max", "j_max", "q_rest"):
        values = getattr(info, name)
        if name in ("a_max", "j_max", "q_rest") and not values:
            continue
        if len(values) != n:
            return f"{name} has {len(values)} values for {n} joints"
        if not all(math.isfinite(v) for v in values):
            return f"{name} is not finite"
        if name not in ("q_min", "q_max", "q_rest") and not all(LIMIT_RANGE[0] <= v <= LIMIT_RANGE[1] for v in values):
            return f"{name} {values} is outside [{LIMIT_RANGE[0]:g}, {LIMIT_RANGE[1]:g}]"
    if not all(lo < hi for lo, hi in zip(info.q_min, info.q_max)):
        return "q_min is not below q_max on every joint"
    # The IK's null-space pull draws the joints toward the rest posture: one outside the limits
    # would draw them into a limit, and a far one overflows the pull.
    if info.q_rest and not all(lo <= r <= hi for lo, r, hi in zip(info.q_min, info.q_rest, info.q_max)):
        return "q_rest is not within [q_min, q_max] on every joint"
    if not 0.1 <= info.rate_hz <= MAX_RATE_HZ:
        return f"rate_hz {info.rate_hz:g} is outside [0.1, {MAX_RATE_HZ:g}]"
    if not info.position_sigma <= MAX_SENSOR_SIGMA:
        return f"position_sigma {info.position_sigma:g} m is above {MAX_SENSOR_SIGMA:g} m"
    return ""


class Throttle:
    """At most one message per reason code per `period_s`; the ones held back are counted and
    the next message that passes says how many (a 2 kHz flood of bad states once produced
    12,000 log messages in 6 s)."""

    def __init__(self, period_s: float = 1.0):
        self.period_s = period_s
        self._next: dict[str, float] = {}
        self._held: dict[str, int] = {}

    def admit(self, code: str, now: float) -> int | None:
        """None: hold this one back; else the number held back since the last one admitted."""
        if now < self._next.get(code, -math.inf):
            self._held[code] = self._held.get(code, 0) + 1
            return None
        self._next[code] = now + self.period_s
        return self._held.pop(code, 0)

"""The cascade executor: one pure step from an observation to a joint-velocity command.

    state, command = step(plan, state, observation)

No I/O, no clock, no hidden globals: time comes in the observation, everything the step
remembers is in ExecutorState. The Zenoh service, the in-process evaluator and log replay all
call this one function; `Executor` is a small convenience wrapper that keeps the state.

Per step: the position estimate is updated (service/estimator.py: the switching test never
sees ground truth, only the measured, possibly noisy, end-effector position); then
  moving   follow pi_k at the estimate until |x_hat - g_k| <= eps_k, orientation slerped from
           the segment's start orientation to the subgoal's by progress along the way; a hand
           held back near a gripper subgoal has arrived too (service/contact.py: what it carries
           rests on its support);
  gripping hold still, command the segment's gripper action, wait until the fingers settle;
  done     after the last subgoal, keep following the last policy (it holds its equilibrium).
Every command is finite and within the Cartesian speed caps (linear and angular), the workspace
box, and the joint velocity, acceleration and jerk limits (service/limits.py); a goal's
commands start from zero, so the first ones ramp up. Command.clipped names the limits that
changed this tick's command, for the service to count.

The step also decides when a goal must stop, and says why in Command.abort (a stable code, a
colon, the details; the executor then only ramps its command down):
  SEGMENT_TIMEOUT   the segment has run max(factor x its demo duration, a floor) seconds;
  POLICY_NONFINITE  the policy returned NaN or Inf;
  POLICY_DIVERGED   V of the estimate kept rising beyond the noise (service/divergence.py);
  SINGULARITY       sigma_min(J) fell below the halt threshold.
"""

import math
from dataclasses import dataclass, field, replace

import numpy as np

from robots.ik import IKConfig, joint_velocities
from robots.orientation import OrientationPlan, rotation_toward
from robots.protocol.messages import segment_of
from service.contact import Contact, Window, held_back
from service.divergence import Divergence, Watch, watch
from service.estimator import Estimate, EstimatorConfig, frozen, update
from service.limits import (ANGULAR_SPEED, LINEAR_SPEED, SINGULARITY, WORKSPACE, Box, JointLimits, Singularity,
                            cap, keep_inside, ramp_down, slew)
from service.observation import Observation, check_observation
from skills.cascade import Cascade
from skills.errors import InvalidArgument

MOVING, GRIPPING, DONE = "moving", "gripping", "done"
# The codes an abort verdict starts with (Command.abort = "CODE: details").
SEGMENT_TIMEOUT, POLICY_NONFINITE, POLICY_DIVERGED, SINGULAR, GRASP_EMPTY = (
    "SEGMENT_TIMEOUT", "POLICY_NONFINITE", "POLICY_DIVERGED", "SINGULARITY", "GRASP_EMPTY")
VERDICTS = (SEGMENT_TIMEOUT, POLICY_NONFINITE, POLICY_DIVERGED, SINGULAR, GRASP_EMPTY)
_ZERO3 = np.zeros(3)
_ZERO3.flags.writeable = False
_TIME_ROUNDING = 1e-6    # s: robot times are sums of periods; far below any period
BRAKING_SHARE = 0.5      # of a_max, the deceleration the IK's joint-limit look-ahead counts on
_SAME_INSTANT_S = 1e-6   # s: states closer than this are one observation again (the command stands)


@dataclass(frozen=True)
class ExecutorConfig:
    max_speed: float = 0.25             # Cartesian speed cap (m/s)
    max_angular_speed: float = 1.0      # angular speed cap (rad/s)
    workspace: Box = field(default_factory=Box)                  # commands never carry the ee out of it
    joints: JointLimits = field(default_factory=JointLimits)     # a_max, j_max: the driver's; () = none
    singularity: Singularity = field(default_factory=Singularity)
    divergence: Divergence = field(default_factory=Divergence)
    contact: Contact = field(default_factory=Contact)
    segment_timeout_factor: float = 10.0   # a segment aborts after max(factor x its demo duration,
    segment_timeout_min_s: float = 50.0    # this): 50 s = the paper's 1000 control steps at 20 Hz
    grip_min_s: float = 0.3             # hold still at least this long after a gripper command
    grip_settle_width: float = 5e-4     # fingers count as settled when the width changes less (m/step)
    grip_timeout_s: float = 2.0         # ... or after this long, whatever the fingers do
    empty_grasp_width: float = 0.003    # a grasp that closes the hand below this (m) where the demo
                                        # held 3x as much or more took nothing: GRASP_EMPTY (0: never)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    ik: IKConfig = field(default_factory=lambda: IKConfig(dt=0.05))   # dt: the control period

    def __post_init__(self):
        for name in ("max_speed", "max_angular_speed", "segment_timeout_factor", "segment_timeout_min_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InvalidArgument(f"ExecutorConfig.{name} must be finite and > 0, got {value}")
        if not (math.isfinite(self.empty_grasp_width) and self.empty_grasp_width >= 0):
            raise InvalidArgument(f"ExecutorConfig.empty_grasp_width must be finite and >= 0, got "
                                  f"{self.empty_grasp_width}")


@dataclass(frozen=True)
class Command:
    qdot: np.ndarray             # (nq,) rad/s, finite and within limits
    gripper: float               # -1 open, +1 close
    segment: int
    phase: str
    ee_velocity: np.ndarray      # (3,) the Cartesian velocity asked of the IK (m/s)
    estimate: np.ndarray         # (3,) the position the decision was taken on
    clipped: tuple = ()          # the limits that changed this command (service/limits.py names)
    abort: str = ""              # why the goal must stop ("CODE: details"), "" while it may go on


@dataclass(frozen=True)
class ExecutorState:
    segment: int = 0
    phase: str = MOVING
    gripper: float = -1.0
    estimate: Estimate | None = None
    orientation: OrientationPlan | None = None
    start_distance: float = 0.0
    grip_since: float = 0.0
    last_width: float = 0.0
    qdot: tuple = ()                   # the last command (rad/s); () = none yet, the arm at rest
    acceleration: tuple = ()           # its change over its period (rad/s^2)
    segment_since: float | None = None  # robot time the segment's first control period began
    watch: Watch | None = None
    contact: Window | None = None      # while near a gripper subgoal (service/contact.py)
    abort: str = ""                    # once set, every later command ramps down with it


@dataclass(frozen=True)
class Plan:
    """What the step needs besides the state: the cascade, the arm model, the settings."""

    cascade: Cascade
    model: object
    config: ExecutorConfig = ExecutorConfig()

    def __post_init__(self):
        # Per-tick constants, made once (not fields: they follow from the fields).
        cfg, nq = self.config, self.model.nq
        dt = self.cascade.manifest.get("demo", {}).get("dt")
        # The segment's demo duration; an unsegmented policy's own duration is the whole demo's.
        seconds = [(s.end_frame - s.start_frame) * dt if dt else s.policy.duration for s in self.cascade.segments]
        timeouts = [max(cfg.segment_timeout_factor * d, cfg.segment_timeout_min_s) for d in seconds]
        object.__setattr__(self, "_demo_seconds", seconds)
        object.__setattr__(self, "_timeouts", timeouts)
        object.__setattr__(self, "_v_max", self.model.v_max.tolist())
        object.__setattr__(self, "_rest", (0.0,) * nq)
        object.__setattr__(self, "_watched", cfg.divergence.windows > 0)
        # The IK locks a joint once it could no longer stop before its limit band braking at a
        # share of a_max: the slew that follows it keeps the rest for bringing an acceleration
        # down at the jerk limit, and for the measured joints lagging the commanded ones.
        braking = tuple(BRAKING_SHARE * a for a in cfg.joints.a_max)
        object.__setattr__(self, "_ik", replace(cfg.ik, braking=braking) if braking else cfg.ik)
        margin = cfg.ik.limit_margin
        object.__setattr__(self, "_band", ((self.model.q_min + margin).tolist(), (self.model.q_max - margin).tolist()))


def step(plan: Plan, state: ExecutorState, obs: Observation) -> tuple[ExecutorState, Command]:
    q, qd, measured, quat = check_observation(obs, plan.model.nq)
    cfg, segments = plan.config, plan.cascade.segments
    # One Jacobian per tick: the estimator's motion model and the IK both use it.
    J = plan.model.jacobian_unchecked(q)
    prior = state.estimate
    # The period this command will be held for: the control period, less if states came
    # faster; none for a repeated observation (the command then stands).
    dt = cfg.ik.dt if prior is None else _clip(obs.t - prior.t, 0.0, cfg.ik.dt)
    if dt < _SAME_INSTANT_S:     # (the slew's braking sums divide by dt^2: 1e-170 s failed them)
        dt = 0.0
    moved = J[:3].dot(qd)
    estimate = update(cfg.estimator, prior, measured, moved, obs.t)
    state = _with(state, estimate=estimate)
    x = estimate.position
    if state.abort:
        return _send(plan, state, x, None, _ZERO3, (), dt, q)
    if state.phase == GRIPPING:
        settled = abs(obs.gripper_width - state.last_width) < cfg.grip_settle_width
        waited = obs.t - state.grip_since
        if not ((waited >= cfg.grip_min_s and settled) or waited >= cfg.grip_timeout_s):
            return _hold(plan, replace(state, last_width=obs.gripper_width), x, q, obs.t, dt)
        reason = _empty_grasp(plan, state.segment, obs.gripper_width)
        if reason:
            return _send(plan, replace(state, abort=reason), x, None, _ZERO3, (), dt, q)
        # The tick that ends the gripping counts to the segment that gripped: the next one's
        # clock starts with the next period, as the service and the evaluator count steps.
        state = _begin(plan, replace(state, segment=state.segment + 1, phase=MOVING), x, quat, obs.t + cfg.ik.dt)
    if state.orientation is None:
        state = _begin(plan, state, x, quat, obs.t)
    seg = segments[state.segment]
    distance = _distance(x, seg.subgoal)
    arrived, v = distance <= seg.epsilon, None
    if state.phase == MOVING and seg.gripper != 0.0 and not arrived:
        state, arrived, v = _contact(plan, state, seg, x, distance, moved, dt, obs.t)
    if state.phase == MOVING and arrived:
        if seg.gripper != 0.0:
            state = replace(state, phase=GRIPPING, gripper=seg.gripper, grip_since=obs.t,
                            last_width=obs.gripper_width, contact=None)
            return _hold(plan, state, x, q, obs.t, dt)
        if state.segment + 1 == len(segments):
            state = replace(state, phase=DONE)
        else:   # a subgoal with no gripper action (a split, skills/loops.py): switch at once
            state = _begin(plan, replace(state, segment=state.segment + 1), x, quat, obs.t + cfg.ik.dt)
            seg = segments[state.segment]
            distance = _distance(x, seg.subgoal)
    if state.phase != DONE:
        reason = _timeout(plan, state, obs.t)
        if reason:
            return _send(plan, replace(state, abort=reason), x, None, _ZERO3, (), dt, q)
    return _follow(plan, state, seg, x, distance, q, quat, J, obs.t, dt, v)


def _empty_grasp(plan: Plan, k: int, width: float) -> str:
    """GRASP_EMPTY when segment k's grasp closed the hand on nothing: the fingers settled below
    `empty_grasp_width` where the demo's hand held three times that or more. Without it the goal
    carried an empty hand on and was logged a success (a grasp shoved off the object)."""
    seg, limit = plan.cascade.segments[k], plan.config.empty_grasp_width
    held = seg.held_width
    if seg.gripper <= 0 or held is None or limit <= 0 or held < 3 * limit or width >= limit:
        return ""
    return (f"{GRASP_EMPTY}: segment {k}'s grasp closed the hand to {1000 * width:.1f} mm, where the demo's "
            f"held {1000 * held:.1f} mm: it took nothing (a missed or shoved grasp)")


def _clip(value: float, low: float, high: float) -> float:
    """Comparisons in place of the builtins max()/min() of two floats, which cost as much as a
    numpy call on a small array."""
    return low if value < low else high if value > high else value


def _with(state: ExecutorState, **changes) -> ExecutorState:
    """replace(state, **changes) at a sixth of its cost: this runs every tick."""
    values = state.__dict__.copy()
    values.update(changes)
    return frozen(ExecutorState, values)


def _distance(a: np.ndarray, b: np.ndarray) -> float:
    """|a - b| for 3-vectors, in Python floats: a fifth of np.linalg.norm's call cost."""
    (a0, a1, a2), (b0, b1, b2) = a.tolist(), b.tolist()
    return math.hypot(a0 - b0, a1 - b1, a2 - b2)


def _begin(plan: Plan, state: ExecutorState, x: np.ndarray, quat: np.ndarray, since: float) -> ExecutorState:
    segments = plan.cascade.segments
    if state.segment >= len(segments):
        return replace(state, segment=len(segments) - 1, phase=DONE, watch=None)
    seg = segments[state.segment]
    goal_q = quat if seg.orientation is None else seg.orientation
    return replace(state, orientation=OrientationPlan(quat, goal_q), start_distance=_distance(x, seg.subgoal),
                   segment_since=since, watch=None, contact=None)


def _contact(plan: Plan, state: ExecutorState, seg, x: np.ndarray, distance: float, moved: np.ndarray,
             dt: float, t: float) -> tuple[ExecutorState, bool, np.ndarray | None]:
    """The contact test short of a gripper subgoal (service/contact.py): the state with its
    window, whether the hand is held back there, and the policy's velocity if it was asked."""
    cfg = plan.config.contact
    if distance > cfg.radius_factor * seg.epsilon:
        return (state if state.contact is None else _with(state, contact=None)), False, None
    v = seg.policy.velocity_at(x)
    window, held = held_back(cfg, state.contact, moved.tolist(), v.tolist(), dt, t)
    return _with(state, contact=window), held, v


def _timeout(plan: Plan, state: ExecutorState, t: float) -> str:
    """SEGMENT_TIMEOUT once the segment's control periods, this one included, add up to its limit."""
    k, limit = state.segment, plan._timeouts[state.segment]
    if state.segment_since is None or t - state.segment_since + plan.config.ik.dt < limit - _TIME_ROUNDING:
        return ""
    cfg, n = plan.config, len(plan.cascade.segments)
    return (f"{SEGMENT_TIMEOUT}: {segment_of(k, n)} did not reach its subgoal within {limit:g} s "
            f"(max of {cfg.segment_timeout_factor:g} x its demo's {plan._demo_seconds[k]:g} s and "
            f"{cfg.segment_timeout_min_s:g} s)")


def _follow(plan: Plan, state: ExecutorState, seg, x: np.ndarray, distance: float, q: np.ndarray,
            quat: np.ndarray, J: np.ndarray, t: float, dt: float, v: np.ndarray | None = None
            ) -> tuple[ExecutorState, Command]:
    cfg = plan.config
    if v is None:                         # (the contact test may have asked the policy already)
        v = seg.policy.velocity_at(x)     # x: the estimate, finite (checked inputs, finite filter)
    vx, vy, vz = v.tolist()
    if not math.isfinite(vx + vy + vz):
        reason = f"{POLICY_NONFINITE}: segment {state.segment}'s policy returned {v.tolist()} at {x.tolist()}"
        return _send(plan, replace(state, abort=reason), x, None, _ZERO3, (), dt, q)
    if state.phase == MOVING and plan._watched and seg.policy.stable:
        window, reason = watch(cfg.divergence, state.watch, seg.policy, x, state.estimate.variance, t)
        if reason:
            reason = f"{POLICY_DIVERGED}: segment {state.segment}: {reason}"
            return _send(plan, _with(state, watch=window, abort=reason), x, None, _ZERO3, (), dt, q)
        if window is not state.watch:
            state = _with(state, watch=window)
    clipped = ()
    vx, vy, vz, capped = cap(vx, vy, vz, cfg.max_speed)
    if capped:
        clipped += (LINEAR_SPEED,)
    (vx, vy, vz), kept = keep_inside(x.tolist(), (vx, vy, vz), cfg.workspace, cfg.ik.dt)
    if kept:
        clipped += (WORKSPACE,)
        vx, vy, vz, capped = cap(vx, vy, vz, cfg.max_speed)     # the way back in may add to the policy's
        if capped and LINEAR_SPEED not in clipped:
            clipped += (LINEAR_SPEED,)
    start = state.start_distance
    progress = _clip(1.0 - distance / (start if start > 1e-9 else 1e-9), 0.0, 1.0)
    target = state.orientation.quaternion_at(progress)
    # gain * rotation vector in floats, straight into the twist (the gain is checked by IKConfig).
    wx, wy, wz = rotation_toward(quat, target).tolist()
    gain = cfg.ik.orientation_gain
    wx, wy, wz, capped = cap(gain * wx, gain * wy, gain * wz, cfg.max_angular_speed)
    if capped:
        clipped += (ANGULAR_SPEED,)
    factor, sigma = cfg.singularity.scale(J)
    if sigma < cfg.singularity.halt_below:
        reason = (f"{SINGULAR}: sigma_min of the Jacobian is {sigma:.4f}, below {cfg.singularity.halt_below:g}: "
                  f"the arm is (nearly) stretched out or folded; move it away before invoking again")
        return _send(plan, replace(state, abort=reason), x, None, _ZERO3, (SINGULARITY,), dt, q)
    if factor < 1.0:
        vx, vy, vz, wx, wy, wz = vx * factor, vy * factor, vz * factor, wx * factor, wy * factor, wz * factor
        clipped += (SINGULARITY,)
    qdot = _within_caps(_finite(joint_velocities(plan.model, q, np.array((vx, vy, vz, wx, wy, wz)), J, plan._ik)),
                        J, cfg)
    return _send(plan, state, x, qdot, np.array((vx, vy, vz)), clipped, dt, q)


def _hold(plan: Plan, state: ExecutorState, x: np.ndarray, q: np.ndarray, t: float, dt: float
          ) -> tuple[ExecutorState, Command]:
    """Holding still while the fingers act; the segment's clock runs on."""
    reason = _timeout(plan, state, t)
    return _send(plan, replace(state, abort=reason) if reason else state, x, None, _ZERO3, (), dt, q)


def _send(plan: Plan, state: ExecutorState, x: np.ndarray, qdot: np.ndarray | None, v: np.ndarray,
          clipped: tuple, dt: float, q: np.ndarray) -> tuple[ExecutorState, Command]:
    """The command toward `qdot` (None: rest) within the joint limits, and the state that remembers it."""
    limits = plan.config.joints
    if limits.none:
        qdot = np.zeros(plan.model.nq) if qdot is None else qdot
    else:
        previous, acceleration = state.qdot or plan._rest, state.acceleration or plan._rest
        if dt > 0.0:
            desired = plan._rest if qdot is None else qdot.tolist()
            values, acceleration, held = slew(desired, previous, acceleration, dt, plan._v_max, limits,
                                              _braking_alone(plan, q, previous))
            clipped += held
        else:
            values = previous
        qdot = np.array(values)
        state = _with(state, qdot=tuple(values), acceleration=tuple(acceleration))
    return state, frozen(Command, {"qdot": qdot, "gripper": state.gripper, "segment": state.segment,
                                   "phase": state.phase, "ee_velocity": v, "estimate": x, "clipped": clipped,
                                   "abort": state.abort})


def _braking_alone(plan: Plan, q: np.ndarray, previous: tuple) -> frozenset:
    """The joints whose last command, held a period and then braked as the IK counts on, would
    carry them out of the IK's limit band: each brakes as hard as its own limits allow, not at
    the pace the other joints' limits set for a command that keeps its direction."""
    stop = plan._ik.stopping_points(q, previous).tolist()
    return frozenset(i for i, (s, lo, hi) in enumerate(zip(stop, *plan._band)) if s > hi or s < lo)


def _within_caps(qdot: np.ndarray, J: np.ndarray, cfg: ExecutorConfig) -> np.ndarray:
    """`qdot` scaled down, if need be, so that the twist it achieves is within the speed caps:
    with joints locked at a position limit the IK cannot give the twist asked, and what it
    gives instead may be faster (0.32 m/s against 0.25). Scaling keeps every joint's bounds."""
    (vx, vy, vz, wx, wy, wz) = J.dot(qdot).tolist()
    linear, angular = math.hypot(vx, vy, vz), math.hypot(wx, wy, wz)
    if linear <= cfg.max_speed and angular <= cfg.max_angular_speed:
        return qdot
    return qdot * min(cfg.max_speed / linear if linear > cfg.max_speed else 1.0,
                      cfg.max_angular_speed / angular if angular > cfg.max_angular_speed else 1.0)


def _finite(qdot: np.ndarray) -> np.ndarray:
    """Last line of defence after the IK, which promises finite values within the velocity
    limits exactly (robots/ik.py, step 3; tests/unit/test_ik.py holds it to that)."""
    if not (math.isfinite(sum(qdot.tolist())) or np.isfinite(qdot).all()):
        return np.zeros(len(qdot))
    return qdot


def stopping(plan: Plan, state: ExecutorState) -> list[np.ndarray]:
    """The commands, one per control period, that bring the state's last command to rest within
    the joint limits (the last all zeros): for a goal that ends while the arm moves. Empty when
    the arm was commanded to rest, or no joint limits are known (nothing is then remembered)."""
    cfg = plan.config
    return [np.array(v) for v in ramp_down(state.qdot or plan._rest, state.acceleration or plan._rest, cfg.ik.dt,
                                           plan._v_max, cfg.joints)]


def resumed_state(cascade: Cascade, k: int) -> ExecutorState:
    """Where an executor resumes at segment k >= 1 (an evaluation reset): segment k-1 ended,
    the gripper as the last action before k left it, no estimate yet."""
    actions = [s.gripper for s in cascade.segments[:k] if s.gripper != 0.0]
    return ExecutorState(segment=k, gripper=actions[-1] if actions else ExecutorState.gripper)


class Executor:
    """`Executor(cascade, model, config).step(observation) -> command`, keeping the state."""

    def __init__(self, cascade: Cascade, model, config: ExecutorConfig = ExecutorConfig()):
        if cascade.dim != 3:
            raise InvalidArgument(f"the executor drives a 3-D end effector; this cascade is {cascade.dim}-D")
        config.joints.check(model.nq)
        self.plan = Plan(cascade, model, config)
        self.state = ExecutorState()

    def step(self, obs: Observation) -> Command:
        self.state, command = step(self.plan, self.state, obs)
        return command

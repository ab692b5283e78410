"""The cascade executor: one pure step from an observation to a joint-velocity command.

    state, command = step(plan, state, observation)

No I/O, no clock, no hidden globals: time comes in the observation, everything the step
remembers is in ExecutorState. The Zenoh service, the in-process evaluator and log replay all
call this one function; `Executor` is a small convenience wrapper that keeps the state.

Per step: the position estimate is updated (service/estimator.py: the switching test never
sees ground truth, only the measured, possibly noisy, end-effector position); then
  moving   follow pi_k at the estimate until |x_hat - g_k| <= eps_k, orientation slerped from
           the segment's start orientation to the subgoal's by progress along the way;
  gripping hold still, command the segment's gripper action, wait until the fingers settle;
  done     after the last subgoal, keep following the last policy (it holds its equilibrium).
Every command is finite and within the Cartesian speed cap and the joint velocity limits.
"""

import math
from dataclasses import dataclass, field, replace

import numpy as np

from robots.ik import IKConfig, joint_velocities
from robots.orientation import OrientationPlan, rotation_toward
from service.estimator import Estimate, EstimatorConfig, frozen, update
from skills.cascade import Cascade
from skills.errors import InvalidArgument

MOVING, GRIPPING, DONE = "moving", "gripping", "done"
_SHAPES = {"q": (7,), "qd": (7,), "ee_position": (3,), "ee_orientation": (4,)}


@dataclass(frozen=True)
class ExecutorConfig:
    max_speed: float = 0.25             # Cartesian speed cap (m/s)
    grip_min_s: float = 0.3             # hold still at least this long after a gripper command
    grip_settle_width: float = 5e-4     # fingers count as settled when the width changes less (m/step)
    grip_timeout_s: float = 2.0         # ... or after this long, whatever the fingers do
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    ik: IKConfig = field(default_factory=lambda: IKConfig(dt=0.05))   # dt: the control period


@dataclass(frozen=True)
class Observation:
    t: float
    q: np.ndarray                # (7,) joint positions
    qd: np.ndarray               # (7,) joint velocities
    ee_position: np.ndarray      # (3,) as the controller receives it (may be noisy)
    ee_orientation: np.ndarray   # (4,) xyzw
    gripper_width: float         # m


@dataclass(frozen=True)
class Command:
    qdot: np.ndarray             # (7,) rad/s, finite and within limits
    gripper: float               # -1 open, +1 close
    segment: int
    phase: str
    ee_velocity: np.ndarray      # (3,) the Cartesian velocity asked of the IK (m/s)
    estimate: np.ndarray         # (3,) the position the decision was taken on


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


@dataclass(frozen=True)
class Plan:
    """What the step needs besides the state: the cascade, the arm model, the settings."""

    cascade: Cascade
    model: object
    config: ExecutorConfig = ExecutorConfig()


def check_observation(obs: Observation) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """q, qd, ee_position, ee_orientation as float arrays, or InvalidArgument naming the field."""
    try:
        q, qd = np.asarray(obs.q, dtype=float), np.asarray(obs.qd, dtype=float)
        p, o = np.asarray(obs.ee_position, dtype=float), np.asarray(obs.ee_orientation, dtype=float)
        # One finite sum proves every entry finite; anything else (a bad shape, a NaN, an
        # overflowing sum of finite values) goes to the field-by-field check below.
        if (q.shape == (7,) and qd.shape == (7,) and p.shape == (3,) and o.shape == (4,)
                and math.isfinite(sum(q.tolist()) + sum(qd.tolist()) + sum(p.tolist()) + sum(o.tolist())
                                  + obs.t + obs.gripper_width)):
            return q, qd, p, o
    except (TypeError, ValueError):
        pass
    return _check_each_field(obs)


def _check_each_field(obs: Observation) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    arrays = []
    for name, (size,) in _SHAPES.items():
        try:
            value = np.asarray(getattr(obs, name), dtype=float)
        except (TypeError, ValueError):
            value = None
        # A finite sum proves every entry finite; np.isfinite only settles the rare rest (overflow).
        if (value is None or value.shape != (size,)
                or not (math.isfinite(sum(value.tolist())) or np.isfinite(value).all())):
            raise InvalidArgument(f"observation.{name}: expected ({size},) finite values, got {value!r}")
        arrays.append(value)
    if not (math.isfinite(obs.t) and math.isfinite(obs.gripper_width)):
        raise InvalidArgument("observation.t and observation.gripper_width must be finite")
    return tuple(arrays)


def step(plan: Plan, state: ExecutorState, obs: Observation) -> tuple[ExecutorState, Command]:
    q, qd, measured, quat = check_observation(obs)
    cfg, segments = plan.config, plan.cascade.segments
    # One Jacobian per tick: the estimator's motion model and the IK both use it.
    J = plan.model.jacobian_unchecked(q)
    estimate = update(cfg.estimator, state.estimate, measured, J[:3].dot(qd), obs.t)
    state = _with_estimate(state, estimate)
    x = estimate.position
    if state.phase == GRIPPING:
        settled = abs(obs.gripper_width - state.last_width) < cfg.grip_settle_width
        waited = obs.t - state.grip_since
        if not ((waited >= cfg.grip_min_s and settled) or waited >= cfg.grip_timeout_s):
            state = replace(state, last_width=obs.gripper_width)
            return state, _hold(state, x)
        state = _begin(plan, replace(state, segment=state.segment + 1, phase=MOVING), x, quat)
    if state.orientation is None:
        state = _begin(plan, state, x, quat)
    seg = segments[state.segment]
    distance = _distance(x, seg.subgoal)
    if state.phase == MOVING and distance <= seg.epsilon:
        if seg.gripper != 0.0:
            state = replace(state, phase=GRIPPING, gripper=seg.gripper, grip_since=obs.t,
                            last_width=obs.gripper_width)
            return state, _hold(state, x)
        state = replace(state, phase=DONE)
    if state.phase == GRIPPING:
        return state, _hold(state, x)
    return state, _follow(plan, state, seg, x, distance, q, quat, J)


def _with_estimate(state: ExecutorState, estimate: Estimate) -> ExecutorState:
    """replace(state, estimate=estimate) at a sixth of its cost: this runs every tick."""
    values = state.__dict__.copy()
    values["estimate"] = estimate
    return frozen(ExecutorState, values)


def _distance(a: np.ndarray, b: np.ndarray) -> float:
    """|a - b| for 3-vectors, in Python floats: a fifth of np.linalg.norm's call cost."""
    (a0, a1, a2), (b0, b1, b2) = a.tolist(), b.tolist()
    return math.hypot(a0 - b0, a1 - b1, a2 - b2)


def _begin(plan: Plan, state: ExecutorState, x: np.ndarray, quat: np.ndarray) -> ExecutorState:
    segments = plan.cascade.segments
    if state.segment >= len(segments):
        return replace(state, segment=len(segments) - 1, phase=DONE)
    seg = segments[state.segment]
    goal_q = quat if seg.orientation is None else seg.orientation
    return replace(state, orientation=OrientationPlan(quat, goal_q), start_distance=_distance(x, seg.subgoal))


def _follow(plan: Plan, state: ExecutorState, seg, x: np.ndarray, distance: float, q: np.ndarray,
            quat: np.ndarray, J: np.ndarray) -> Command:
    cfg = plan.config
    v = seg.policy.velocity_at(x)         # x: the estimate, finite (checked inputs, finite filter)
    vx, vy, vz = v.tolist()
    speed = math.hypot(vx, vy, vz)
    if not math.isfinite(speed):
        v, vx, vy, vz, speed = np.zeros(3), 0.0, 0.0, 0.0, 0.0
    if speed > cfg.max_speed:
        v = v * (cfg.max_speed / speed)
        vx, vy, vz = v.tolist()
    # Comparisons in place of the builtins max()/min() of two floats, which cost as much as a
    # numpy call on a small array.
    start = state.start_distance
    progress = 1.0 - distance / (start if start > 1e-9 else 1e-9)
    progress = 0.0 if progress < 0.0 else 1.0 if progress > 1.0 else progress
    target = state.orientation.quaternion_at(progress)
    # gain * rotation vector in floats, straight into the twist (the gain is checked by IKConfig).
    wx, wy, wz = rotation_toward(quat, target).tolist()
    gain = cfg.ik.orientation_gain
    twist = np.array((vx, vy, vz, gain * wx, gain * wy, gain * wz))
    qdot = _finite(joint_velocities(plan.model, q, twist, J, cfg.ik))
    return frozen(Command, {"qdot": qdot, "gripper": state.gripper, "segment": state.segment,
                             "phase": state.phase, "ee_velocity": v, "estimate": x})


def _hold(state: ExecutorState, x: np.ndarray) -> Command:
    return Command(np.zeros(7), state.gripper, state.segment, state.phase, np.zeros(3), x)


def _finite(qdot: np.ndarray) -> np.ndarray:
    """Last line of defence after the IK, which promises finite values within the velocity
    limits exactly (robots/ik.py, step 3; tests/unit/test_ik.py holds it to that)."""
    if not (math.isfinite(sum(qdot.tolist())) or np.isfinite(qdot).all()):
        return np.zeros(7)
    return qdot


def resumed_state(cascade: Cascade, k: int) -> ExecutorState:
    """Where an executor resumes at segment k >= 1 (an evaluation reset): segment k-1 ended,
    its gripper action done, no estimate yet."""
    return ExecutorState(segment=k, gripper=cascade.segments[k - 1].gripper)


class Executor:
    """`Executor(cascade, model, config).step(observation) -> command`, keeping the state."""

    def __init__(self, cascade: Cascade, model, config: ExecutorConfig = ExecutorConfig()):
        if cascade.dim != 3:
            raise InvalidArgument(f"the executor drives a 3-D end effector; this cascade is {cascade.dim}-D")
        self.plan = Plan(cascade, model, config)
        self.state = ExecutorState()

    def step(self, obs: Observation) -> Command:
        self.state, command = step(self.plan, self.state, obs)
        return command

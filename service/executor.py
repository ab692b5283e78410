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

from dataclasses import dataclass, field, replace

import numpy as np

from robots.ik import IKConfig, solve
from robots.orientation import OrientationPlan, angular_velocity_toward
from service.estimator import Estimate, EstimatorConfig, update
from skills.cascade import Cascade
from skills.errors import InvalidArgument

MOVING, GRIPPING, DONE = "moving", "gripping", "done"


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


def check_observation(obs: Observation) -> None:
    for name, shape in (("q", (7,)), ("qd", (7,)), ("ee_position", (3,)), ("ee_orientation", (4,))):
        value = np.asarray(getattr(obs, name), dtype=float)
        if value.shape != shape or not np.all(np.isfinite(value)):
            raise InvalidArgument(f"observation.{name}: expected {shape} finite values, got {value!r}")
    if not (np.isfinite(obs.t) and np.isfinite(obs.gripper_width)):
        raise InvalidArgument("observation.t and observation.gripper_width must be finite")


def step(plan: Plan, state: ExecutorState, obs: Observation) -> tuple[ExecutorState, Command]:
    check_observation(obs)
    cfg, segments = plan.config, plan.cascade.segments
    ee_velocity = plan.model.jacobian(obs.q)[:3] @ obs.qd
    estimate = update(cfg.estimator, state.estimate, np.asarray(obs.ee_position, float), ee_velocity, obs.t)
    state = replace(state, estimate=estimate)
    x = estimate.position
    if state.phase == GRIPPING:
        settled = abs(obs.gripper_width - state.last_width) < cfg.grip_settle_width
        waited = obs.t - state.grip_since
        if not ((waited >= cfg.grip_min_s and settled) or waited >= cfg.grip_timeout_s):
            state = replace(state, last_width=obs.gripper_width)
            return state, _hold(state, x)
        state = _begin(plan, replace(state, segment=state.segment + 1, phase=MOVING), x, obs)
    if state.orientation is None:
        state = _begin(plan, state, x, obs)
    seg = segments[state.segment]
    if state.phase == MOVING and np.linalg.norm(x - seg.subgoal) <= seg.epsilon:
        if seg.gripper != 0.0:
            state = replace(state, phase=GRIPPING, gripper=seg.gripper, grip_since=obs.t,
                            last_width=obs.gripper_width)
            return state, _hold(state, x)
        state = replace(state, phase=DONE)
    if state.phase == GRIPPING:
        return state, _hold(state, x)
    return state, _follow(plan, state, seg, x, obs)


def _begin(plan: Plan, state: ExecutorState, x: np.ndarray, obs: Observation) -> ExecutorState:
    segments = plan.cascade.segments
    if state.segment >= len(segments):
        return replace(state, segment=len(segments) - 1, phase=DONE)
    seg = segments[state.segment]
    goal_q = obs.ee_orientation if seg.orientation is None else seg.orientation
    return replace(state, orientation=OrientationPlan(np.asarray(obs.ee_orientation, float), goal_q),
                   start_distance=float(np.linalg.norm(x - seg.subgoal)))


def _follow(plan: Plan, state: ExecutorState, seg, x: np.ndarray, obs: Observation) -> Command:
    cfg = plan.config
    v = seg.policy.velocity(x[None])[0]
    speed = float(np.linalg.norm(v))
    if not np.isfinite(speed):
        v, speed = np.zeros(3), 0.0
    if speed > cfg.max_speed:
        v = v * (cfg.max_speed / speed)
    progress = 1.0 - np.linalg.norm(x - seg.subgoal) / max(state.start_distance, 1e-9)
    target = state.orientation.at(float(np.clip(progress, 0.0, 1.0)))
    w = angular_velocity_toward(np.asarray(obs.ee_orientation, float), target, cfg.ik.orientation_gain)
    qdot = _limited(plan, solve(plan.model, np.asarray(obs.q, float), v, w, cfg.ik).qdot)
    return Command(qdot, state.gripper, state.segment, state.phase, v, x)


def _hold(state: ExecutorState, x: np.ndarray) -> Command:
    return Command(np.zeros(7), state.gripper, state.segment, state.phase, np.zeros(3), x)


def _limited(plan: Plan, qdot: np.ndarray) -> np.ndarray:
    """Last line of defence after the IK: finite, and within the joint velocity limits."""
    if not np.all(np.isfinite(qdot)):
        return np.zeros(7)
    limit = plan.model.v_max
    return np.clip(qdot, -limit, limit)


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

"""A goal as the service runs it, and the pure helpers on it: the observation a state gives the
executor, whether two states are one observation published twice, how far a segment has come,
and the messages that report it (its status, the trace of one step, an arrival by contact)."""

import math
from dataclasses import dataclass

import numpy as np

from robots.protocol import messages as m
from service.contact import arrived_short
from service.executor import Command, Executor


@dataclass
class Goal:
    id: str
    skill: str
    version: int
    executor: Executor
    segments: int
    state: str = "accepted"
    segment: int = 0
    phase: str = ""
    steps: list = None              # control steps spent per segment
    last_status_t: float = -math.inf
    answered: tuple | None = None   # (state, JointVelocityCommand): the last state stepped on and its answer
    gripper: float | None = None
    progress: float = 0.0
    reason: str = ""


def same_observation(a: m.RobotState, b: m.RobotState) -> bool:
    """The same robot time and the same measurements: one observation, published twice."""
    return (a.t == b.t and a.joints == b.joints and a.ee_pose.pose == b.ee_pose.pose
            and a.gripper_width == b.gripper_width)


def progress(executor: Executor) -> float:
    """Share of the current segment's start distance covered, on the executor's own estimate."""
    state, plan = executor.state, executor.plan
    if state.estimate is None or state.start_distance <= 0:
        return 0.0
    segment = plan.cascade.segments[min(state.segment, len(plan.cascade.segments) - 1)]
    left = float(np.linalg.norm(state.estimate.position - segment.subgoal)) / state.start_distance
    return float(min(max(1.0 - left, 0.0), 1.0))


def goal_status(goal: Goal, robot: str, seq: int, t: float) -> m.GoalStatus:
    return m.GoalStatus(timestamp=m.now(), seq=seq, robot=robot, goal_id=goal.id, skill=goal.skill,
                        version=goal.version, state=goal.state, segment=goal.segment, segments=goal.segments,
                        phase=goal.phase, progress=goal.progress, reason=goal.reason[:m.MAX_TEXT], steps=list(goal.steps),
                        t=t)


def executor_trace(goal: Goal, state: m.RobotState, command: Command, seq: int) -> m.ExecutorTrace:
    """What the executor made of one state: logged, never published."""
    return m.ExecutorTrace(
        timestamp=m.now(), seq=seq, goal_id=goal.id, state_seq=state.seq, t=state.t, segment=command.segment,
        phase=command.phase, estimate=command.estimate.tolist(), ee_velocity=command.ee_velocity.tolist(),
        qdot=command.qdot.tolist(), gripper=command.gripper, clipped=list(command.clipped), abort=command.abort)


def contact_note(goal: Goal, command: Command) -> str:
    """For the session log, at the step a segment began gripping: that it arrived by contact and
    how far from its subgoal (service/contact.py), or "" when it arrived within eps."""
    segment = goal.executor.plan.cascade.segments[command.segment]
    short = arrived_short(segment.subgoal, segment.epsilon, command.estimate)
    if not short:
        return ""
    return (f"goal {goal.id}: segment {command.segment} arrived by contact, {1000 * short:.1f} mm from its "
            f"subgoal (eps {1000 * segment.epsilon:.0f} mm): the hand was held back")

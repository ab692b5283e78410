"""A goal as the service runs it, and the pure helpers on it: the observation a state gives the
executor, whether two states are one observation published twice, how far a segment has come."""

import math
from dataclasses import dataclass

import numpy as np

from robots.protocol import messages as m
from service.executor import Executor, Observation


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


def observation(state: m.RobotState) -> Observation:
    p, o = state.ee_pose.pose.position, state.ee_pose.pose.orientation
    return Observation(state.t, np.array(state.joints.position), np.array(state.joints.velocity),
                       np.array([p.x, p.y, p.z]), np.array([o.x, o.y, o.z, o.w]), state.gripper_width)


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

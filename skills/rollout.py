"""Kinematic rollouts of policies and cascades (forward Euler, no robot): for plots, the
LASA benchmark and tests. The executor on a robot lives in service/."""

from dataclasses import dataclass

import numpy as np

from skills.cascade import Cascade
from skills.policy import Policy


def rollout(policy: Policy, start, dt: float, steps: int, radius: float = 0.0) -> np.ndarray:
    """Positions (n, d) of x <- x + dt * policy(x) from `start`, stopping early once within
    `radius` of the policy's goal (radius 0: run all steps)."""
    x = np.asarray(start, dtype=np.float64).reshape(1, -1)
    path = [x[0]]
    for _ in range(steps):
        x = x + dt * policy.velocity(x)
        path.append(x[0])
        if radius > 0 and np.linalg.norm(x[0] - policy.goal) <= radius:
            break
    return np.array(path)


@dataclass(frozen=True)
class CascadeRollout:
    paths: list[np.ndarray]   # per segment, positions while that segment was active
    reached: list[bool]       # per segment, whether its subgoal was reached within epsilon


def rollout_cascade(cascade: Cascade, start, dt: float, max_steps: int = 1000) -> CascadeRollout:
    """The switching rule of the high-level controller: follow segment k's policy until within
    epsilon_k of subgoal k (at most `max_steps` steps), then go on with segment k + 1 from
    where the arm is. A segment that times out is recorded as not reached and the rollout
    continues from where it stopped."""
    x = np.asarray(start, dtype=np.float64)
    paths, reached = [], []
    for seg in cascade.segments:
        path = [x]
        for _ in range(max_steps):
            if np.linalg.norm(x - seg.subgoal) <= seg.epsilon:
                break
            x = x + dt * seg.policy.velocity(x[None])[0]
            path.append(x)
        paths.append(np.array(path))
        reached.append(bool(np.linalg.norm(x - seg.subgoal) <= seg.epsilon))
    return CascadeRollout(paths, reached)

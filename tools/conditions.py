"""Evaluation conditions: what the world does to the controller's feedback and to the arm.

deterministic  the controller receives the measured end-effector position as it is;
noisy          Gaussian noise, sigma = 1 cm per axis, on that position (nothing else);
perturbed      noisy + one shove during each of the first two segments, at a random step while
               the arm is moving: for <= 0.5 s the controller's commands are overridden by a
               Cartesian velocity that drives the end effector ~10 cm in a random direction
               (kept inside the workspace box), then control returns.
Every draw comes from the episode's own generator, so an episode is reproducible from its seed.
"""

from dataclasses import dataclass

import numpy as np

NOISE_SIGMA = 0.01
SHOVE_DISTANCE = 0.10
SHOVE_SECONDS = 0.5
SHOVE_SEGMENTS = (0, 1)
SHOVE_WINDOW = (3, 40)        # control steps into the segment, drawn uniformly
WORKSPACE_LOW = np.array([0.25, -0.40, 0.08])
WORKSPACE_HIGH = np.array([0.75, 0.40, 0.60])


@dataclass(frozen=True)
class Condition:
    name: str
    noise: float
    shoves: bool


CONDITIONS = {
    "deterministic": Condition("deterministic", 0.0, False),
    "noisy": Condition("noisy", NOISE_SIGMA, False),
    "perturbed": Condition("perturbed", NOISE_SIGMA, True),
}


class Disturbance:
    """The noise and shoves of one episode."""

    def __init__(self, condition: Condition, rng: np.random.Generator, rate_hz: float):
        self.condition, self.rng = condition, rng
        self.shove_steps = int(round(SHOVE_SECONDS * rate_hz))
        self.speed = SHOVE_DISTANCE / SHOVE_SECONDS
        self.at = {k: int(rng.integers(*SHOVE_WINDOW)) for k in SHOVE_SEGMENTS} if condition.shoves else {}
        self.active: tuple[int, int, np.ndarray] | None = None   # (segment, steps left, velocity)
        self.done: set[int] = set()

    def measured(self, position: np.ndarray) -> np.ndarray:
        if self.condition.noise == 0.0:
            return position.copy()
        return position + self.rng.normal(0.0, self.condition.noise, 3)

    def shove(self, segment: int, step_in_segment: int, moving: bool, position: np.ndarray):
        """The overriding end-effector velocity for this step, or None."""
        if self.active is not None:
            seg, left, velocity = self.active
            self.active = (seg, left - 1, velocity) if left > 1 else None
            return velocity
        if segment in self.at and segment not in self.done and moving and step_in_segment >= self.at[segment]:
            self.done.add(segment)
            velocity = self.speed * self._direction(position)
            self.active = (segment, self.shove_steps - 1, velocity) if self.shove_steps > 1 else None
            return velocity
        return None

    def pending(self, segment: int) -> bool:
        """Whether a shove of `segment` is under way or still to come."""
        return (self.active is not None and self.active[0] == segment) or (segment in self.at
                                                                           and segment not in self.done)

    def _direction(self, position: np.ndarray) -> np.ndarray:
        d = self.rng.normal(size=3)
        d /= np.linalg.norm(d)
        target = position + SHOVE_DISTANCE * d
        outside = (target < WORKSPACE_LOW) | (target > WORKSPACE_HIGH)
        d[outside] *= -1.0
        return d

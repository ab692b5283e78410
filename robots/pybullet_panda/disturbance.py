"""What the simulated world does to the sensor and to the arm: position noise and shoves.

noise   Gaussian noise with standard deviation `noise` (m, per axis) on the measured
        end-effector position, fresh for every reading; joint encoders stay exact.
shoves  while the arm is commanded to move, at random times (the first after a random 1-3 s
        of commanded motion, each next one after another 2-5 s), at most `shoves` per
        activation: for 0.5 s the commands are overridden by a Cartesian velocity that drives
        the end effector ~10 cm in a random direction, turned back on every axis where it
        would leave the workspace box. The driver converts it to joint velocities with IK.

Like tools/conditions.py's perturbed condition, whose noise and shove directions are these same
functions (`noisy`, `shove_direction`), but scheduled in time rather than per segment: a driver
does not know the cascade's segments, and the service must not tell it. Draws come from
the generators passed in, so a seeded run is reproducible; noise and shoves draw from separate
generators, so how often the state is read does not move the shove schedule.
"""

import math
from dataclasses import dataclass

import numpy as np

from robots.driver import DriverConfigError

# m, world frame: where shoves turn back (and far-start draws stay); the tasks' reach with margin.
WORKSPACE_LOW = (0.25, -0.40, 0.08)
WORKSPACE_HIGH = (0.75, 0.40, 0.60)


def noisy(position: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """A measured end-effector position: Gaussian noise of `sigma` (m) per axis, none drawn at 0."""
    if sigma == 0.0:
        return position.copy()
    return position + rng.normal(0.0, sigma, 3)


def shove_direction(position: np.ndarray, distance: float, low, high, rng: np.random.Generator) -> np.ndarray:
    """A uniformly random unit direction, turned back on every axis where a shove of `distance`
    along it would carry the end effector out of the box low .. high."""
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    target = position + distance * d
    d[(target < low) | (target > high)] *= -1.0
    return d


MAX_NOISE = 1.0      # m: wider than the workspace, so anything above it is a typo


@dataclass(frozen=True)
class DisturbanceConfig:
    noise: float = 0.0                          # m, sigma per axis
    perturb: bool = False
    shoves: int = 2                             # at most, per activation
    first_after: tuple[float, float] = (1.0, 3.0)   # s of commanded motion before the first shove
    next_after: tuple[float, float] = (2.0, 5.0)    # s of commanded motion between shoves
    shove_seconds: float = 0.5
    shove_distance: float = 0.10                # m
    workspace_low: tuple[float, float, float] = WORKSPACE_LOW
    workspace_high: tuple[float, float, float] = WORKSPACE_HIGH

    def __post_init__(self):
        if not 0 <= self.noise <= MAX_NOISE:    # NaN fails too; 1e308 overflowed the readings to inf
            raise DriverConfigError(f"noise must be a sigma from 0 to {MAX_NOISE:g} m, got {self.noise}")
        if isinstance(self.shoves, bool) or not isinstance(self.shoves, int) or self.shoves < 0:
            raise DriverConfigError(f"shoves must be a whole number >= 0, got {self.shoves}")
        for name in ("first_after", "next_after"):
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi < math.inf:
                raise DriverConfigError(f"{name} must be an interval 0 <= low <= high s, finite, got {(lo, hi)}")
        if not (self.shove_seconds > 0 and self.shove_distance > 0):
            raise DriverConfigError("shove_seconds and shove_distance must be > 0")
        if not all(lo < hi for lo, hi in zip(self.workspace_low, self.workspace_high)):
            raise DriverConfigError(f"workspace box {self.workspace_low} .. {self.workspace_high} is empty")


class Disturbance:
    """The noise and the shove schedule of one driver; `restart()` on every activation."""

    def __init__(self, config: DisturbanceConfig, noise_rng: np.random.Generator,
                 shove_rng: np.random.Generator):
        self.config = config
        self.noise_rng, self.shove_rng = noise_rng, shove_rng
        self.low, self.high = np.array(config.workspace_low), np.array(config.workspace_high)
        self.restart()

    def restart(self) -> None:
        self.left = self.config.shoves if self.config.perturb else 0
        self.moving_for = 0.0                       # s of commanded motion since the last shove
        self.due = self._draw(self.config.first_after) if self.left else math.inf
        self.velocity: np.ndarray | None = None     # of the shove under way
        self.remaining = 0.0                        # s of it left

    def measured(self, position: np.ndarray) -> np.ndarray:
        return noisy(position, self.config.noise, self.noise_rng)

    def shove(self, dt: float, moving: bool, position: np.ndarray) -> np.ndarray | None:
        """The end-effector velocity (m/s) overriding the commands for the next `dt`, or None.

        A shove under way runs its full duration whatever the commands do: it is the world
        pushing the arm, not the controller."""
        if self.velocity is None and self.left and moving:
            self.moving_for += dt
            if self.moving_for >= self.due - 1e-9:
                direction = shove_direction(position, self.config.shove_distance, self.low, self.high, self.shove_rng)
                self.velocity = direction * (self.config.shove_distance / self.config.shove_seconds)
                self.remaining = self.config.shove_seconds
                self.left -= 1
                self.moving_for = 0.0
                self.due = self._draw(self.config.next_after)
        if self.velocity is None:
            return None
        velocity = self.velocity
        self.remaining -= dt
        if self.remaining <= 1e-9:
            self.velocity = None
        return velocity

    def _draw(self, interval: tuple[float, float]) -> float:
        return float(self.shove_rng.uniform(*interval))

"""Evaluation conditions: what the world does to the controller's feedback and to the arm.

deterministic  the controller receives the measured end-effector position as it is;
noisy          Gaussian noise, sigma = 1 cm per axis, on that position (nothing else);
perturbed      noisy + one shove during each of the first two segments, at a random step while
               the arm is moving: for 0.5 s the controller's commands are overridden by a
               Cartesian velocity that drives the end effector ~10 cm in a random direction
               (turned back on every axis where it would leave the workspace box), then control
               returns;
strong-push    perturbed with shoves of ~20 cm (0.4 m/s for 0.5 s): beyond the 12 cm tube of
               off-demo training points, where only the flow's own stability brings the arm back;
far-start      the episode starts with the end effector drawn uniformly in a 20 cm box (±10 cm
               per axis) around the demo's start, cut to the workspace box, the hand oriented as
               at the demo's start; no noise, no shoves. The demo starts 0.485 m high, so the
               box's floor (0.385 m) is well above every object. Only the first segment's start
               moves: a subgoal after a reset starts from the demo's state there, as always.
The noise and a shove's direction are the sim driver's own (robots/pybullet_panda/disturbance.py
`noisy`, `shove_direction`); only the schedule differs: per segment here, in time there.
A Condition holds only what varies (noise, shove distance, start box); the code reads those, never
the names. Every draw comes from the episode's own generator, so an episode is reproducible from
its seed.
"""

from dataclasses import dataclass

import numpy as np

from robots.pybullet_panda import disturbance as sim_disturbance
from skills.errors import SkillError

_SIM = sim_disturbance.DisturbanceConfig()   # the simulator's shoves: the evaluation shoves alike
NOISE_SIGMA = 0.01
SHOVE_DISTANCE = _SIM.shove_distance   # perturbed (0.10 m)
STRONG_SHOVE_DISTANCE = 0.20  # strong-push
SHOVE_SECONDS = _SIM.shove_seconds
SHOVE_SEGMENTS = (0, 1)
SHOVE_WINDOW = (3, 40)        # control steps into the segment, drawn uniformly
START_BOX = 0.10              # far-start: half-width of the box around the demo's start, m
START_TOLERANCE = 0.005       # m: a drawn start the IK reaches no closer than this is drawn again
START_TRIES = 20              # draws before giving up on an episode's start
START_IK_ROUNDS = 4           # IK solves from the last one's posture, per draw
WORKSPACE_LOW = np.array(sim_disturbance.WORKSPACE_LOW)    # the sim driver's box, for shoves and starts
WORKSPACE_HIGH = np.array(sim_disturbance.WORKSPACE_HIGH)


@dataclass(frozen=True)
class Condition:
    name: str
    noise: float              # m, sigma per axis of the measured end-effector position
    shove: float = 0.0        # m a shove drives the end effector (0: no shoves)
    start_box: float = 0.0    # m, half-width of the box the episode's start is drawn in (0: the demo's)

    @property
    def random(self) -> bool:
        """Whether an episode draws anything; if not, every episode replays the first bit for bit."""
        return self.noise > 0 or self.shove > 0 or self.start_box > 0


CONDITIONS = {c.name: c for c in (
    Condition("deterministic", 0.0),
    Condition("noisy", NOISE_SIGMA),
    Condition("perturbed", NOISE_SIGMA, shove=SHOVE_DISTANCE),
    Condition("strong-push", NOISE_SIGMA, shove=STRONG_SHOVE_DISTANCE),
    Condition("far-start", 0.0, start_box=START_BOX),
)}


class StartUnreachable(SkillError):
    """No drawn start of a far-start episode could be reached by the arm within tolerance: the
    evaluation cannot run the episode it drew (exit 1, not an episode scored as failed)."""

    code = "Internal"


def place_start(world, condition: Condition, rng: np.random.Generator) -> np.ndarray | None:
    """Move the arm of `world` (just restored to the demo's start) to the condition's drawn start
    and return that target, or None when the condition starts where the demo does.

    The target is uniform in the box of half-width `start_box` around the demo's start, cut to
    the workspace box; PyBullet's IK (the expert's, null space pulled to the rest posture)
    finds joints for it with the demo's hand orientation and the joints are reset there. A
    target the arm reaches no closer than START_TOLERANCE is drawn again from the same
    generator, so the episode stays reproducible."""
    if condition.start_box == 0.0:
        return None
    from robots.pybullet_panda.expert import ik   # pybullet prints a banner on import: only here

    start = world.observe()
    centre, quat, q_demo = start["ee_pos"], start["ee_quat"], start["q"]
    low = np.maximum(centre - condition.start_box, WORKSPACE_LOW)
    high = np.minimum(centre + condition.start_box, WORKSPACE_HIGH)
    for _ in range(START_TRIES):
        target = rng.uniform(low, high)
        world.reset_arm(q_demo)       # every draw's IK starts from the demo's posture
        for _ in range(START_IK_ROUNDS):
            world.reset_arm(ik(world, target, quat))
            if np.linalg.norm(world.observe()["ee_pos"] - target) < START_TOLERANCE:
                return target
    world.reset_arm(q_demo)
    raise StartUnreachable(f"{condition.name}: none of {START_TRIES} starts drawn in {low} .. {high} m "
                           f"was reached within {START_TOLERANCE} m")


class EpisodeDisturbance:
    """The noise and shoves of one evaluation episode, a shove per segment in SHOVE_SEGMENTS (the
    simulated driver's own `Disturbance` schedules its shoves in time instead)."""

    def __init__(self, condition: Condition, rng: np.random.Generator, rate_hz: float):
        self.condition, self.rng = condition, rng
        self.shove_steps = int(round(SHOVE_SECONDS * rate_hz))
        self.speed = condition.shove / SHOVE_SECONDS
        self.at = {k: int(rng.integers(*SHOVE_WINDOW)) for k in SHOVE_SEGMENTS} if condition.shove > 0 else {}
        self.active: tuple[int, int, np.ndarray] | None = None   # (segment, steps left, velocity)
        self.done: set[int] = set()

    def measured(self, position: np.ndarray) -> np.ndarray:
        return sim_disturbance.noisy(position, self.condition.noise, self.rng)

    def shove(self, segment: int, step_in_segment: int, moving: bool, position: np.ndarray):
        """The overriding end-effector velocity for this step, or None."""
        if self.active is not None:
            seg, left, velocity = self.active
            self.active = (seg, left - 1, velocity) if left > 1 else None
            return velocity
        if segment in self.at and segment not in self.done and moving and step_in_segment >= self.at[segment]:
            self.done.add(segment)
            velocity = self.speed * sim_disturbance.shove_direction(position, self.condition.shove, WORKSPACE_LOW,
                                                                    WORKSPACE_HIGH, self.rng)
            self.active = (segment, self.shove_steps - 1, velocity) if self.shove_steps > 1 else None
            return velocity
        return None

    def pending(self, segment: int) -> bool:
        """Whether a shove of `segment` is under way or still to come."""
        return (self.active is not None and self.active[0] == segment) or (segment in self.at
                                                                           and segment not in self.done)

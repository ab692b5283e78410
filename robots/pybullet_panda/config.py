"""Simulation settings of the PyBullet Panda world."""

from dataclasses import dataclass, field

from robots.driver import DriverConfigError, config_number
from robots.pybullet_panda.disturbance import DisturbanceConfig
from robots.pybullet_panda.tasks import TASKS

MAX_TIME_STEP = 0.1         # s: Bullet's contacts are meaningless at coarser steps
MAX_GRAVITY = 1000.0        # m/s^2, any planet's and then some
MAX_SOLVER_ITERATIONS = 10_000


@dataclass(frozen=True)
class SimConfig:
    """Physics and control settings; the defaults are the ones the tasks are tuned for.

    Friction: a 0.1 kg cube lifts with default friction and a 2 kg one
    needs lateralFriction=1.5 on fingers and object; the task objects weigh 0.04-0.2 kg and use
    1.5 on both sides so a squeezed grasp holds through the carry's accelerations.
    """

    time_step: float = 1.0 / 240.0
    control_rate: float = 20.0
    gravity: float = -9.81
    finger_force: float = 30.0          # N per finger, POSITION_CONTROL limit: a physical squeeze
    finger_open: float = 0.04           # m per finger
    arm_forces: tuple = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)  # N m, the URDF's limits
    finger_friction: float = 1.5
    object_friction: float = 1.5
    spinning_friction: float = 0.1     # Bullet multiplies the two bodies' values
    table_friction: float = 1.0
    solver_iterations: int = 50         # 25 would cost 1/1.5 of the physics time with an object in the
                                        # hand and every expert demo (5 tasks x 12 seeds) still succeeds,
                                        # but the learned square cascades then lose the nut at the lift
                                        # (0 of 9 noisy episodes, 50: all); 10 broke square and wine demos
    gui: bool = False
    seed: int = 0

    def __post_init__(self):
        """Physics settings that Bullet would take and then misbehave on (a NaN gravity, a
        negative force) are refused here; the control rate is checked with the driver's config."""
        config_number("SimConfig.time_step", self.time_step, 0.0, MAX_TIME_STEP)
        config_number("SimConfig.gravity", self.gravity, -MAX_GRAVITY, MAX_GRAVITY, low_ok=True)
        for name in ("finger_force", "finger_open"):
            config_number(f"SimConfig.{name}", getattr(self, name))
        for force in self.arm_forces:
            config_number("SimConfig.arm_forces", force)
        for name in ("finger_friction", "object_friction", "spinning_friction", "table_friction"):
            config_number(f"SimConfig.{name}", getattr(self, name), low_ok=True)
        for name, value, most in (("solver_iterations", self.solver_iterations, MAX_SOLVER_ITERATIONS),
                                  ("seed", self.seed, MAX_SEED)):
            if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= most:
                raise DriverConfigError(f"SimConfig.{name} must be a whole number from 0 to {most}, got {value!r}")
        if not isinstance(self.gui, bool):
            raise DriverConfigError(f"SimConfig.gui must be True or False, got {self.gui!r}")

    @property
    def control_dt(self) -> float:
        return 1.0 / self.control_rate

    @property
    def substeps(self) -> int:
        n = round(self.control_dt / self.time_step)
        if n < 1 or abs(n * self.time_step - self.control_dt) > 1e-9:
            raise ValueError(f"control period {self.control_dt} s is not a whole number of "
                             f"{self.time_step} s physics steps")
        return n


MAX_SEED = 2**32 - 1        # a scene's seed is a 32-bit number: every generator takes it, and it names enough scenes


@dataclass(frozen=True)
class PandaDriverConfig:
    """The PyBullet Panda as a driver (`cascade sim`): which task's scene, how it steps, and what
    the world does to the sensor and the arm. `sim.control_rate` is the driver's rate."""

    task: str = "ketchup"
    seed: int = 0                       # object placement, noise and shoves
    stepping: str = "realtime"          # "realtime" (wall-clock rate) or "lockstep" (one period per command)
    sim: SimConfig = field(default_factory=SimConfig)
    disturbance: DisturbanceConfig = field(default_factory=DisturbanceConfig)

    def __post_init__(self):
        if self.task not in TASKS:
            raise DriverConfigError(f"task {self.task!r} is unknown; tasks: {', '.join(TASKS)}")
        if self.stepping not in ("realtime", "lockstep"):
            raise DriverConfigError(f"stepping must be 'realtime' or 'lockstep', got {self.stepping!r}")
        if not 0 <= self.seed <= MAX_SEED:      # the scene's; the physics' own is checked by SimConfig
            raise DriverConfigError(f"seed {self.seed}: use an integer from 0 to {MAX_SEED}")
        if not 1 <= self.sim.control_rate <= 1 / self.sim.time_step:
            raise DriverConfigError(f"rate {self.sim.control_rate} Hz: from 1 Hz up to the physics' "
                                    f"{1 / self.sim.time_step:g} Hz")
        try:
            self.sim.substeps
        except ValueError as e:
            raise DriverConfigError(f"rate {self.sim.control_rate} Hz: {e}; use a divisor of "
                                    f"{round(1 / self.sim.time_step)} Hz (e.g. 20, 40, 60, 120, 240)") from None

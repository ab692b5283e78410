"""Settings of the Franka driver (a Franka Research 3 through franky-control / libfranka)."""

import math
from dataclasses import dataclass

from robots.driver import DriverConfigError, config_number
from robots.franka.fr3 import COLLISION_MAX, FR3

REALTIME_CONFIGS = ("enforce", "ignore")
HAND_MAX_SPEED = 0.1        # m/s of width: the Franka Hand's 0.05 m/s per finger
HAND_MAX_FORCE = 140.0      # N, the Franka Hand's peak grasping force (70 N continuous)
MAX_TIMEOUT_S = 60.0        # the longest stop or connect timeout
MAX_STATE_TIMEOUT_S = 5.0   # the longest time without a new robot state before the connection counts as lost
READY_POSE = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)   # Franka's "ready" posture


def _thresholds(name: str, value, n: int) -> tuple[float, ...]:
    """One threshold for every axis, or one per axis; each finite, > 0 and at most COLLISION_MAX."""
    values = (value,) * n if isinstance(value, (int, float)) else tuple(value) if isinstance(value, (tuple, list)) \
        else ()
    if len(values) != n:
        raise DriverConfigError(f"FrankaConfig.{name} must be one finite value > 0 or {n} of them, got {value!r}")
    return tuple(config_number(f"FrankaConfig.{name}", v, high=COLLISION_MAX) for v in values)


@dataclass(frozen=True)
class FrankaConfig:
    """How the driver talks to the arm and how hard it lets the arm move.

    `relative_dynamics_factor` scales franky's velocity, acceleration and jerk limits, and the
    driver describes the scaled limits (v_max, a_max, j_max on driver/info), so the service plans
    and the command path slews within what the arm will really do. Every command is a franky
    `JointVelocityMotion` held for `command_hold_s` after its velocity is reached, then ramped
    to zero by franky: a driver process that dies lets the arm stop by itself within that time.
    The collision thresholds go to libfranka's `setCollisionBehavior`: a torque or force beyond
    them stops the arm (a reflex) and the driver faults.
    """

    host: str                                   # the robot's FCI address (or a franky-sim loopback host)
    rate_hz: float = 50.0
    relative_dynamics_factor: float = 0.2       # (0, 1]: start low on a real arm, see docs/hardware.md
    collision_torque_nm: float | tuple[float, ...] = 20.0   # one value or one per joint
    collision_force_n: float | tuple[float, ...] = 30.0     # one value or 6 (x y z, rx ry rz)
    command_hold_s: float = 0.1                 # each command's hold; at least 2 periods, at most 1 s
    stop_timeout_s: float = 2.0                 # deactivate waits at most this long for rest
    state_timeout_s: float = 0.5                # no new robot time for this long: the connection is lost
    connect_timeout_s: float = 10.0             # connecting (at start, on recover) waits at most this long
    gripper: bool = True                        # False: no Franka Hand (width reads 0, commands ignored)
    gripper_speed: float = 0.05                 # m/s of width
    gripper_force: float = 20.0                 # N, grasping force
    realtime_config: str = "enforce"            # "enforce" (a real arm: real-time kernel) or "ignore" (franky-sim)
    q_rest: tuple[float, ...] = READY_POSE      # the posture the IK's null space pulls toward

    def __post_init__(self):
        if not isinstance(self.host, str) or not self.host.strip():
            raise DriverConfigError("FrankaConfig.host is required: the robot's FCI address, e.g. 172.16.0.2")
        for name in ("rate_hz", "command_hold_s", "gripper_speed", "gripper_force"):
            config_number(f"FrankaConfig.{name}", getattr(self, name))
        for name in ("stop_timeout_s", "connect_timeout_s"):     # a minute would be a typo
            config_number(f"FrankaConfig.{name}", getattr(self, name), high=MAX_TIMEOUT_S)
        # a frozen link reported a minute late is no report: libfranka stops the arm in ms, the service waits on this
        config_number("FrankaConfig.state_timeout_s", self.state_timeout_s, high=MAX_STATE_TIMEOUT_S)
        if self.rate_hz > 1000.0:
            raise DriverConfigError(f"FrankaConfig.rate_hz {self.rate_hz} is above libfranka's 1 kHz; use 1000 or less")
        config_number("FrankaConfig.relative_dynamics_factor", self.relative_dynamics_factor, 0.0, 1.0)
        period = 1.0 / self.rate_hz
        if not 2 * period - 1e-9 <= self.command_hold_s <= 1.0:
            raise DriverConfigError(f"FrankaConfig.command_hold_s {self.command_hold_s} s must cover two control "
                                    f"periods ({2 * period:.3g} s: one late write must not end the motion) and "
                                    f"be at most 1 s (how long a dead driver's last command keeps the arm moving)")
        if not self.state_timeout_s >= 2 * period:
            raise DriverConfigError(f"FrankaConfig.state_timeout_s {self.state_timeout_s} s must be at least two "
                                    f"control periods ({2 * period:.3g} s)")
        object.__setattr__(self, "collision_torque_nm", _thresholds("collision_torque_nm", self.collision_torque_nm, len(FR3.q_min)))
        object.__setattr__(self, "collision_force_n", _thresholds("collision_force_n", self.collision_force_n, 6))
        if self.gripper_speed > HAND_MAX_SPEED:
            raise DriverConfigError(f"FrankaConfig.gripper_speed {self.gripper_speed} m/s is above the Franka Hand's "
                                    f"{HAND_MAX_SPEED} m/s")
        if self.gripper_force > HAND_MAX_FORCE:
            raise DriverConfigError(f"FrankaConfig.gripper_force {self.gripper_force} N is above the Franka Hand's "
                                    f"{HAND_MAX_FORCE} N")
        if self.realtime_config not in REALTIME_CONFIGS:
            raise DriverConfigError(f"FrankaConfig.realtime_config must be one of {REALTIME_CONFIGS}, "
                                    f"got {self.realtime_config!r}")
        if not isinstance(self.gripper, bool):
            raise DriverConfigError(f"FrankaConfig.gripper must be True or False, got {self.gripper!r}")
        if not isinstance(self.q_rest, (tuple, list)):     # its length is the arm's, checked once it is known
            raise DriverConfigError(f"FrankaConfig.q_rest must be joint positions, got {self.q_rest!r}")
        object.__setattr__(self, "q_rest", tuple(config_number("FrankaConfig.q_rest", v, -math.inf, low_ok=True)
                                                 for v in self.q_rest))

    @property
    def period(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def command_hold_ms(self) -> int:
        """The hold as franky's Duration takes it (whole milliseconds)."""
        return max(1, round(self.command_hold_s * 1000))

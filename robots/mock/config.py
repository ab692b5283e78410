"""Settings of the kinematic mock driver."""

from dataclasses import dataclass, field

from robots.driver import DriverConfigError, config_number
from robots.panda.config import PandaConfig


@dataclass(frozen=True)
class MockConfig:
    """A Panda-shaped kinematic arm; `q0` None starts at the arm's rest posture."""

    arm: PandaConfig = field(default_factory=PandaConfig)
    rate_hz: float = 100.0
    stepping: str = "realtime"          # "realtime" or "lockstep"; a mock is never hardware
    q0: tuple[float, ...] | None = None
    gripper_open: float = 0.08          # m between the fingers, the Panda hand's stroke
    gripper_speed: float = 0.1          # m/s of width; the real hand takes ~0.5-1 s to close

    def __post_init__(self):
        if self.stepping not in ("realtime", "lockstep"):
            raise DriverConfigError(f"MockConfig.stepping must be 'realtime' or 'lockstep', got {self.stepping!r}")
        config_number("MockConfig.rate_hz (Hz)", self.rate_hz, 1.0, 10_000.0, low_ok=True)
        for name in ("gripper_open", "gripper_speed"):
            config_number(f"MockConfig.{name}", getattr(self, name))
        if self.q0 is not None:
            if len(self.q0) != len(self.arm.joint_names):
                raise DriverConfigError(f"MockConfig.q0 needs {len(self.arm.joint_names)} values, got {len(self.q0)}")
            for i, (lo, q, hi) in enumerate(zip(self.arm.q_min, self.q0, self.arm.q_max)):
                if not lo <= q <= hi:
                    raise DriverConfigError(f"MockConfig.q0[{i}] = {q} is outside the joint's limits [{lo}, {hi}]")

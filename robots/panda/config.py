"""Franka Emika Panda as shipped with pybullet_data (`franka_panda/panda.urdf`)."""

import functools
import os
from dataclasses import dataclass, field

import pybullet_data


def default_urdf_path() -> str:
    return os.path.join(pybullet_data.getDataPath(), "franka_panda", "panda.urdf")


@functools.lru_cache(maxsize=4)
def read_urdf(path: str) -> str:
    with open(path, encoding="utf-8") as f:
        return f.read()


@dataclass(frozen=True)
class PandaConfig:
    """The arm's model file and its limits; joint order is PyBullet's movable joints 0-6.

    Position limits are the URDF's `<limit>` (not the tighter `soft_lower/upper_limit` of its
    safety controller); velocity limits are Franka's datasheet values, equal to the URDF's;
    acceleration and jerk limits are the datasheet's (libfranka aborts a motion beyond them).
    """

    urdf_path: str = field(default_factory=default_urdf_path)
    ee_frame: str = "panda_grasptarget"
    joint_names: tuple[str, ...] = tuple(f"panda_joint{i}" for i in range(1, 8))
    finger_joint_names: tuple[str, ...] = ("panda_finger_joint1", "panda_finger_joint2")
    q_min: tuple[float, ...] = (-2.9671, -1.8326, -2.9671, -3.1416, -2.9671, -0.0873, -2.9671)
    q_max: tuple[float, ...] = (2.9671, 1.8326, 2.9671, 0.0, 2.9671, 3.8223, 2.9671)
    v_max: tuple[float, ...] = (2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61)
    a_max: tuple[float, ...] = (15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0)             # rad/s^2
    j_max: tuple[float, ...] = (7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0)  # rad/s^3
    q_rest: tuple[float, ...] = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)
    finger_min: float = 0.0
    finger_max: float = 0.04

    def urdf_text(self) -> str:
        """The URDF itself, as a driver serves it on `driver/info`."""
        return read_urdf(self.urdf_path)

    def __post_init__(self):
        n = len(self.joint_names)
        for name in ("q_min", "q_max", "v_max", "a_max", "j_max", "q_rest"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"PandaConfig.{name} needs {n} values, got {len(getattr(self, name))}")
        for i, (lo, hi, v, r) in enumerate(zip(self.q_min, self.q_max, self.v_max, self.q_rest)):
            if not lo < hi:
                raise ValueError(f"PandaConfig: joint {i} has q_min {lo} >= q_max {hi}")
            if not (v > 0 and self.a_max[i] > 0 and self.j_max[i] > 0):
                raise ValueError(f"PandaConfig: joint {i} needs v_max, a_max and j_max > 0")
            if not lo <= r <= hi:
                raise ValueError(f"PandaConfig.q_rest[{i}] = {r} is outside [{lo}, {hi}]")
        if not 0 <= self.finger_min < self.finger_max:
            raise ValueError(f"PandaConfig: finger limits [{self.finger_min}, {self.finger_max}] are not increasing")

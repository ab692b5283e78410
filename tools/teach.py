"""The scripted teacher of `cascade record --from-robot R --script teach.yaml`.

On a real arm a person guides it while the recording runs; in simulation nobody does, so this
moves the end effector through Cartesian waypoints with gripper actions, as a person would:

    speed: 0.1          # m/s along each straight move (default 0.1)
    tolerance: 0.005    # m: a waypoint is reached within this distance (default 0.005)
    timeout_s: 20       # s of robot time a move may take before the teaching fails (default 20)
    waypoints:
      - {position: [0.45, -0.10, 0.25]}
      - {position: [0.45, -0.10, 0.15], gripper: close, hold_s: 0.5}
      - {position: [0.50, 0.10, 0.18], gripper: open, orientation: [1, 0, 0, 0]}

A waypoint's gripper action (open | close) is commanded on arrival; the arm then holds there
`hold_s` seconds of robot time (default 0.5 with an action, 0 without), still servoing to the
waypoint. `orientation` (xyzw) is what the end effector turns to on the way there (default: the
orientation it had when the script started).

`Teacher.step(t, q, position, orientation)` is pure as the executor's step is: robot time comes
in, no clock, no I/O. The Cartesian twist (straight toward the waypoint at most `speed`, slowing
within GAIN's reach; the rotation at the IK's orientation gain, at most MAX_ANGULAR_SPEED)
becomes joint velocities through the project's IK on the arm model of the driver's description,
so any arm the driver describes is taught the same way.
"""

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import msgspec
import numpy as np

from robots.errors import KinematicsError
from robots.ik import IKConfig, solve
from robots.kinematics import ArmModel
from robots.orientation import angular_velocity_toward
from service.limits import Box, cap
from skills.config import read_mapping, struct_settings
from skills.errors import ConfigError, SkillError

GAIN = 4.0                  # 1/s: the approach slows once the waypoint is nearer than speed / GAIN
MAX_SPEED = 0.5             # m/s: the most a script may ask for
MAX_ANGULAR_SPEED = 1.0     # rad/s
OPEN, CLOSE = -1.0, 1.0
ACTIONS = {"open": OPEN, "close": CLOSE}
Vector3 = tuple[float, float, float]


class TeachFailed(SkillError):
    """The scripted teacher could not move the arm where its script says."""

    code = "TeachFailed"


class Waypoint(msgspec.Struct, forbid_unknown_fields=True):
    position: Vector3
    gripper: Literal["open", "close"] | None = None
    hold_s: float | None = None
    orientation: tuple[float, float, float, float] | None = None

    @property
    def hold(self) -> float:
        return self.hold_s if self.hold_s is not None else (0.5 if self.gripper else 0.0)


class TeachScript(msgspec.Struct, forbid_unknown_fields=True):
    waypoints: list[Waypoint]
    speed: float = 0.1
    tolerance: float = 0.005
    timeout_s: float = 20.0


def load_script(path) -> TeachScript:
    """The script of a teach.yaml; ConfigError naming the file and the key."""
    path = Path(path)
    values = read_mapping(path, what="teaching script", expected="a mapping with a `waypoints` list")
    return check_script(struct_settings(TeachScript, values, str(path)), str(path))


def check_script(script: TeachScript, where: str) -> TeachScript:
    if not script.waypoints:
        raise ConfigError(f"{where}: waypoints: the list is empty; give at least one")
    for name, low, high in (("speed", 0.0, MAX_SPEED), ("tolerance", 0.0, 0.1), ("timeout_s", 0.0, 3600.0)):
        value = getattr(script, name)
        if not (math.isfinite(value) and low < value <= high):
            raise ConfigError(f"{where}: {name} must be in ({low:g}, {high:g}], got {value}")
    box = Box()    # the service's workspace: its box holds what the teacher commands too, driving the arm directly
    for k, wp in enumerate(script.waypoints):
        if not all(math.isfinite(v) for v in wp.position):
            raise ConfigError(f"{where}: waypoints[{k}].position must be finite, got {list(wp.position)}")
        if not all(lo <= v <= hi for v, lo, hi in zip(wp.position, box.low, box.high)):
            raise ConfigError(f"{where}: waypoints[{k}].position {list(wp.position)} is outside the workspace "
                              f"{list(box.low)} .. {list(box.high)} m")
        if not (math.isfinite(wp.hold) and 0.0 <= wp.hold <= 60.0):
            raise ConfigError(f"{where}: waypoints[{k}].hold_s must be in [0, 60] s, got {wp.hold_s}")
        if wp.orientation is not None:
            norm = math.hypot(*wp.orientation)
            if not (math.isfinite(norm) and abs(norm - 1.0) <= 1e-2):
                raise ConfigError(f"{where}: waypoints[{k}].orientation must be a unit quaternion (x, y, z, w), "
                                  f"got {list(wp.orientation)} (norm {norm:.4g})")
    return script


@dataclass(frozen=True)
class TeachStep:
    qdot: np.ndarray            # joint velocities for this period, within the arm's limits
    gripper: float | None       # the gripper command in force (None until the first action)
    waypoint: int               # the waypoint being moved to or held at
    phase: str                  # "move" | "hold" | "done"

    @property
    def done(self) -> bool:
        return self.phase == "done"


class Teacher:
    """Moves the arm through a script's waypoints, one control period at a time."""

    def __init__(self, script: TeachScript, model: ArmModel, period_s: float):
        self.script, self.model = script, model
        self.ik = IKConfig(dt=period_s)
        self.index, self.phase = 0, "move"
        self.since: float | None = None          # robot time the move or the hold began
        self.gripper: float | None = None
        self.hold_orientation: np.ndarray | None = None

    def step(self, t: float, q, position, orientation) -> TeachStep:
        """The command for the state measured at robot time `t`; TeachFailed when a move times out."""
        x = np.asarray(position, dtype=float)
        if self.hold_orientation is None:
            self.hold_orientation = np.asarray(orientation, dtype=float)
        if self.since is None:
            self.since = t
        if self.phase == "done":
            return self._command(q, x, orientation, None)
        wp = self.script.waypoints[self.index]
        target = np.asarray(wp.position, dtype=float)
        distance = float(np.linalg.norm(target - x))
        if self.phase == "move":
            if distance <= self.script.tolerance:
                self.phase, self.since = "hold", t
                if wp.gripper is not None:
                    self.gripper = ACTIONS[wp.gripper]
            elif t - self.since > self.script.timeout_s:
                raise TeachFailed(f"waypoint {self.index} {_point(target)} not reached within "
                                  f"{self.script.timeout_s:g} s of robot time: the end effector is "
                                  f"{100 * distance:.1f} cm away at {_point(x)} (out of reach, blocked, or "
                                  "the driver does not take the commands?)")
        if self.phase == "hold" and t - self.since >= wp.hold - 1e-9:
            if self.index + 1 == len(self.script.waypoints):
                self.phase = "done"
                return self._command(q, x, orientation, None)
            self.index, self.phase, self.since = self.index + 1, "move", t
            wp = self.script.waypoints[self.index]
            target = np.asarray(wp.position, dtype=float)
        if wp.orientation is not None:
            self.hold_orientation = np.asarray(wp.orientation, dtype=float)
        return self._command(q, x, orientation, target)

    def _command(self, q, x: np.ndarray, orientation, target: np.ndarray | None) -> TeachStep:
        if target is None:
            return TeachStep(np.zeros(self.model.nq), self.gripper, self.index, "done")
        vx, vy, vz, _ = cap(*(GAIN * (target - x)).tolist(), self.script.speed)
        try:
            w = angular_velocity_toward(orientation, self.hold_orientation, self.ik.orientation_gain)
            wx, wy, wz, _ = cap(*w.tolist(), MAX_ANGULAR_SPEED)
            qdot = solve(self.model, q, (vx, vy, vz), (wx, wy, wz), self.ik).qdot
        except KinematicsError as e:
            raise TeachFailed(f"waypoint {self.index}: no joint velocities for the state: {e}") from None
        return TeachStep(qdot, self.gripper, self.index, self.phase)


def _point(x) -> str:
    return "(" + ", ".join(f"{v:.3f}" for v in x) + ")"

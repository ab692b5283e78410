"""The driver interface every robot driver implements (lerobot / ros2_control style).

A driver owns one arm and its gripper and knows nothing of Zenoh; `robots.node.DriverNode` runs
any driver over the wire protocol. Lifecycle as in ros2_control:

    unconfigured --configure--> inactive --activate--> active --deactivate--> inactive
                                inactive --recover--> inactive   (clears a hardware fault)

A hardware fault (`HardwareFault` from `_read` or `_send`: a reflex, a lost connection) takes
an active driver to inactive at once, with the reason in `fault`; `activate` is refused until
an operator's `recover` (the `_on_recover` hook: a Franka's automatic error recovery) clears it.

A transition from the wrong mode returns `Result(ok=False, ...)` and changes nothing. `write`
is honest about what it sent: every velocity goes through `robots.motion_limits.limit` (within
`v_max`, and slewed from the last one sent within `a_max` and `j_max` over the period), whoever
commanded it, and a malformed command brakes toward zero the same way. A transition out of
active sends zero at once: after a deactivation nothing may drive the arm, and the sim and the
mock stop dead. A hardware driver must not take that step: its `_on_deactivate` brings the arm
to rest within its limits first (a Franka's own stop motion), so the zero that follows is none.
Simulated drivers move only in `advance(seconds)`; hardware drivers (`stepping == "hardware"`)
advance by themselves and ignore it.

`Driver` implements the lifecycle and the checks of `write` once; a concrete driver fills in
the `_on_*` hooks, `_read`, `_send` and `_advance`.
"""

import abc
import functools
import hashlib
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from robots.errors import check_number
from robots.motion_limits import V_MAX, Limited, Motion, MotionLimits, limit

Stepping = Literal["realtime", "lockstep", "hardware"]
STEPPINGS = ("realtime", "lockstep", "hardware")
UNCONFIGURED, INACTIVE, ACTIVE = "unconfigured", "inactive", "active"
# transition -> (the mode it starts from, the mode it ends in)
TRANSITIONS = {"configure": (UNCONFIGURED, INACTIVE), "activate": (INACTIVE, ACTIVE),
               "deactivate": (ACTIVE, INACTIVE), "recover": (INACTIVE, INACTIVE)}
OPEN, CLOSE = -1.0, 1.0          # gripper commands, as in messages.GripperCommand


class DriverError(RuntimeError):
    """The driver cannot do what was asked in its current mode (e.g. `read` before `configure`)."""

    code = "InvalidState"


class DriverConfigError(ValueError):
    """A driver setting is out of range; the message names the setting and what would fix it."""

    code = "InvalidArgument"


def config_number(name: str, value, low: float = 0.0, high: float = math.inf, *, low_ok: bool = False) -> float:
    """`value` as a float if it is a real number (not a bool) in (low, high], or [low, high] with
    `low_ok`; else DriverConfigError naming the setting."""
    return check_number(value, name, DriverConfigError, low, high, low_ok=low_ok)


def urdf_sha256(urdf: str) -> str:
    return hashlib.sha256(urdf.encode()).hexdigest()


class HardwareFault(DriverError):
    """The arm itself failed or refused (a reflex, a control exception, a lost connection). The
    driver goes inactive with the reason in `fault` and stays so until an operator asks for
    `recover`: nothing re-activates an arm that stopped itself without a person looking."""

    code = "HardwareFault"


@dataclass(frozen=True)
class Description:
    """What a driver is: published as `driver/info`. The service builds its kinematic model from
    `urdf` (the text, not a path: a path means nothing on another host) and `ee_frame`, the URDF
    frame whose pose `Reading.ee_position` / `ee_orientation_xyzw` report."""

    driver: str                     # e.g. "mock", "pybullet-panda", "franka"
    joint_names: tuple[str, ...]    # the arm's joints, in the URDF's order (fingers excluded)
    q_min: tuple[float, ...]
    q_max: tuple[float, ...]
    v_max: tuple[float, ...]
    rate_hz: float
    stepping: Stepping
    urdf: str                       # URDF XML
    ee_frame: str
    position_sigma: float = 0.0     # m, the end-effector position sensor's noise (the estimator uses it)
    a_max: tuple[float, ...] = ()   # rad/s^2 per joint; () = none known (the command path then limits none)
    j_max: tuple[float, ...] = ()   # rad/s^3 per joint; () = none known
    q_rest: tuple[float, ...] = ()  # the posture the IK's null space pulls toward; () = mid-range
    # The gripper's width tells a grasp that holds something from one on nothing: False where the
    # hand closes on no objects (the mock) or there is none (width reads 0), so no grasp is judged.
    grasp_sensing: bool = True

    def __post_init__(self):
        n = len(self.joint_names)
        if not n or any(len(getattr(self, f)) != n for f in ("q_min", "q_max", "v_max")):
            raise DriverConfigError(f"{self.driver}: q_min, q_max and v_max need one value per joint ({n})")
        # The limits every write is held to: a NaN, infinite or non-positive one would hold nothing.
        if not all(math.isfinite(v) and v > 0 for v in self.v_max):
            raise DriverConfigError(f"{self.driver}: v_max needs one finite value > 0 per joint, got {self.v_max}")
        if not all(math.isfinite(lo) and math.isfinite(hi) and lo < hi for lo, hi in zip(self.q_min, self.q_max)):
            raise DriverConfigError(f"{self.driver}: q_min < q_max, both finite, for every joint; got "
                                    f"{self.q_min} .. {self.q_max}")
        if not (math.isfinite(self.position_sigma) and self.position_sigma >= 0):
            raise DriverConfigError(f"{self.driver}: position_sigma must be a finite sigma >= 0 m, "
                                    f"got {self.position_sigma}")
        for name in ("a_max", "j_max"):
            values = getattr(self, name)
            if values and (len(values) != n or not all(math.isfinite(v) and v > 0 for v in values)):
                raise DriverConfigError(f"{self.driver}: {name} needs one finite value > 0 per joint ({n}), "
                                        f"or none")
        if self.q_rest and len(self.q_rest) != n:
            raise DriverConfigError(f"{self.driver}: q_rest needs one value per joint ({n}), or none")
        if not self.urdf.lstrip().startswith("<"):
            raise DriverConfigError(f"{self.driver}: urdf must be the URDF's XML text, got {self.urdf[:60]!r}")
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise DriverConfigError(f"{self.driver}: rate_hz must be finite and > 0, got {self.rate_hz}")
        if self.stepping not in STEPPINGS:
            raise DriverConfigError(f"{self.driver}: stepping {self.stepping!r} is not one of {STEPPINGS}")

    @property
    def period(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @functools.cached_property
    def urdf_sha256(self) -> str:
        return urdf_sha256(self.urdf)


@dataclass(frozen=True)
class Result:
    """The outcome of a lifecycle transition: ros2_control's OK / ERROR with a reason."""

    ok: bool
    mode: str                       # the mode after the call
    message: str = ""


@dataclass(frozen=True)
class Reading:
    """One measurement. `ee_position` is what the sensor says (noisy when configured)."""

    t: float                        # robot time, s (simulation time in simulation)
    q: np.ndarray
    qd: np.ndarray
    ee_position: np.ndarray         # (3,) world frame
    ee_orientation_xyzw: np.ndarray  # (4,)
    gripper_width: float            # m between the fingers


@dataclass(frozen=True)
class Written:
    """What `write` actually sent to the arm and gripper."""

    ok: bool
    qdot_sent: np.ndarray
    gripper_sent: float
    message: str = ""
    limited: tuple[str, ...] = ()   # the limits that changed the command ("v_max", "a_max", "j_max")


@dataclass(frozen=True)
class TaskOutcome:
    """A simulated driver's ground truth on its task, for scoring only."""

    task: str
    success: bool
    detail: str = ""


class Driver(abc.ABC):
    """Lifecycle and command checks shared by every driver; subclasses fill in the hooks."""

    scores_task = False     # True: `task_outcome()` judges a simulated task (the node offers sim/task)

    def __init__(self, description: Description):
        self.description = description
        self.mode = UNCONFIGURED
        self._limits = MotionLimits.of(description.v_max, description.a_max, description.j_max, description.period)
        self._zero = np.zeros(description.n_joints)
        self._motion = Motion.rest(description.n_joints)   # what the limiter slews from
        self._gripper = OPEN         # the latched gripper command
        self.fault = ""              # a hardware fault's reason, until `recover`

    # --- lifecycle ---------------------------------------------------------------------------
    def configure(self) -> Result:
        return self._transition("configure", self._on_configure)

    def activate(self) -> Result:
        return self._transition("activate", self._on_activate)

    def deactivate(self) -> Result:
        return self._transition("deactivate", self._on_deactivate)

    def recover(self) -> Result:
        result = self._transition("recover", self._on_recover)
        if result.ok:
            self.fault = ""
        return result

    def transition(self, name: str) -> Result:
        """`configure`, `activate` or `deactivate` by name (as `driver/mode` requests them)."""
        if name not in TRANSITIONS:
            return Result(False, self.mode, f"unknown transition {name!r}; use one of {', '.join(TRANSITIONS)}")
        return getattr(self, name)()

    def _transition(self, name: str, hook) -> Result:
        start, end = TRANSITIONS[name]
        if self.mode != start:
            return Result(False, self.mode, f"cannot {name} in mode {self.mode!r}: {name} needs mode {start!r}")
        if name == "activate" and self.fault:
            return Result(False, self.mode, f"cannot activate after a hardware fault ({self.fault}): "
                                            f"request recover first")
        try:
            hook()
        except Exception as e:   # a failed hook leaves the mode as it was, as in ros2_control
            return Result(False, self.mode, f"{name} failed: {type(e).__name__}: {e}")
        self.mode = end
        self.at_rest()
        if end != ACTIVE and name != "recover":
            self._send(self._zero, self._gripper)
        return Result(True, self.mode)

    def _faulted(self, fault: HardwareFault) -> None:
        """The arm stopped itself: inactive now, without the zero command a transition sends
        (the connection may be gone, and the arm's own reflex has already stopped it)."""
        self.fault = str(fault) or type(fault).__name__
        if self.mode == ACTIVE:
            self.mode = INACTIVE
        self.at_rest()

    def at_rest(self) -> None:
        """The arm stands still without a write having stopped it (a transition, a restored
        scene): the next write slews from zero, not from what was sent before."""
        self._motion = Motion.rest(self.description.n_joints)

    # --- I/O ---------------------------------------------------------------------------------
    def read(self) -> Reading:
        if self.mode == UNCONFIGURED:
            raise DriverError(f"{self.description.driver}: read() before configure()")
        try:
            return self._read()
        except HardwareFault as e:
            self._faulted(e)
            raise

    def write(self, qdot, gripper: float) -> Written:
        """Command joint velocities (rad/s) and the gripper (<= 0 open, > 0 close) until the next
        write, one write per period. What is sent is the command within the motion limits (over
        `v_max` it is scaled down as a whole, so the end effector keeps its direction); anything
        malformed brakes toward zero and keeps the gripper."""
        if self.mode != ACTIVE:   # the transition out of active already sent zero
            return Written(False, self._zero.copy(), self._gripper, f"driver is {self.mode}: command not applied")
        try:
            qdot = np.asarray(qdot, dtype=float).reshape(self.description.n_joints)
            gripper = float(gripper)
        except (TypeError, ValueError) as e:
            return self._brake(f"malformed command: {e}")
        if not (np.isfinite(qdot).all() and math.isfinite(gripper)):
            return self._brake("non-finite command")
        self._gripper = CLOSE if gripper > 0 else OPEN
        sent = self._send_limited(qdot)
        if self.fault and self.mode != ACTIVE:
            return Written(False, self._zero.copy(), self._gripper, f"hardware fault: {self.fault}")
        return Written(True, sent.motion.velocity.copy(), self._gripper,
                       "scaled into v_max" if V_MAX in sent.bound else "", sent.bound)

    def _brake(self, why: str) -> Written:
        sent = self._send_limited(self._zero)
        return Written(False, sent.motion.velocity.copy(), self._gripper, f"{why}: braking to zero velocity",
                       sent.bound)

    def _send_limited(self, target: np.ndarray) -> Limited:
        sent = limit(target, self._motion, self._limits)
        try:
            self._send(sent.motion.velocity, self._gripper)
        except HardwareFault as e:
            self._faulted(e)
            return Limited(Motion.rest(self.description.n_joints), sent.bound)
        self._motion = sent.motion
        return sent

    def advance(self, seconds: float) -> None:
        """Simulated drivers: move the world `seconds` ahead with the last command written."""
        if self.mode == UNCONFIGURED:
            raise DriverError(f"{self.description.driver}: advance() before configure()")
        if not (math.isfinite(seconds) and seconds > 0):
            raise DriverError(f"{self.description.driver}: advance() needs a finite duration > 0 s, got {seconds}")
        self._advance(seconds)

    def close(self) -> None:
        """Release the robot or the simulation; the default has nothing to release."""

    def task_outcome(self) -> TaskOutcome:
        """Drivers with `scores_task`: the task's success predicate on the current physics state."""
        raise DriverError(f"{self.description.driver} has no task to score")

    def restore_demo_state(self, k: int) -> float:
        """Drivers with `scores_task`: the scene as the task's scripted demo had it at state k;
        returns the gripper command that scene holds (OPEN or CLOSE), for the node to latch."""
        raise DriverError(f"{self.description.driver} has no scene to reset")

    # --- hooks -------------------------------------------------------------------------------
    def _on_configure(self) -> None:
        """Load models, connect, build the scene."""

    def _on_activate(self) -> None:
        """Prepare to accept commands."""

    def _on_deactivate(self) -> None:
        """Stop accepting commands (the base class then sends zero velocity)."""

    def _on_recover(self) -> None:
        """Clear the hardware's error state after a fault (an operator asked for it)."""

    @abc.abstractmethod
    def _read(self) -> Reading:
        ...

    @abc.abstractmethod
    def _advance(self, seconds: float) -> None:
        """Simulate `seconds`; a hardware driver, which moves by itself, does nothing here."""

    @abc.abstractmethod
    def _send(self, qdot: np.ndarray, gripper: float) -> None:
        """Hold `qdot` (already checked and within the motion limits) and `gripper` (OPEN or CLOSE)."""

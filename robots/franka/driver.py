"""FrankaDriver: a Franka Research 3 through franky-control, streaming joint velocities.

The description comes from the arm itself: its URDF (`robot.model_urdf`), franky's joint
limits held to the FR3's documented ones (robots/franka/fr3.py) and scaled by the configured
relative dynamics factor, and the TCP (`F_T_EE` of the robot
state) added to the URDF as a fixed frame `<robot>_ee` on the flange, so the URDF's forward
kinematics give exactly the `O_T_EE` the arm reports (the service checks every state against it).

Writes are franky `JointVelocityMotion`s sent asynchronously, each preempting the last; each one
holds its velocity for `command_hold_s` and then franky ramps it to zero, so an arm whose driver
died stops by itself. Errors surface where franky reports them: an exception from `move`, from
`poll_motion` (what the running motion raised: a reflex, a control exception), from reading the
state (a lost connection), or the arm's own error flags and mode in the state. Each one is a
`HardwareFault`: the driver goes inactive and stays so until `recover` (libfranka's automatic
error recovery; after a lost connection it connects again, to the same arm or not at all).

The Franka Hand runs on its own thread (`_Hand`): its width is read there every period, so a
slow or dead gripper never holds up the control loop, and an open or close command starts only
when the latched command changes, one at a time (franky blocks a second command while the first
runs).
"""

import contextlib
import os
import threading
import time
from collections import deque

import numpy as np

from robots import interruptible
from robots.driver import ACTIVE, CLOSE, Driver, DriverConfigError, DriverError, HardwareFault, Reading
from robots.franka.config import FrankaConfig
from robots.franka.description import describe, planning_limits


CONTROLLABLE_MODES = ("Idle", "Move")     # the arm's modes in which the driver may command it


class FrankaUnavailable(DriverConfigError):
    """Nothing usable answered at the configured host (no FCI, no real-time kernel, wrong
    address). A DriverConfigError, so a driver process reports it at start with its code."""

    code = "DriverUnavailable"


def _franky():
    import franky     # imported where a Franka is used: the rest of the project runs without it

    return franky


# --- errors, as franky reports them ----------------------------------------------------------------
def _lost_connection(e: Exception) -> bool:
    franky = _franky()
    return (isinstance(e, (franky.NetworkException, franky.ProtocolException, franky.IncompatibleVersionException))
            or (type(e) is RuntimeError and "Net Exception" in str(e)))


def _why(e: Exception) -> str:
    text = str(e).rstrip(". ")
    return f"{type(e).__name__}: {text}" if text else type(e).__name__


def _error_names(errors) -> list[str]:
    """The flags set in a libfranka `Errors` (franky's object is truthy even when none is set)."""
    return [name for name in dir(errors) if not name.startswith("_") and getattr(errors, name) is True]


@contextlib.contextmanager
def _scheduling_kept():
    """The calling thread's scheduling policy as it was before the block.

    libfranka's Robot constructor raises its caller to SCHED_FIFO 99 whatever the realtime
    config, and every thread (or process) that caller starts later inherits it: with
    `realtime_config` "ignore" (franky-sim, no real-time kernel) that is a Python loop, its Zenoh
    threads and any child process at the highest priority there is, able to starve the machine.
    On a real arm ("enforce") the priority is what libfranka asks for and is kept."""
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        yield
    finally:
        if (os.sched_getscheduler(0), os.sched_getparam(0)) != (policy, param):
            os.sched_setscheduler(0, policy, param)


def connect_franky(config: FrankaConfig):
    """(franky.Robot, franky.Gripper or None) at `config.host`, or FrankaUnavailable saying why,
    within `config.connect_timeout_s`. libfranka's own timeout does not cover its handshake: a
    host that takes the connection and never answers held the caller for good (deaf to Ctrl-C,
    and on `recover` the node's loop with it). So the connection is made on a helper thread; one
    that misses the deadline is left to end by itself, and what it connects is then dropped."""
    enforce = config.realtime_config == "enforce"

    def connect():
        with contextlib.nullcontext() if enforce else _scheduling_kept():
            arm = _connect_franky(config)
        # On a real arm, the priority libfranka gave its caller, for the caller's thread below.
        return arm, (os.sched_getscheduler(0), os.sched_getparam(0)) if enforce else None

    try:
        arm, scheduling = interruptible.call(connect, config.connect_timeout_s, "franka connect")
    except TimeoutError:
        raise FrankaUnavailable(f"the Franka at {config.host} did not answer within {config.connect_timeout_s:g} s "
                                "of connecting (another driver holding it? an arm that is not an FCI arm?); "
                                "check Desk and docs/hardware.md") from None
    if scheduling is not None:       # the loop runs at what libfranka asks, as before
        os.sched_setscheduler(0, *scheduling)
    return arm


def _connect_franky(config: FrankaConfig):
    franky = _franky()
    realtime = franky.RealtimeConfig.Enforce if config.realtime_config == "enforce" else franky.RealtimeConfig.Ignore
    try:
        robot = franky.Robot(config.host, realtime_config=realtime)
    except franky.RealtimeException as e:
        raise FrankaUnavailable(f"{config.host}: {e}: a real arm needs a PREEMPT_RT kernel (docs/hardware.md); "
                                "only franky-sim may run with realtime_config 'ignore' (--realtime-config ignore)"
                                ) from None
    except Exception as e:
        raise FrankaUnavailable(f"cannot connect to the Franka at {config.host}: {_why(e)}; is the arm unlocked with "
                                f"FCI activated in Desk and {config.host} reachable (docs/hardware.md)? For "
                                f"franky-sim: `cascade franka-sim --host {config.host}`") from None
    gripper = None
    if config.gripper:
        try:
            gripper = franky.Gripper(config.host)
        except Exception as e:
            raise FrankaUnavailable(f"the Franka at {config.host} has no gripper answering ({_why(e)}); without a "
                                    "Franka Hand use --no-gripper") from None
    return robot, gripper


class _Hand:
    """The Franka Hand on a thread of its own: reads the width every `period` and runs the
    newest open/close command, one at a time. `error` is set (and the thread ends) when franky
    raises; the owner turns that into a HardwareFault."""

    def __init__(self, gripper, config: FrankaConfig):
        self.gripper, self.config = gripper, config
        self.max_width = float(gripper.max_width) or 0.08
        self.width = self._width()
        self.error = ""
        self.read_s: deque = deque(maxlen=256)    # how long each width read took, s
        self._wanted: float | None = None         # the latched command (OPEN / CLOSE); None: none yet
        self._started: float | None = None        # the command last started
        self._future = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="franka-hand", daemon=True)
        self._thread.start()

    def command(self, gripper: float) -> None:
        self._wanted = gripper

    def _run(self) -> None:
        c = self.config
        while not self._stop.is_set():
            try:
                if self._future is not None and self._future.wait(0):
                    self._future.get()              # raises what the command raised; False: nothing grasped
                    self._future = None
                wanted = self._wanted
                if self._future is None and wanted is not None and wanted != self._started:
                    if wanted == CLOSE:             # width 0 and a wide outer tolerance: grasp whatever is there
                        self._future = self.gripper.grasp_async(0.0, c.gripper_speed, c.gripper_force, 0.005,
                                                                self.max_width)
                    else:
                        self._future = self.gripper.move_async(self.max_width, c.gripper_speed)
                    self._started = wanted
                t = time.perf_counter()
                self.width = self._width()
                self.read_s.append(time.perf_counter() - t)
            except Exception as e:
                self.error = _why(e)
                break
            self._stop.wait(c.period)
        # franky's Gripper, destroyed with a command under way, waits for it while holding the
        # GIL: wait here, off the control loop, so this thread holds the last reference.
        while self._future is not None and not self._future.wait(0.1):
            pass
        self._future = None

    def _width(self) -> float:
        """The hand's width, within [0, max_width]: fingers closed on nothing may read a hair below
        zero, and a state with a negative width cannot be sent (the node would stop on it)."""
        return min(max(float(self.gripper.width), 0.0), self.max_width)

    def close(self, wait: bool = True) -> None:
        """Stop the thread; `wait` False leaves it to end by itself (a read of a dead gripper
        takes libfranka's 1 s timeout, which the control loop must not wait out). The gripper
        is released once the command under way, if any, has finished."""
        self._stop.set()
        if wait:
            self._thread.join(2.0)


class FrankaDriver(Driver):
    """`connect(config) -> (robot, gripper or None)` is franky's by default; a test may pass
    a double that stands at franky's boundary."""

    def __init__(self, config: FrankaConfig, connect=connect_franky):
        self.config = config
        self._connect = connect
        t = time.monotonic()
        self._robot, self._hand_io = connect(config)
        self.connect_s = time.monotonic() - t
        self._arm = self._identity(self._robot)
        robot = self._robot
        self._planning = planning_limits(self._arm[0], robot.joint_velocity_limit.max,
                                         robot.joint_acceleration_limit.max, robot.joint_jerk_limit.max)
        super().__init__(describe(self._arm[0], self._arm[1], *self._planning, config))
        self._hand: _Hand | None = None
        self._left_hands: list[_Hand] = []    # stopped, not yet joined (see _leave_hand)
        self._moving = False            # a motion was started and not yet seen to end
        self._lost = ""                 # why the connection is gone; "" while connected
        self._last_time = None          # (robot time, wall time it was first seen), for a frozen state
        self.move_s: deque = deque(maxlen=1024)   # how long each `robot.move` call took, s

    @staticmethod
    def _identity(robot) -> tuple[str, tuple]:
        """What makes this arm this arm for the description: its URDF and its TCP."""
        f = robot.state.F_T_EE
        try:
            urdf = robot.model_urdf
        except AttributeError:
            raise FrankaUnavailable("this franky build has no robot model (`model_urdf`: franky built against "
                                    "libfranka 0.15 or later has it); the driver drives a Franka Research 3, "
                                    "not a Panda (libfranka 0.9): docs/hardware.md") from None
        return urdf, (tuple(float(v) for v in f.translation), tuple(float(v) for v in f.quaternion))

    # --- lifecycle hooks -------------------------------------------------------------------------
    def _on_configure(self) -> None:
        self._apply_settings()
        if self._hand_io is not None and self._hand is None:
            self._hand = _Hand(self._hand_io, self.config)

    def _apply_settings(self) -> None:
        franky, c, robot = _franky(), self.config, self._robot
        # franky plans within these (scaled by the factor): the FR3's, not the Panda's it reports
        v_max, a_max, j_max = self._planning
        robot.joint_velocity_limit.set(list(v_max))
        robot.joint_acceleration_limit.set(list(a_max))
        robot.joint_jerk_limit.set(list(j_max))
        robot.relative_dynamics_factor = franky.RelativeDynamicsFactor(c.relative_dynamics_factor)
        self._robot.set_collision_behavior(list(c.collision_torque_nm), list(c.collision_force_n))

    def _on_activate(self) -> None:
        if self._robot is None:
            raise DriverError(f"the connection to {self.config.host} is lost ({self._lost}): request recover")
        try:
            s = self._robot.state
        except Exception as e:
            fault = self._classify(e, "activating")
            self._faulted(fault)
            raise fault from None
        errors = _error_names(s.current_errors)
        if errors or s.robot_mode.name not in CONTROLLABLE_MODES:
            raise DriverError(f"the arm is in mode {s.robot_mode.name} with errors {errors or 'none'}: "
                              "release the user stop if pressed, then request recover")
        if self._hand is not None and self._hand.error:
            raise DriverError(f"the gripper failed ({self._hand.error}): request recover")
        self._last_time = None

    def _on_deactivate(self) -> None:
        """Zero velocity, ramped by franky within the limits, and wait (bounded) for the motion
        to end. If the arm stops itself on the way (a reflex) or the wait runs out (then libfranka's
        stop ends it), the driver ends inactive with the fault recorded."""
        if self._robot is None or not self._moving:
            return
        franky = _franky()
        try:
            self._robot.move(franky.JointVelocityMotion([0.0] * self.description.n_joints,
                                                        duration=franky.Duration(self.config.command_hold_ms)),
                             asynchronous=True)
            finished = self._robot.join_motion(timeout=self.config.stop_timeout_s)
        except Exception as e:
            return self._fault_now(self._classify(e, "stopping"))
        self._moving = False
        if not finished:
            try:
                self._robot.stop()
            except Exception:
                pass
            self._fault_now(HardwareFault(f"the arm did not come to rest within {self.config.stop_timeout_s} s of a "
                                          "zero-velocity command; libfranka's stop ended the motion"))

    def _fault_now(self, fault: HardwareFault) -> None:
        self._moving = False
        self._faulted(fault)

    def _on_recover(self) -> None:
        if self._robot is None:
            self._reconnect()
        try:
            recovered = self._robot.recover_from_errors()
        except Exception as e:
            if _lost_connection(e):
                self._drop(_why(e))
            raise
        if not recovered:
            raise DriverError("the arm's automatic error recovery failed: check the user stop and Desk")
        if self._hand_io is not None and (self._hand is None or self._hand.error):
            if self._hand is not None:
                self._hand.close()
                self._hand_io = self._connect_gripper()
            self._hand = _Hand(self._hand_io, self.config)
        self._apply_settings()
        self._moving, self._last_time = False, None

    def _reconnect(self) -> None:
        robot, gripper = self._connect(self.config)
        identity = self._identity(robot)
        if identity[0] != self._arm[0] or not np.allclose(np.concatenate(identity[1]), np.concatenate(self._arm[1]),
                                                          atol=1e-9):
            raise DriverError(f"the arm now at {self.config.host} has another model or TCP than the one this driver "
                              "described: restart the driver so the service learns the new one")
        self._leave_hand()
        self._robot, self._hand_io, self._lost = robot, gripper, ""

    def _connect_gripper(self):
        """The Franka Hand again (on `recover`), within `connect_timeout_s`: its handshake has no
        timeout of its own, and a Hand that took the connection and never answered held the
        node's loop (no states, deaf to Ctrl-C) for good."""
        try:
            return interruptible.call(lambda: _franky().Gripper(self.config.host), self.config.connect_timeout_s,
                                      "franka gripper connect")
        except TimeoutError:
            raise FrankaUnavailable(f"the Franka Hand at {self.config.host} did not answer within "
                                    f"{self.config.connect_timeout_s:g} s of connecting: check it in Desk, then "
                                    "recover again") from None

    def close(self) -> None:
        if self._robot is not None and self._moving:
            try:      # the node deactivates first; this is for an owner that did not
                self._on_deactivate()
            except Exception:
                pass
        hand, self._hand, self._hand_io, self._robot = self._hand, None, None, None
        for left in [*self._left_hands, *([hand] if hand is not None else [])]:
            left.close()
        self._left_hands = []

    # --- I/O -------------------------------------------------------------------------------------
    def _read(self) -> Reading:
        robot = self._robot
        if robot is None:
            raise HardwareFault(self.fault or f"the connection to {self.config.host} is lost ({self._lost})")
        try:
            if self._moving:
                # poll_motion raises what the motion raised; it returns True once the motion has
                # ended (measured with franky 2.0.0; its docstring says the opposite), so whether
                # one still runs is asked of is_in_control
                robot.poll_motion()
                self._moving = robot.is_in_control
            s = robot.state
        except Exception as e:
            raise self._classify(e, "reading the state") from None
        now = time.monotonic()
        t = s.time.to_sec()
        if self._last_time is None or t != self._last_time[0]:
            self._last_time = (t, now)
        elif now - self._last_time[1] > self.config.state_timeout_s:
            self._drop(f"no new robot state for {now - self._last_time[1]:.2f} s")
            raise HardwareFault(f"the connection to {self.config.host} is lost: {self._lost}")
        if self.mode == ACTIVE:
            self._check_arm(s)
        hand = self._hand
        if hand is not None and hand.error and self.mode == ACTIVE:
            raise HardwareFault(f"gripper: {hand.error}")
        pose = s.O_T_EE
        return Reading(t, np.array(s.q, dtype=float), np.array(s.dq, dtype=float),
                       np.array(pose.translation, dtype=float), np.array(pose.quaternion, dtype=float),
                       hand.width if hand is not None else 0.0)

    def _check_arm(self, s) -> None:
        """Active, the arm must stay where activate found it: Idle or Move. Guiding (the pilot's
        button) and AutomaticErrorRecovery abort a running motion too, seen before at the next move."""
        errors = _error_names(s.current_errors)
        if errors or s.robot_mode.name not in CONTROLLABLE_MODES:
            self._moving = False
            raise HardwareFault(f"the arm reports mode {s.robot_mode.name}, errors {errors or 'none'}")

    def _send(self, qdot: np.ndarray, gripper: float) -> None:
        if self.mode != ACTIVE:     # the zero after a transition: _on_deactivate has already stopped the arm
            return
        robot = self._robot
        if robot is None:
            raise HardwareFault(self.fault or f"the connection to {self.config.host} is lost ({self._lost})")
        franky = _franky()
        try:
            if self._moving:
                robot.poll_motion()           # a reflex since the last read surfaces here, not as a new motion
            t = time.perf_counter()
            robot.move(franky.JointVelocityMotion(qdot.tolist(), duration=franky.Duration(self.config.command_hold_ms)),
                       asynchronous=True)
            self.move_s.append(time.perf_counter() - t)
        except Exception as e:
            raise self._classify(e, "moving") from None
        self._moving = True
        if self._hand is not None:
            self._hand.command(gripper)

    def _advance(self, seconds: float) -> None:
        """The arm moves by itself."""

    # --- faults ----------------------------------------------------------------------------------
    def _classify(self, e: Exception, doing: str) -> HardwareFault:
        """franky's exception as a HardwareFault; a lost connection also drops the robot (every
        later call would wait a second for a state that never comes)."""
        self._moving = False
        if _lost_connection(e):
            self._drop(_why(e))
            return HardwareFault(f"the connection to {self.config.host} is lost while {doing}: {self._lost}")
        return HardwareFault(f"the arm stopped while {doing}: {_why(e)}")

    def _drop(self, why: str) -> None:
        self._lost, self._robot, self._moving = why, None, False
        self._leave_hand()

    def _leave_hand(self) -> None:
        """Stop the hand's thread without waiting for it (the control loop must not); `close`
        joins it, so that the process does not end with it still in libfranka (an abort)."""
        if self._hand is not None:
            self._hand.close(wait=False)
            self._left_hands.append(self._hand)
            self._hand = None

    def hand_read_s(self) -> list[float]:
        """How long the gripper's width reads took (s), newest last; [] without a gripper."""
        return list(self._hand.read_s) if self._hand is not None else []

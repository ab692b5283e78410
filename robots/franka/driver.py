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

The Franka Hand runs on its own thread (robots/franka/hand.py): its width is read there every period, so a
slow or dead gripper never holds up the control loop, and an open or close command starts only
when the latched command changes, one at a time (franky blocks a second command while the first
runs).
"""

import time
from collections import deque

import numpy as np

from robots import interruptible
from robots.driver import ACTIVE, Driver, DriverError, HardwareFault, Reading
from robots.franka.config import FrankaConfig
from robots.franka.connect import FrankaUnavailable, connect_franky, load_franky, error_names, lost_connection, why
from robots.franka.description import describe, planning_limits
from robots.franka.hand import Hand


CONTROLLABLE_MODES = ("Idle", "Move")     # the arm's modes in which the driver may command it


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
        self._hand: Hand | None = None
        self._left_hands: list[Hand] = []    # stopped, not yet joined (see _leave_hand)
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
            self._hand = Hand(self._hand_io, self.config)

    def _apply_settings(self) -> None:
        franky, c, robot = load_franky(), self.config, self._robot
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
        errors = error_names(s.current_errors)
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
        franky = load_franky()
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
            if lost_connection(e):
                self._drop(why(e))
            raise
        if not recovered:
            raise DriverError("the arm's automatic error recovery failed: check the user stop and Desk")
        if self._hand_io is not None and (self._hand is None or self._hand.error):
            if self._hand is not None:
                self._hand.close()
                self._hand_io = self._connect_gripper()
            self._hand = Hand(self._hand_io, self.config)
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
            return interruptible.call(lambda: load_franky().Gripper(self.config.host), self.config.connect_timeout_s,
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
        errors = error_names(s.current_errors)
        if errors or s.robot_mode.name not in CONTROLLABLE_MODES:
            self._moving = False
            raise HardwareFault(f"the arm reports mode {s.robot_mode.name}, errors {errors or 'none'}")

    def _send(self, qdot: np.ndarray, gripper: float) -> None:
        if self.mode != ACTIVE:     # the zero after a transition: _on_deactivate has already stopped the arm
            return
        robot = self._robot
        if robot is None:
            raise HardwareFault(self.fault or f"the connection to {self.config.host} is lost ({self._lost})")
        franky = load_franky()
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
        if lost_connection(e):
            self._drop(why(e))
            return HardwareFault(f"the connection to {self.config.host} is lost while {doing}: {self._lost}")
        return HardwareFault(f"the arm stopped while {doing}: {why(e)}")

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

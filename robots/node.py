"""DriverNode: runs any `robots.driver.Driver` over Zenoh with the cascade/v1 protocol.

Topics (keys from robots.protocol.keys, relative to cascade/v1/<robot>/):
    state               published every period while configured (RobotState)
    cmd/joint_velocity  newest command wins; applied while its ttl_s holds, measured from its
                        arrival; then zero velocity: silence stops the arm (within the driver's
                        motion limits, so it ramps down). Its `gripper`, when set, is latched with it
    cmd/gripper         latched: the last command holds until the next
    service/alive/*     liveliness of the command senders (the holder's going frees the robot)
    driver/info         queryable -> DriverInfo
    driver/mode         queryable, payload ModeRequest -> DriverStatus (ok False: refused, unchanged)
    driver/status       published at 1 Hz and on every transition
    driver/fault        a rejected command or a driver error (DriverFault); HARDWARE_FAULT: the
                        arm stopped itself (reflex, lost connection), with the last state; the
                        driver is then inactive until a driver/mode `recover`
    driver/alive        liveliness token, held while the node runs
    sim/task            queryable -> TaskReport, only for drivers that score a simulated task
                        (ground truth for the evaluator; nothing in the control path reads it)
    sim/reset           queryable, payload SimReset -> DriverStatus: the scene back to a state of
                        the task's scripted demo (the evaluator's resets); same drivers only

Commands that fail to decode (malformed, oversized, null for NaN, wrong joint count) are
rejected whole and reported on driver/fault; the previous command keeps its own ttl. Commands
that arrive while the driver is not active are dropped, never stored for later. A decoded
command is taken only if robots.admission lets it (stamped within `command_window_s` of the
driver's clock, seq rising, from the sender holding the robot). Every refused command changes
nothing the arm does, is counted in DriverStatus.refused and is reported on driver/fault, a few
a second per code (robots.admission.CommandGate).

Stepping (the driver's `description.stepping`):
    realtime  tick at wall-clock rate: publish state, wait for the next deadline, then write the
              live command (or zero) and advance one period.
    lockstep  publish state seq n, wait up to `lockstep_timeout` s of wall time for a command with
              state_seq == n (held after a sim/reset: any state since the hold began), write it
              (or zero when none came) and advance exactly one period.
              Time moves only while active: an inactive driver is paused and republishes its
              state every `lockstep_timeout`; so does an active one after a sim/reset (from the
              moment it is served, whatever the node was waiting for), until a command answers
              (the restored scene is the episode's first observation). A
              gripper action that belongs to state n goes in the `gripper` of the command
              answering n: a separate cmd/gripper may arrive after it (different keys are
              delivered on different Zenoh threads).
    hardware  like realtime, but the robot moves by itself: no advance.

Threads: Zenoh callbacks only decode, store and wake the loop; every driver call (transitions
included, so a `driver/mode` query is answered from the loop) happens on the thread of `run`.
"""

import collections
import itertools
import threading
import time

import numpy as np
import zenoh

from robots.admission import COMMAND_WINDOW_S, CommandGate
from robots.driver import ACTIVE, UNCONFIGURED, Driver, DriverError, HardwareFault, Result
from robots.errors import ProtocolError
from robots.node_requests import Requests, refuse
from robots.protocol import keys
from robots.protocol import messages as m
from robots.protocol.description import driver_info, robot_state
from robots.protocol.session import put, reply

STATUS_PERIOD = 1.0
LOCKSTEP_TIMEOUT = 0.1
HOLD_REPUBLISH_S = 0.05
_MAX_WAIT = 0.1           # s; the loop looks at the stop flag at least this often


class DriverNode:
    def __init__(self, driver: Driver, robot_id: str, session, *, lockstep_timeout: float = LOCKSTEP_TIMEOUT,
                 status_period: float = STATUS_PERIOD, command_window_s: float = COMMAND_WINDOW_S):
        if not lockstep_timeout > 0:
            raise ValueError(f"lockstep_timeout must be > 0 s, got {lockstep_timeout}")
        self.driver, self.robot, self.session = driver, keys.check_robot(robot_id), session
        self.description = d = driver.description
        self.lockstep_timeout, self.status_period = lockstep_timeout, status_period
        self._zero = np.zeros(d.n_joints)
        self._wake = threading.Condition()       # guards everything the callbacks write
        self._command: tuple[m.JointVelocityCommand, float] | None = None   # newest, arrival time
        self._counted = None                     # the last command counted in `commands`
        self._answer: m.JointVelocityCommand | None = None   # lockstep: the reply to `_awaiting`
        self._awaiting = -1                      # lockstep: the seq of the state awaiting its answer
        self._awaiting_from = -1                 # ... or of any since this one (a hold's republished states)
        self._gripper = -1.0                     # latched gripper command, starts open
        self._requests = Requests(self.robot, self._wake)         # queries the loop answers
        self._gate = CommandGate(d.n_joints, command_window_s, on_fault=self._notify)
        self.limited: collections.Counter = collections.Counter()   # limit -> writes it changed
        self._seq = {name: itertools.count() for name in ("status", "fault", "info", "task")}
        self._state_seq = 0                      # of the next state; lockstep answers refer to it
        self.commands = self.expired = 0
        self._message = ""
        self._next_status = 0.0
        # The last reading, until the driver moves or changes mode: a paused lockstep driver
        # republishes it instead of reading again, so a noisy sensor's draws do not depend on
        # how long it sat paused (which would break reproducibility).
        self._reading = None
        self._hold = False                       # lockstep after a sim/reset: no step until commanded
        self._resets = 0                         # sim/resets so far: a reset ends the wait it came in
        self._last_state: m.RobotState | None = None   # sent with a hardware fault
        self._fault_reported = ""                # a read fault reported once, not every period
        self._stop = threading.Event()
        self._entities: list = []

    # --- setup and teardown -------------------------------------------------------------------
    def _key(self, topic: str) -> str:
        return keys.robot_key(self.robot, topic)

    def start(self) -> "DriverNode":
        s = self.session
        # express: a state goes out at once instead of waiting to be batched (the 1 kHz loop)
        self._state_pub = s.declare_publisher(self._key(keys.STATE), express=True)
        self._status_pub = s.declare_publisher(self._key(keys.DRIVER_STATUS))
        self._fault_pub = s.declare_publisher(self._key(keys.DRIVER_FAULT))
        # Plain callbacks, not the default 256-deep FIFO: each stores the newest sample and returns.
        self._entities = [self._state_pub, self._status_pub, self._fault_pub,
                          s.declare_subscriber(self._key(keys.CMD_JOINT_VELOCITY), self._on_velocity),
                          s.declare_subscriber(self._key(keys.CMD_GRIPPER), self._on_gripper),
                          s.declare_queryable(self._key(keys.DRIVER_INFO), self._on_info),
                          s.declare_queryable(self._key(keys.DRIVER_MODE), self._on_mode),
                          s.liveliness().declare_subscriber(keys.sender_alive_pattern(self.robot),
                                                            self._on_sender_alive, history=True),
                          s.liveliness().declare_token(self._key(keys.DRIVER_ALIVE))]
        if self.driver.scores_task:
            self._entities.insert(-1, s.declare_queryable(self._key(keys.SIM_TASK), self._on_task))
            self._entities.insert(-1, s.declare_queryable(self._key(keys.SIM_RESET), self._on_reset))
        self._publish_status()
        return self

    def stop(self) -> None:
        """Ask `run` to return; safe from a signal handler."""
        self._stop.set()

    def close(self) -> None:
        """Zero velocity (deactivate), withdraw every declaration (the liveliness token first, so
        the service sees the driver gone at once), release the driver."""
        try:
            if self.driver.mode == ACTIVE:
                self.change_mode("deactivate")
        except Exception as e:    # a broken driver must not keep the declarations alive
            self._message = f"deactivate on close failed: {e}"
        self._requests.refuse_all(f"driver {self.robot} is shutting down")
        for entity in reversed(self._entities):
            entity.undeclare()
        self._entities = []
        self.driver.close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()

    # --- callbacks (Zenoh threads): decode, store, wake ----------------------------------------
    def _on_velocity(self, sample) -> None:
        arrival = time.monotonic()
        cmd = self._gate.decode(sample, m.JointVelocityCommand)
        with self._wake:
            if cmd is None or self.driver.mode != ACTIVE or not self._gate.admit(cmd, keys.CMD_JOINT_VELOCITY):
                return
            if cmd.release:
                self._gate.release()
            self._command = (cmd, arrival)
            if cmd.gripper is not None:
                self._gripper = cmd.gripper
            if self._awaiting >= 0 and self._awaiting_from <= cmd.state_seq <= self._awaiting:
                self._answer = cmd
                self._wake.notify()

    def _on_gripper(self, sample) -> None:
        cmd = self._gate.decode(sample, m.GripperCommand)
        with self._wake:
            if cmd is not None and self.driver.mode == ACTIVE and self._gate.admit(cmd, keys.CMD_GRIPPER):
                self._gripper = cmd.command

    def _on_sender_alive(self, sample) -> None:
        """The holder gone (killed, or closed before its last command arrived): its stored
        command is dropped at once, so the arm ramps to rest now instead of after the ttl."""
        try:
            freed = self._gate.sender_alive(keys.alive_sender(sample.key_expr), sample.kind != zenoh.SampleKind.DELETE)
        except ProtocolError:
            return    # not a sender's token: nothing of ours
        if freed:
            self._forget_command()

    def _notify(self) -> None:
        with self._wake:
            self._wake.notify()

    def _forget_command(self) -> None:
        """Drop the stored command and any lockstep answer: from now on the arm gets zero."""
        with self._wake:
            self._command, self._answer = None, None
            self._wake.notify()

    def _on_info(self, query) -> None:
        info = driver_info(self.description, self.robot, next(self._seq["info"]), self.driver.mode, self.driver.fault)
        reply(query, info, self._key(keys.DRIVER_INFO))

    def _on_mode(self, query) -> None:
        self._enqueue_request(query, keys.DRIVER_MODE, m.ModeRequest, self._answer_mode)

    def _on_task(self, query) -> None:
        self._enqueue(query, self._answer_task)

    def _on_reset(self, query) -> None:
        self._enqueue_request(query, keys.SIM_RESET, m.SimReset, self._answer_reset)

    def _enqueue_request(self, query, topic: str, cls, answer) -> None:
        """Decode the query's payload as `cls` here (a malformed one is refused at once) and
        leave `answer(query, request)` to the loop."""
        try:
            request = m.decode_request(query.payload, cls)
        except ProtocolError as e:
            refuse(query, "INVALID_ARGUMENT", f"{self._key(topic)}: {e}")
            return
        transition = request.transition if isinstance(request, m.ModeRequest) else ""
        self._requests.put(query, lambda q: answer(q, request), transition)   # answered from the loop

    def _enqueue(self, query, answer) -> None:
        self._requests.put(query, answer)     # answered from the loop, which owns the driver

    # --- the loop (one thread owns the driver) -------------------------------------------------
    def change_mode(self, transition: str) -> Result:
        """Run a lifecycle transition; any stored command is forgotten, status is published."""
        result = self.driver.transition(transition)
        if result.ok:
            self._reading, self._fault_reported = None, ""
            self._forget_command()    # the gripper stays latched: deactivating must not drop what the hand holds
            self._gate.release()
        if self.driver.fault and self.driver.fault != self._fault_reported:   # e.g. a reflex while stopping
            self._hardware_fault()
            return Result(result.ok, result.mode, f"{transition} ended in a hardware fault: {self.driver.fault}")
        self._message = result.message or f"{transition}: now {result.mode}"
        self._publish_status()
        return result

    def run(self) -> None:
        """Serve until `stop()`. A driver exception is reported on driver/fault and re-raised."""
        period = self.description.period
        lockstep = self.description.stepping == "lockstep"
        next_tick = time.monotonic()
        try:
            while not self._stop.is_set():
                self._service()
                if self.driver.mode == UNCONFIGURED:
                    self._wait(time.monotonic() + period, until_transition=True)
                elif lockstep:
                    self._lockstep()
                else:
                    self._publish_state()
                    next_tick += period
                    if next_tick < time.monotonic() - period:   # fell behind: do not burst to catch up
                        next_tick = time.monotonic()
                    self._wait(next_tick)
                    self._step(self._live_velocity())
        except Exception as e:
            self._publish_fault("DRIVER_ERROR", f"{type(e).__name__}: {e}; the node stops")
            raise

    def _lockstep(self) -> None:
        """One lockstep state: publish it, wait for its answer, advance one period (or pause)."""
        active = self.driver.mode == ACTIVE
        with self._wake:
            # Set before the state leaves: the answer can arrive before `put` returns. Held, the
            # states republished since the hold began carry one reading: an answer to any of them
            # is the answer (a controller slower than HOLD_REPUBLISH_S answers an earlier one).
            held_from = self._awaiting_from if self._hold and self._awaiting_from >= 0 else self._state_seq
            self._awaiting, self._answer = (self._state_seq if active else -1), None
            self._awaiting_from = held_from if active else -1
        self._publish_state()
        if not active:                  # paused: time moves only under a controller
            self._wait(time.monotonic() + self.lockstep_timeout, until_transition=True)
            return
        # Held, the state is republished often: the controller that will answer may not be listening yet.
        timeout = min(self.lockstep_timeout, HOLD_REPUBLISH_S) if self._hold else self.lockstep_timeout
        cmd = self._wait(time.monotonic() + timeout, until_transition=True, answer=True)
        if cmd is None and self._hold:   # held after a reset: wait for the controller's first answer
            return
        self._hold = False
        if self.driver.mode == ACTIVE:   # a transition during the wait skips the step
            self._step(self._zero if cmd is None else self._applied(cmd))

    def _wait(self, deadline: float, until_transition: bool = False, answer: bool = False):
        """Serve mode requests and faults until `deadline` or `stop()`; return early on a mode
        change or a sim/reset if `until_transition`, and with the lockstep answer (returned) if
        `answer`. A reset ends a lockstep wait because the answer it waited for belongs to a scene
        that is gone, and the restored one must be published at once (else a lockstep driver sat
        out the rest of its timeout, and a goal started meanwhile got no state)."""
        mode, resets = self.driver.mode, self._resets
        while True:
            with self._wake:
                if answer and self._answer is not None:
                    cmd, self._answer = self._answer, None
                    return cmd
                remaining = deadline - time.monotonic()
                if remaining <= 0 or self._stop.is_set():
                    return None
                if not (self._requests.waiting() or self._gate.pending()):
                    self._wake.wait(min(remaining, _MAX_WAIT))
            self._service()
            if until_transition and (self.driver.mode != mode or self._resets != resets):
                return None

    def _service(self) -> None:
        self._requests.answer_some()
        for code, message in self._gate.faults():
            self._publish_fault(code, message)
        if time.monotonic() >= self._next_status:
            self._publish_status()

    def _answer_mode(self, query, request: m.ModeRequest) -> None:
        result = self.change_mode(request.transition) if request.transition else Result(True, self.driver.mode)
        status = self._status(result.ok, result.message)
        reply(query, status, self._key(keys.DRIVER_MODE))

    def _answer_reset(self, query, request: m.SimReset) -> None:
        try:
            gripper = self.driver.restore_demo_state(request.demo_state)
        except DriverError as e:
            return refuse(query, "INVALID_STATE", str(e), drop=False)
        self.driver.at_rest()
        self._forget_command()
        with self._wake:      # the restored scene's hand, not the last command's: a held object stays held
            self._gripper = gripper
        # Lockstep: time stands still after a reset until a controller answers a state, so the
        # first observation of an episode is the restored scene itself (as in `cascade eval`).
        with self._wake:
            self._reading, self._hold, self._awaiting_from = None, True, -1
        self._resets += 1
        reply(query, self._status(True, f"reset to demo state {request.demo_state}"), self._key(keys.SIM_RESET))

    def _answer_task(self, query) -> None:
        if self.driver.mode == UNCONFIGURED:
            return refuse(query, "INVALID_STATE", f"driver {self.robot} is unconfigured: no scene yet",
                                     drop=False)
        outcome = self.driver.task_outcome()
        report = m.TaskReport(timestamp=m.now(), seq=next(self._seq["task"]), robot=self.robot, task=outcome.task,
                              success=outcome.success, detail=outcome.detail)
        reply(query, report, self._key(keys.SIM_TASK))

    def _live_velocity(self) -> np.ndarray:
        """The newest command's velocity while its ttl holds, else zero (counted once as expired)."""
        with self._wake:
            if self._command is None:
                return self._zero
            cmd, arrival = self._command
            if time.monotonic() - arrival < cmd.ttl_s:
                return self._applied(cmd)
            self._command = None
            self.expired += 1
            return self._zero

    def _applied(self, cmd: m.JointVelocityCommand) -> list:
        if cmd is not self._counted:
            self.commands += 1
            self._counted = cmd
        return cmd.velocity

    def _step(self, qdot) -> None:
        if self.driver.mode == ACTIVE:
            written = self.driver.write(qdot, self._gripper)
            self.limited.update(written.limited)
            if self.driver.fault:
                return self._hardware_fault()
            if not written.ok:
                self._gate.fault("WRITE_REFUSED", written.message)
        if self.description.stepping != "hardware":
            self.driver.advance(self.description.period)
        self._reading = None

    # --- publishing ----------------------------------------------------------------------------
    def _hardware_fault(self) -> None:
        """The arm stopped itself: forget the command, say why with the last state, and stay
        inactive (the driver's own doing) until an operator's `recover`."""
        self._fault_reported = self.driver.fault
        self._forget_command()
        self._gate.release()
        self._message = f"hardware fault: {self.driver.fault}; inactive until a recover request"
        self._publish_fault("HARDWARE_FAULT", self.driver.fault, state=self._last_state)
        self._publish_status()

    def _publish_state(self) -> None:
        if self._reading is None:
            try:
                self._reading = self.driver.read()
            except HardwareFault:
                if self._fault_reported != self.driver.fault:
                    self._hardware_fault()
                return     # nothing measured: no state (the service's watchdog stops a goal)
        seq, self._state_seq = self._state_seq, self._state_seq + 1
        self._last_state = state = robot_state(self._reading, self.description.joint_names, seq, self.driver.mode)
        put(self._state_pub, state)

    def _status(self, ok: bool = True, message: str | None = None) -> m.DriverStatus:
        return m.DriverStatus(timestamp=m.now(), seq=next(self._seq["status"]), robot=self.robot,
                              mode=self.driver.mode, ok=ok, message=(self._message if message is None else message)[:m.MAX_TEXT],
                              commands=self.commands, expired=self.expired, refused=self._gate.counts(),
                              limited=dict(self.limited), holder=self._gate.admission.holder,
                              fault=self.driver.fault[:m.MAX_TEXT])

    def _publish_status(self) -> None:
        put(self._status_pub, self._status())
        self._next_status = time.monotonic() + self.status_period

    def _publish_fault(self, code: str, message: str, state: m.RobotState | None = None) -> None:
        put(self._fault_pub, m.DriverFault(timestamp=m.now(), seq=next(self._seq["fault"]), robot=self.robot,
                                           code=code, message=message[:m.MAX_TEXT], state=state))

"""One robot in the service: its goal, the executor on every state message, commands out.

The inbox hands over states, Zenoh calls the invoke/cancel/list/status queryables and the
liveliness callback from its own threads; one lock per robot serialises them, and none of
them blocks. On each state during a goal the loop calls the same `Executor.step` as
`cascade eval` and publishes the command (joint velocities with a time-to-live, answering that
state's seq and carrying the gripper action; the gripper also on cmd/gripper whenever it
changes). The goal ends succeeded when the executor is done with the last subgoal,
aborted on the executor's verdict (Command.abort: a segment overran its time, the policy
diverged, ...), when the driver goes away or stops talking, canceled on request.

The loop records every state itself (the journal's subscriber leaves states to it): once the
command is out, the state and what the step published go to the log together, in that order,
each with its own time. Recording a state before stepping on it cost its round trip ~25 µs.
"""

import collections
import itertools
import math
import threading
import time
import uuid

import msgspec

from robots.errors import KinematicsError, ProtocolError
from robots.kinematics import ArmModel
from robots.protocol import keys
from robots.protocol import messages as m
from robots.protocol.description import ask_info
from robots.protocol.session import json_encoding
from service.config import ServiceConfig
from service.driver_settings import executor_config, silence, stalled, state_timeout
from service.executor import DONE, GRIPPING, MOVING, Executor, resumed_state
from service.goal import Goal, contact_note, executor_trace, goal_status, progress, same_observation
from service.observation import observation
from service.inbox import Received
from service.plausibility import Throttle, arm_model, check as check_state
from service.refusals import Refused, check_reachable, check_ready, check_start, load_skill, refused_states
from service import robot_queries
from service.robot_status import robot_status
from skills.errors import SkillError

STATUS_EVERY_S = 0.5          # robot time between "running" updates within a segment
TICKS_KEPT = 10_000           # goal steps whose duration service/status summarises
ENDED_KEPT = 64               # ended goals whose last status a goals/<id>/status query still gets
INFO_RETRY_S = 1.0            # how often a live driver that has not described itself is asked again
STALL_MIN_S = 0.5             # the watchdog this late: the service itself stood still (SIGSTOP), not a busy CPU
STALL_MEMORY_S = 3.0          # ... and is blamed for an abort this long after (a lapsed 1 s lease, a reconnect)


class RobotLoop:
    def __init__(self, robot: str, session, catalog, config: ServiceConfig, journal, inbox):
        self.robot, self.session, self.catalog = robot, session, catalog
        self.model: ArmModel | None = None     # built from the driver's description, with it
        self.config, self.journal, self.inbox = config, journal, inbox
        self.goal: Goal | None = None
        self.ended: collections.OrderedDict[str, m.GoalStatus] = collections.OrderedDict()   # goal id -> last
        self.driver_alive = False
        self.driver_mode = "unknown"
        self.driver_info: m.DriverInfo | None = None
        self.driver_info_error = ""     # why the driver's description was refused, "" if it was not
        self.last_state_wall: float | None = None
        self._last_watchdog: float | None = None   # when the watchdog last ran: a long gap is the service's own
        self._stall = ("", -math.inf)              # the last such gap's reason, and when it was seen
        self.last_t: float | None = None
        self.rejected = 0
        self.rejected_reasons: collections.Counter = collections.Counter()
        self._rejected_before: collections.Counter = collections.Counter()   # ... of the drivers before this one
        self.clipped: collections.Counter = collections.Counter()   # limit name -> commands it changed
        self._rejections = Throttle()
        self.ticks: collections.deque = collections.deque(maxlen=TICKS_KEPT)   # s per goal step
        self._seqs = itertools.count(1)   # next() is atomic: queryables and the worker share it
        # The commands' sender: a driver takes commands from the one sender holding it, until that
        # sender releases it (a goal's end) or its liveliness token below goes (robots/admission.py).
        self.sender = str(session.info.zid())
        self._lock = threading.RLock()
        self._asking, self._next_ask = False, 0.0     # a driver/info query under way; when to ask again
        self._drivers = 0                             # liveliness declarations seen: whose info an answer is
        key = lambda topic: keys.robot_key(robot, topic)  # noqa: E731
        self._publishers = {topic: session.declare_publisher(key(topic), express=True)
                            for topic in (keys.CMD_JOINT_VELOCITY, keys.CMD_GRIPPER)}
        self._state_key = key(keys.STATE)
        self._declared = [
            *self._publishers.values(),
            inbox.subscribe(session, robot, key(keys.STATE)),
            session.liveliness().declare_subscriber(key(keys.DRIVER_ALIVE), self.on_driver_alive,
                                                    history=True),
            session.declare_subscriber(key(keys.DRIVER_FAULT), self.on_driver_fault),
            *robot_queries.declare(session, self),
            session.liveliness().declare_token(key(keys.SERVICE_ALIVE)),
            session.liveliness().declare_token(keys.sender_alive(robot, self.sender)),
        ]

    def close(self) -> None:
        with self._lock:
            if self.goal is not None:
                self._end("aborted", "SERVICE_STOPPING: the service is shutting down")
        for entity in reversed(self._declared):
            entity.undeclare()

    # -- inputs -------------------------------------------------------------------------------

    def handle_state(self, received: Received) -> None:
        """From the inbox (service/inbox.py, on whichever thread it hands states over): one
        state, start to end; then the state and everything published on it are recorded."""
        records = [(self._state_key, received.schema, received.payload, received.arrived_ns)]
        # Recorded under the lock: a goal invoked right after this step ended it must not get
        # this step's records in its file.
        with self._lock:
            try:
                self._handle_state(received.payload, records)
            finally:
                self.journal.record_many(self.robot, records)

    def record_dropped(self, received: Received) -> None:
        """A state the inbox dropped for a newer one: not acted on, but logged like the rest."""
        self.journal.record(self.robot, self._state_key, received.schema, received.payload, received.arrived_ns)

    def _handle_state(self, payload: bytes, records: list) -> None:
        try:
            state = m.decode(payload, m.RobotState)
        except ProtocolError as e:
            return self._reject(f"STATE_MALFORMED: {e}", records)
        goal = self.goal
        goal_t = None if goal is None else goal.answered[0].t if goal.answered else -math.inf
        reason = check_state(state, self.model, self.driver_info, goal_t)
        if reason:
            self._reject(reason, records)
            if goal is not None:
                self.driver_mode = state.mode
                self._end("aborted", f"{reason}; the robot's state cannot be trusted", state.seq, records)
            return
        self.driver_mode, self.last_state_wall = state.mode, time.monotonic()
        self.last_t = state.t
        if self.goal is not None:
            started = time.perf_counter()
            self._step(self.goal, state, records)
            self.ticks.append(time.perf_counter() - started)

    def _reject(self, reason: str, records: list) -> None:
        """Count a refused state under its code; log it, a few times a second at most."""
        code = reason.partition(":")[0]
        self.rejected += 1
        self.rejected_reasons[code] += 1
        held = self._rejections.admit(code, time.monotonic())
        if held is not None:
            more = f" ({held} more like it since the last report)" if held else ""
            self._log(m.LOG_WARNING, f"rejected a state: {reason}{more}", records)

    def on_driver_alive(self, sample) -> None:
        alive = sample.kind != sample.kind.DELETE
        with self._lock:
            blame = self._stalled(time.monotonic())      # judged on the timeout of the driver it knew
            # A new driver (or none) until its first state says otherwise: the dead one's last
            # mode and state time must not admit a goal, nor time one out at once. A goal does
            # not outlive the driver it ran on: declared again, the token is another driver's
            # (its description unknown, its states refused), and nothing would time the goal out.
            self.driver_alive, self.driver_info, self.driver_info_error, self.model = alive, None, "", None
            self.driver_mode, self.last_state_wall = "unknown", None
            self._drivers += 1
            self._rejected_before = collections.Counter(self.rejected_reasons)   # the earlier driver's
            if self.goal is not None:
                self._end("aborted", blame or (
                    "DRIVER_UNAVAILABLE: the driver's liveliness token is gone" if not alive else
                    "DRIVER_UNAVAILABLE: a driver declared itself anew during the goal (restarted?)"))
        if alive:
            self._ask_driver_info()

    def on_driver_fault(self, sample) -> None:
        """A hardware fault (the arm stopped itself: a reflex, a lost connection) ends the goal
        with its reason at once, before the next state says the driver is inactive."""
        try:
            fault = m.decode(sample.payload.to_bytes(), m.DriverFault)
        except ProtocolError:
            return      # the journal logs what arrived; a malformed fault changes nothing here
        if fault.code == "HARDWARE_FAULT":
            with self._lock:
                self.driver_mode = "inactive"      # so the driver is, until recovered (its states may have stopped)
                if self.goal is not None:
                    self._end("aborted", f"HARDWARE_FAULT: {fault.message}")

    def _ask_driver_info(self) -> None:
        """Query driver/info from a thread (a query must not run inside a Zenoh callback); the
        watchdog asks again every INFO_RETRY_S while a live driver has not answered."""
        with self._lock:
            if self._asking:
                return
            self._asking, self._next_ask = True, time.monotonic() + INFO_RETRY_S
        threading.Thread(target=self._fetch_driver_info, daemon=True).start()

    def _fetch_driver_info(self) -> None:
        """The driver's arm (URDF, limits), rate and sensor noise: the model, the IK period and
        the estimator of every goal. An answer that comes after another driver declared itself
        is the earlier driver's, and is dropped (the watchdog asks the new one)."""
        asked_of = self._drivers
        try:
            info, why = ask_info(self.session, self.robot, timeout=5.0)
            if info is None and why.startswith("a description"):
                self._log(m.LOG_WARNING, f"rejected the driver's info: {why}")
            if info is not None and asked_of == self._drivers:
                self.take_driver_info(info)
        finally:
            with self._lock:
                self._asking = False

    def take_driver_info(self, info: m.DriverInfo) -> str:
        """Install the driver's description and the arm model built from its URDF, if the service
        can act on them; "" or why not. Whatever arm the driver is, the same service drives it."""
        model, wrong = arm_model(info)
        with self._lock:
            self.driver_info, self.driver_info_error, self.model = (None, wrong, None) if wrong else (info, "", model)
        if wrong:
            self._log(m.LOG_ERROR, f"refused the driver's description ({info.driver}): {wrong}; no goal will run")
        return wrong

    def watchdog(self, now: float) -> None:
        """Called by the service a few times a second: silence from the driver aborts the goal."""
        with self._lock:
            if self.driver_alive and self.driver_info is None and not self.driver_info_error and now >= self._next_ask:
                self._ask_driver_info()
            blame, self._last_watchdog = self._stalled(now), now
            if self.goal is None or self.last_state_wall is None:
                return
            silent, limit = now - self.last_state_wall, self._state_timeout()
            if silent > limit:
                self._end("aborted", blame or f"DRIVER_UNAVAILABLE: no state from the driver for {silent:.3f} s "
                                              f"(the state timeout is {limit:g} s)")

    def silence(self, now: float) -> str:
        return silence(self.last_state_wall, now, self._state_timeout())

    def _state_timeout(self) -> float:
        return state_timeout(self.config.limits.state_timeout_s, self.driver_info)

    def _stalled(self, now: float) -> str:
        """Why the service itself stood still, seen now or within STALL_MEMORY_S: a state queued
        while it stood may reach it first, and the silence or lapsed session it caused ends the
        goal a moment later."""
        reason = stalled(self._last_watchdog, now, max(self._state_timeout(), STALL_MIN_S))
        if reason:
            self._stall = (reason, now)
        return self._stall[0] if now - self._stall[1] <= STALL_MEMORY_S else ""

    # -- what the queryables ask (service/robot_queries.py) ----------------------------------

    def invoke(self, skill: str, version: int = 0, start_segment: int = 0) -> m.GoalAccepted:
        cascade = load_skill(self.catalog, skill, version)
        if self.config.log.required:    # asked before taking the lock: the probe touches the disk
            unwritable = self.journal.probe(self.robot)
            if unwritable:
                raise Refused("LOG_UNAVAILABLE", f"log.required is set: {unwritable}")
        with self._lock:
            check_ready(self.robot, self.goal, self.driver_alive, self.driver_info, self.driver_info_error,
                        self.driver_mode, self.silence(time.monotonic()),
                        refused_states(self.rejected_reasons - self._rejected_before))
            check_start(skill, cascade, start_segment)
            try:
                settings = executor_config(self.config.limits, self.driver_info)
                executor = Executor(cascade, self.model, settings)
            except (SkillError, KinematicsError) as e:
                raise Refused("INVALID_ARGUMENT", str(e)) from None
            check_reachable(skill, cascade, start_segment, settings.workspace)
            if start_segment:
                executor.state = resumed_state(cascade, start_segment)
            goal = Goal(uuid.uuid4().hex[:12], skill, cascade.version or 0, executor, len(cascade.segments),
                        segment=start_segment, steps=[0] * len(cascade.segments))
            self.goal = goal
            self.journal.goal_started(self.robot, goal, m.GoalConfig(
                timestamp=m.now(), seq=self.next_seq(), robot=self.robot, goal_id=goal.id, skill=skill,
                version=goal.version, executor=msgspec.to_builtins(settings), start_segment=start_segment,
                # the mode as the goal starts (active), not as it was when the driver described itself
                driver=msgspec.structs.replace(self.driver_info, mode=self.driver_mode),
                manifest_sha256=cascade.manifest.get("manifest_sha256", "")))
            self._publish_status(goal)
            return m.GoalAccepted(goal_id=goal.id, skill=goal.skill, version=goal.version)

    def cancel(self, goal_id: str, by: str = "") -> m.GoalAccepted | None:
        """Cancel the running goal if it is `goal_id`, saying `by` whom; None if it is not this robot's."""
        with self._lock:
            if self.goal is None or self.goal.id != goal_id:
                return None
            goal = self.goal
            self._end("canceled", "canceled on request" + (f" by {by}" if by else ""))
        return m.GoalAccepted(goal_id=goal.id, skill=goal.skill, version=goal.version)

    def goal_status(self, goal_id: str) -> m.GoalStatus | None:
        """The running goal's status, an ended one's last; None for a goal this robot never ran."""
        with self._lock:
            goal = self.goal
            if goal is not None and goal.id == goal_id:
                return goal_status(goal, self.robot, self.next_seq(), self.last_t or 0.0)
            return self.ended.get(goal_id)

    def status(self) -> m.ServiceStatus:
        with self._lock:
            status = robot_status(self, self.next_seq())
        status.log_alarm, status.log_dropped = self.journal.health(self.robot)     # outside: it takes its own
        return status

    # -- the goal -----------------------------------------------------------------------------

    def _step(self, goal: Goal, state: m.RobotState, records: list) -> None:
        """`records` collects what to log once the step is over (see the module's docstring).

        A lockstep driver held after a reset republishes its unchanged state under a new seq
        until one is answered; stepping the executor again on the same observation would make
        the run differ from `cascade eval`'s, so it gets the previous answer again."""
        if goal.answered is not None and same_observation(goal.answered[0], state):
            again = msgspec.structs.replace(goal.answered[1], timestamp=m.now(), seq=self.next_seq(),
                                            state_seq=state.seq)
            self._publish(keys.CMD_JOINT_VELOCITY, again, records)
            return
        try:
            command = goal.executor.step(observation(state))
        except (SkillError, KinematicsError) as e:
            self._end("aborted", f"OBSERVATION_REFUSED: the executor refused the observation: {e}", state.seq, records)
            return
        except Exception as e:   # never leave a goal running on a step that failed
            self._end("aborted", f"EXECUTOR_FAILED: {type(e).__name__}: {e}", state.seq, records)
            return
        # Counted as `cascade eval` counts: the step belongs to the segment it started in.
        goal.steps[goal.segment] += 1
        self.clipped.update(command.clipped)
        switched = command.segment != goal.segment
        if switched:
            goal.segment, goal.last_status_t = command.segment, -math.inf
        if command.gripper != goal.gripper:
            goal.gripper = command.gripper
            self._publish(keys.CMD_GRIPPER, m.GripperCommand(timestamp=m.now(), seq=self.next_seq(),
                                                             command=command.gripper, sender=self.sender), records)
        answer = m.JointVelocityCommand(
            timestamp=m.now(), seq=self.next_seq(), velocity=command.qdot.tolist(),
            ttl_s=self.config.limits.command_ttl_s, state_seq=state.seq, gripper=command.gripper,
            sender=self.sender)
        self._publish(keys.CMD_JOINT_VELOCITY, answer, records)
        goal.answered = (state, answer)
        trace = executor_trace(goal, state, command, self.next_seq())
        records.append((keys.robot_key(self.robot, keys.EXECUTOR_TRACE), m.schema_name(m.ExecutorTrace),
                        m.encode(trace), time.time_ns()))
        goal.state, goal.progress = "running", progress(goal.executor)
        if command.phase != goal.phase or state.t - goal.last_status_t >= STATUS_EVERY_S:
            if command.phase == GRIPPING and goal.phase == MOVING and (note := contact_note(goal, command)):
                self._log(m.LOG_INFO, note, records)
            goal.phase, goal.last_status_t = command.phase, state.t
            self._publish_status(goal, records)
        if command.phase == DONE:
            self._end("succeeded", "", state.seq, records)
        elif command.abort:       # the executor's verdict: a segment timeout, divergence, ...
            self._end("aborted", command.abort, state.seq, records)

    def _end(self, outcome: str, reason: str, state_seq: int = -1, records: list | None = None) -> None:
        """Stop the arm (a zero command, answering the last state in lockstep) and finish the goal."""
        goal, self.goal = self.goal, None
        stop = m.JointVelocityCommand(timestamp=m.now(), seq=self.next_seq(),
                                      velocity=[0.0] * goal.executor.plan.model.nq,
                                      ttl_s=self.config.limits.command_ttl_s, state_seq=state_seq, sender=self.sender,
                                      release=True)
        self._publish(keys.CMD_JOINT_VELOCITY, stop, records)
        goal.state, goal.reason = outcome, reason
        if outcome == "succeeded":
            goal.progress = 1.0
        self._publish_status(goal, records)
        if reason:
            self._log(m.LOG_ERROR if outcome == "aborted" else m.LOG_INFO, f"goal {goal.id} {outcome}: {reason}", records)
        self.journal.goal_ended(self.robot, goal)

    def _publish_status(self, goal: Goal, records: list | None = None) -> None:
        status = goal_status(goal, self.robot, self.next_seq(), self.last_t or 0.0)
        if status.state in m.TERMINAL:
            self.ended[goal.id] = status
            while len(self.ended) > ENDED_KEPT:
                self.ended.popitem(last=False)
        self._publish(keys.goal_status(self.robot, goal.id), status, records)

    def _log(self, level: int, text: str, records: list | None = None) -> None:
        self._publish(keys.robot_key(self.robot, keys.LOG),
            m.Log(timestamp=m.now(), level=level, message=text[:m.MAX_TEXT], name=f"service/{self.robot}"), records)

    def _publish(self, topic_or_key: str, message, records: list | None = None) -> None:
        """Publish (on the robot's declared publishers where it has one) and record it, now or,
        during a step, into `records`. The journal hears only remote traffic, since delivering
        the service's own samples back to it cost as much as the executor step (~90 µs a tick)."""
        payload, encoding = m.encode(message), json_encoding(type(message))
        publisher = self._publishers.get(topic_or_key)
        if publisher is not None:
            key = keys.robot_key(self.robot, topic_or_key)
            publisher.put(payload, encoding=encoding)
        else:
            key = topic_or_key
            self.session.put(key, payload, encoding=encoding)
        record = (key, m.schema_name(type(message)), payload, time.time_ns())
        if records is None:
            self.journal.record(self.robot, *record)
        else:
            records.append(record)

    def next_seq(self) -> int:
        return next(self._seqs)


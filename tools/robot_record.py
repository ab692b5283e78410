"""`cascade record --from-robot R`: one robot's traffic over Zenoh into an MCAP file, as a
demonstration (skills/demo_mcap.py reads it back; `cascade train FILE.mcap` learns from it).

What goes in: the driver's description (a `driver/info` query, first), then everything published
on `cascade/v1/<R>/**` by others as it arrives: the driver's states (measured end-effector pose,
joints, gripper width, robot time), its status and faults, and the commands other senders give
it (`cmd/gripper`, and `cmd/joint_velocity` with its `gripper` field); plus, with `--script`,
the teacher's own commands as they go out. `--rate HZ` keeps at most HZ states per second of
robot time (commands are always kept: a gripper event must not be lost). The file is written
by the session-log recorder (service/recorder.py): JSON with JSON Schemas, opened in Foxglove
as is, readable up to the last ~50 ms after a kill -9 (`cascade log recover` rebuilds its index).

With `--script`, the scripted teacher (tools/teach.py) holds the robot as a command sender does
(robots/admission.py): a liveliness token at `keys.sender_alive(R, sender)`, commands with that
`sender`, seq rising, stamped now, answering each state of a lockstep driver (`state_seq`) and
sent at most TEACH_RATE_HZ otherwise; at the end one last zero command lets the robot go. The arm
model comes from the driver's description (service/plausibility.py checks it), so nothing here
assumes a Panda.

Nothing here reads a clock for the teaching: robot time comes in the states. The wall clock only
ends the recording (`--duration`) and stamps the log.
"""

import itertools
import json
import math
import os
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import msgspec
import numpy as np
import zenoh

from robots.errors import ProtocolError
from robots.protocol import keys
from robots.protocol import messages as m
from robots.protocol.description import ask_info, ee_pose_of
from robots.protocol.session import put, schema_of
from service.plausibility import arm_model
from service.recorder import LogUnwritable, Recorder, create_new
from skills.errors import SkillError
from skills.files import free_name
from tools.teach import Teacher, TeachFailed, TeachScript

TEACH_RATE_HZ = 100.0       # the teacher's commands to a realtime or hardware driver, at most
TEACH_TTL_S = 0.2           # each command holds this long after arrival; then the driver stops the arm
STATE_SILENCE_S = 5.0       # a recording with no state for this long fails: the driver is gone
QUERY_TIMEOUT_S = 1.0
# What a recording holds of the robot's traffic (and the driver's description, asked for once).
RECORDED = (keys.STATE, keys.DRIVER_STATUS, keys.DRIVER_FAULT, keys.CMD_JOINT_VELOCITY, keys.CMD_GRIPPER, keys.LOG)
RELEASE_LINGER_S = 0.05     # the liveliness token outlives the last command by this much at least


class DriverUnavailable(SkillError):
    """No driver answers for the robot, or it cannot be taught (inactive, unusable description)."""

    code = "DriverUnavailable"


@dataclass(frozen=True)
class RecordSettings:
    robot: str
    out: Path
    duration_s: float | None = None     # None: until the script ends, or a signal
    rate_hz: float | None = None        # None: every state
    script: TeachScript | None = None
    script_path: str = ""
    force: bool = False
    wait_s: float = 10.0                # for the driver's description


@dataclass(frozen=True)
class RecordSummary:
    path: Path
    info: m.DriverInfo
    states: int                 # states recorded
    messages: int               # everything recorded
    gripper_changes: int        # changes of the gripper command seen (the driver's own and the teacher's)
    robot_time_s: float         # from the first recorded state to the last
    ended: str                  # why the recording ended


def driver_description(session, robot: str, wait_s: float, stop: threading.Event) -> m.DriverInfo:
    """The driver's `driver/info`, asked again until it answers; DriverUnavailable after `wait_s`."""
    key = keys.robot_key(robot, keys.DRIVER_INFO)
    deadline, why = time.monotonic() + wait_s, "nothing answered"
    while not stop.is_set():
        info, why = ask_info(session, robot, QUERY_TIMEOUT_S)
        if info is not None:
            return info
        if time.monotonic() >= deadline:
            break
        stop.wait(0.2)
    if stop.is_set():
        raise DriverUnavailable(f"stopped before the driver of robot {robot!r} answered on {key}")
    raise DriverUnavailable(f"no driver description for robot {robot!r} on {key} within {wait_s:g} s ({why}): "
                            f"is its driver (`cascade sim --robot {robot}`, `cascade driver --robot {robot} --kind "
                            "...`) running and connected to the same router (--connect)?")


class RobotRecording:
    """Records what arrives on the robot's tree; hands the newest state to whoever waits for one."""

    def __init__(self, session, robot: str, recorder: Recorder, rate_hz: float | None, sender: str = ""):
        self.recorder, self.sender = recorder, sender
        self.min_dt = 1.0 / rate_hz if rate_hz else 0.0
        self.state_key = keys.robot_key(robot, keys.STATE)
        self._command_keys = {keys.robot_key(robot, keys.CMD_GRIPPER): m.GripperCommand,
                              keys.robot_key(robot, keys.CMD_JOINT_VELOCITY): m.JointVelocityCommand}
        self._fault_key = keys.robot_key(robot, keys.DRIVER_FAULT)
        self._cond = threading.Condition()
        self.newest: m.RobotState | None = None
        self.newest_at = time.monotonic()   # when it came (from the start, before the first)
        self.states = self.messages = self.gripper_changes = 0
        self.first_t = self.last_t = None
        self.failure: LogUnwritable | None = None
        self.refused = ""                   # the driver's last refusal of this sender's commands
        self._gripper: float | None = None
        # Remote traffic only: what this process sends is recorded as it goes out (`sent`). Key by
        # key, not the robot's whole tree: a security profile's roles may subscribe to these alone
        # (a viewer to no command: its recording takes the gripper from the finger width).
        self._subscribers = [session.declare_subscriber(keys.robot_key(robot, topic), self._on_sample,
                                                        allowed_origin=zenoh.Locality.REMOTE)
                             for topic in RECORDED]

    def _on_sample(self, sample) -> None:
        key, payload = str(sample.key_expr), sample.payload.to_bytes()
        if key == self.state_key:
            try:
                state = m.decode(payload, m.RobotState)
            except ProtocolError:
                state = None                # recorded as it came; the demo reader says what is wrong
            if state is not None and not self._wanted(state):
                self._publish(state)
                return
            self._write(key, schema_of(sample), payload)
            if state is not None:
                self._publish(state, recorded=True)
            return
        cls = self._command_keys.get(key)
        if cls is not None:
            self._note_gripper(_gripper_of(payload, cls))
        elif key == self._fault_key and self.sender:
            try:
                fault = m.decode(payload, m.DriverFault)
                if repr(self.sender) in fault.message:
                    self.refused = f"{fault.code}: {fault.message}"
            except ProtocolError:
                pass
        self._write(key, schema_of(sample), payload)

    def _wanted(self, state: m.RobotState) -> bool:
        """--rate: a state at least 1/rate of robot time after the last one kept (or time went back)."""
        return not self.min_dt or self.last_t is None or not (self.last_t <= state.t < self.last_t + self.min_dt - 1e-9)

    def _publish(self, state: m.RobotState, recorded: bool = False) -> None:
        with self._cond:
            if recorded:
                self.states += 1
                self.first_t = state.t if self.first_t is None else self.first_t
                self.last_t = state.t
            self.newest, self.newest_at = state, time.monotonic()
            self._cond.notify_all()

    def _note_gripper(self, value: float | None) -> None:
        """Count the changes of the gripper command (a driver starts open: a first close counts)."""
        if value is None:
            return
        with self._cond:      # Zenoh's threads and the teacher's
            if value != (-1.0 if self._gripper is None else self._gripper):
                self.gripper_changes += 1
            self._gripper = value

    def _write(self, key: str, schema_name: str, payload: bytes, message=None) -> None:
        """Append one message (`message`: a protocol message of our own instead of `payload`)."""
        if self.failure is not None:
            return
        try:
            if message is None:
                self.recorder.write(key, schema_name, payload, time.time_ns())
            else:
                self.recorder.write_message(key, message, time.time_ns())
            with self._cond:
                self.messages += 1
        except LogUnwritable as e:
            with self._cond:
                self.failure = e
                self._cond.notify_all()

    def sent(self, key: str, message) -> None:
        """Record a message this process published (the teacher's commands)."""
        if isinstance(message, (m.GripperCommand, m.JointVelocityCommand)):
            self._note_gripper(message.command if isinstance(message, m.GripperCommand) else message.gripper)
        self._write(key, "", b"", message)

    def next_state(self, after_seq: int, timeout: float) -> m.RobotState | None:
        """The newest state with a seq other than `after_seq` (None after `timeout` s)."""
        with self._cond:
            self._cond.wait_for(lambda: self.failure is not None or
                                (self.newest is not None and self.newest.seq != after_seq), timeout)
            if self.failure is not None:
                raise self.failure
            state = self.newest
        return state if state is not None and state.seq != after_seq else None

    def close(self) -> None:
        for subscriber in self._subscribers:
            subscriber.undeclare()


def _gripper_of(payload: bytes, cls) -> float | None:
    try:
        cmd = m.decode(payload, cls)
    except ProtocolError:
        return None
    value = cmd.command if cls is m.GripperCommand else cmd.gripper
    return None if value is None else (1.0 if value > 0 else -1.0)


def record(session, settings: RecordSettings, stop: threading.Event) -> RecordSummary:
    """Record until `stop`, the duration, or the end of the script; the file is finished however it ends."""
    info = driver_description(session, settings.robot, settings.wait_s, stop)
    model = None
    if settings.script is not None:
        model, wrong = arm_model(info)
        if model is None:
            raise DriverUnavailable(f"robot {settings.robot}: the driver's description ({info.driver}) cannot be "
                                    f"used to move it: {wrong}")
    sender = f"record-{session.info.zid()}"[:64]
    # --force over an existing recording: the new one is written beside it and replaces it only once
    # it is whole, so a teach that fails does not cost the good recording that was there. A new one is
    # written under its name, where it can be watched, and moved aside if it fails (_put_in_place).
    writing = settings.out.with_name(f".{settings.out.stem}.{os.getpid()}.partial{settings.out.suffix}") \
        if settings.force and settings.out.exists() else settings.out
    recorder = Recorder(writing, metadata=_metadata(settings, info), opener=create_new)
    ended, failure = "", None
    try:
        recorder.write_message(keys.robot_key(settings.robot, keys.DRIVER_INFO), info, time.time_ns())
        recording = RobotRecording(session, settings.robot, recorder, settings.rate_hz, sender)
    except BaseException:
        recorder.close()
        raise
    try:
        try:
            if settings.script is None:
                ended = _listen(recording, settings, info, stop)
            else:
                ended = _teach(session, recording, settings, info, model, sender, stop)
        except (TeachFailed, DriverUnavailable, LogUnwritable) as e:
            failure, ended = e, "failed (see the error below)"
        finally:
            recording.close()
    finally:
        recorder.close()
    kept = _put_in_place(writing, settings.out, whole=failure is None and recording.states > 0)
    summary = RecordSummary(kept, info, recording.states, recording.messages + 1, recording.gripper_changes,
                            (recording.last_t or 0.0) - (recording.first_t or 0.0), ended)
    if failure is not None:
        print(f"{render(summary)}\nrecording kept, up to the failure: {kept}", file=sys.stderr)
        raise failure
    if not recording.states:
        raise DriverUnavailable(f"robot {settings.robot}: no state arrived while recording ({ended}); "
                                f"{kept} holds the driver's description only")
    return summary


def _put_in_place(writing: Path, out: Path, whole: bool) -> Path:
    """Where the recording is now: `out`, or beside it as <name>.incomplete.mcap when it failed, so
    that a failed teach is never trained as if it were whole (and an earlier recording under --force stays)."""
    kept = out if whole else free_name(out.with_name(f"{out.stem}.incomplete{out.suffix}"))
    if writing != kept:
        os.replace(writing, kept)
    return kept


def _listen(recording: RobotRecording, settings: RecordSettings, info: m.DriverInfo, stop: threading.Event) -> str:
    if info.stepping == "lockstep":
        print(f"note: {settings.robot} is a lockstep driver: it moves only while a controller answers its states "
              "(--script, or a goal of the service)", file=sys.stderr, flush=True)
    deadline = math.inf if settings.duration_s is None else time.monotonic() + settings.duration_s
    while not stop.wait(min(0.1, max(deadline - time.monotonic(), 0.0))):
        if recording.failure is not None:
            raise recording.failure
        if time.monotonic() >= deadline:
            return f"--duration {settings.duration_s:g} s"
        if time.monotonic() - recording.newest_at > STATE_SILENCE_S:     # a paused driver still publishes
            raise DriverUnavailable(f"robot {settings.robot}: no state for {STATE_SILENCE_S:g} s while recording: "
                                    "the driver is gone")
    return "stopped (signal)"


def _teach(session, recording: RobotRecording, settings: RecordSettings, info: m.DriverInfo, model, sender: str,
           stop: threading.Event) -> str:
    robot, key = settings.robot, keys.robot_key(settings.robot, keys.CMD_JOINT_VELOCITY)
    lockstep = info.stepping == "lockstep"
    teacher = Teacher(settings.script, model, 1.0 / info.rate_hz)
    seqs = itertools.count(1)
    token = session.liveliness().declare_token(keys.sender_alive(robot, sender))
    deadline = math.inf if settings.duration_s is None else time.monotonic() + settings.duration_s
    last_seq, last_answer_t, last_state, gripper = -1, -math.inf, None, None
    try:
        first = recording.next_state(-1, settings.wait_s)
        if first is None:
            raise DriverUnavailable(f"robot {robot}: the driver describes itself but sent no state within "
                                    f"{settings.wait_s:g} s")
        if first.mode != "active":
            raise DriverUnavailable(f"robot {robot}: the driver is {first.mode}; the script moves an active driver "
                                    "only (start it without --inactive, or ask driver/mode to activate it)")
        silent_since = time.monotonic()
        while not stop.is_set():
            if time.monotonic() >= deadline:
                return f"--duration {settings.duration_s:g} s (the script was cut short at waypoint {teacher.index})"
            state = recording.next_state(last_seq, 0.1)
            if state is None:
                if time.monotonic() - silent_since > STATE_SILENCE_S:
                    raise DriverUnavailable(f"robot {robot}: no state for {STATE_SILENCE_S:g} s while teaching")
                continue
            silent_since, last_seq, last_state = time.monotonic(), state.seq, state
            if not lockstep and state.t < last_answer_t + 1.0 / TEACH_RATE_HZ - 1e-9:
                continue
            try:
                step = teacher.step(state.t, state.joints.position, *ee_pose_of(state))
            except TeachFailed as e:
                refused = f"; the driver refused the commands: {recording.refused}" if recording.refused else ""
                raise TeachFailed(f"{e}{refused}") from None
            gripper, last_answer_t = step.gripper, state.t
            _send(session, recording, key, step.qdot, next(seqs), sender, gripper,
                  state.seq if lockstep else -1, release=step.done)
            if step.done:
                return f"the script's {len(settings.script.waypoints)} waypoints done"
        return f"stopped (signal) at waypoint {teacher.index}"
    finally:
        if last_state is not None:
            if teacher.phase != "done":       # let the robot go, at rest
                _send(session, recording, key, np.zeros(model.nq), next(seqs), sender, gripper,
                      last_state.seq if lockstep else -1, release=True)
            # The token's end and the last command take different paths to the driver: a token
            # gone first would make the driver refuse the release (NOT_HOLDER).
            time.sleep(min(max(RELEASE_LINGER_S, 2.0 / info.rate_hz), 0.5))
        token.undeclare()


def _send(session, recording, key, qdot, seq, sender, gripper, state_seq, release) -> None:
    cmd = m.JointVelocityCommand(timestamp=m.now(), seq=seq, velocity=[float(v) for v in qdot], ttl_s=TEACH_TTL_S,
                                 state_seq=state_seq, gripper=gripper, sender=sender, release=release)
    put(session, key, cmd)
    recording.sent(key, cmd)


def _metadata(settings: RecordSettings, info: m.DriverInfo) -> dict:
    """The effective settings, into the file's "session" metadata record."""
    return {"recorder": "cascade record --from-robot", "robot": settings.robot, "driver": info.driver,
            "stepping": info.stepping, "rate_hz": f"{info.rate_hz:g}", "ee_frame": info.ee_frame,
            "joints": ",".join(info.joint_names),
            "record_rate_hz": f"{settings.rate_hz:g}" if settings.rate_hz else "every state",
            "duration_s": f"{settings.duration_s:g}" if settings.duration_s else "until stopped",
            "script": settings.script_path,
            "teach": json.dumps(msgspec.to_builtins(settings.script)) if settings.script else ""}


def render(s: RecordSummary) -> str:
    i = s.info
    return (f"recorded {i.robot} ({i.driver}, {i.stepping} at {i.rate_hz:g} Hz, {len(i.joint_names)} joints, "
            f"ee frame {i.ee_frame}): {s.states} states over {s.robot_time_s:.2f} s of robot time, "
            f"{s.gripper_changes} gripper actions, {s.messages} messages; ended: {s.ended}")

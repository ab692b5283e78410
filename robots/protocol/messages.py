"""Wire messages: msgspec structs, JSON on the wire, a schema name per type.

Every message has `timestamp` (the sender's wall clock, Foxglove's {sec, nsec}) and `seq`.
Decoding validates types, lengths, ranges and finiteness (JSON has no NaN or Inf; a NaN that a
sender let through arrives as null and is rejected), and unknown fields are refused: a
message is taken whole or not at all. `encode` checks its own output the same way, so nothing
leaves that a receiver would reject. Foxglove's shapes are used where one exists (Time, Pose,
PoseInFrame, Log) so an MCAP of the traffic opens in Foxglove as is.
"""

import json
import time
from typing import Annotated, Literal

import msgspec

from robots.errors import ProtocolError

MAX_BYTES = 64 * 1024
MAX_URDF_BYTES = 1024 * 1024        # a driver's description carries its URDF's text
_Seq = Annotated[int, msgspec.Meta(ge=0)]
_Joints = Annotated[list[float], msgspec.Meta(min_length=1, max_length=32)]
_Vector = Annotated[list[float], msgspec.Meta(min_length=3, max_length=3)]
MAX_TEXT = 4096                  # characters of any text field (a reason, a message)
MAX_CANCEL_BY = 128              # characters of who a cancel says it comes from, no control characters
_Text = Annotated[str, msgspec.Meta(max_length=MAX_TEXT)]
_Name = Annotated[str, msgspec.Meta(max_length=64)]
Mode = Literal["unconfigured", "inactive", "active"]
GoalState = Literal["accepted", "running", "succeeded", "aborted", "canceled"]
TERMINAL: tuple[GoalState, ...] = ("succeeded", "aborted", "canceled")   # a goal in these has ended


class _Message(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    pass


class Time(msgspec.Struct, forbid_unknown_fields=True):
    sec: Annotated[int, msgspec.Meta(ge=0)]
    nsec: Annotated[int, msgspec.Meta(ge=0, lt=1_000_000_000)]


def now() -> Time:
    ns = time.time_ns()
    return Time(ns // 1_000_000_000, ns % 1_000_000_000)


class Vector3(msgspec.Struct, forbid_unknown_fields=True):
    x: float
    y: float
    z: float


class Quaternion(msgspec.Struct, forbid_unknown_fields=True):
    x: float
    y: float
    z: float
    w: float


class Pose(msgspec.Struct, forbid_unknown_fields=True):
    position: Vector3
    orientation: Quaternion


class PoseInFrame(msgspec.Struct, forbid_unknown_fields=True):
    timestamp: Time
    frame_id: _Name
    pose: Pose


class JointStates(msgspec.Struct, forbid_unknown_fields=True):
    name: list[_Name]
    position: _Joints
    velocity: _Joints


class RobotState(_Message):
    """driver -> `state`: what the robot measured at robot time `t` (s; sim time in simulation)."""

    timestamp: Time
    seq: _Seq
    t: Annotated[float, msgspec.Meta(ge=0)]
    joints: JointStates
    ee_pose: PoseInFrame            # measured end-effector pose: noisy when the sensor is
    gripper_width: Annotated[float, msgspec.Meta(ge=0, le=1)]
    mode: Mode


class JointVelocityCommand(_Message):
    """service -> `cmd/joint_velocity`; applied until `ttl_s` after arrival, then zero.

    The driver takes a command only if its `timestamp` is within its window of the driver's
    clock, its `seq` is above the last one taken from its `sender`, and that sender holds the
    robot (robots/admission.py)."""

    timestamp: Time
    seq: _Seq
    velocity: _Joints
    ttl_s: Annotated[float, msgspec.Meta(gt=0, le=1)]
    state_seq: Annotated[int, msgspec.Meta(ge=-1)] = -1   # the state this answers (lockstep)
    # Latched on arrival, as cmd/gripper is; None leaves the gripper as it is. Zenoh delivers
    # samples of different keys on different threads (measured: 1 in 3 pairs reordered), so
    # a cmd/gripper sent just before this command can arrive after it.
    gripper: Annotated[float, msgspec.Meta(ge=-1, le=1)] | None = None
    # Who sends it: the service's Zenoh session id, with a liveliness token at
    # keys.sender_alive(robot, sender). "" is one unnamed sender, as old senders are.
    sender: _Name = ""
    release: bool = False           # the sender is done: after this command another sender may take the robot


class GripperCommand(_Message):
    """Taken on the same conditions as a JointVelocityCommand."""

    timestamp: Time
    seq: _Seq
    command: Annotated[float, msgspec.Meta(ge=-1, le=1)]   # -1 open, +1 close
    sender: _Name = ""


class DriverInfo(_Message):
    timestamp: Time
    seq: _Seq
    robot: _Name
    driver: _Name                   # e.g. "pybullet-panda", "mock", "franka"
    joint_names: list[_Name]
    q_min: _Joints
    q_max: _Joints
    v_max: _Joints
    rate_hz: Annotated[float, msgspec.Meta(gt=0)]
    stepping: Literal["realtime", "lockstep", "hardware"]
    urdf: Annotated[str, msgspec.Meta(max_length=MAX_URDF_BYTES)]   # the URDF's XML text
    urdf_sha256: _Name
    ee_frame: _Name                 # the URDF frame whose pose `state.ee_pose` reports
    mode: Mode
    position_sigma: Annotated[float, msgspec.Meta(ge=0)] = 0.0   # m: the ee position sensor's noise
    a_max: list[Annotated[float, msgspec.Meta(gt=0)]] = msgspec.field(default_factory=list)   # rad/s^2; [] unknown
    j_max: list[Annotated[float, msgspec.Meta(gt=0)]] = msgspec.field(default_factory=list)   # rad/s^3; [] unknown
    q_rest: list[float] = msgspec.field(default_factory=list)   # the IK's preferred posture; [] mid-range
    fault: _Text = ""               # a hardware fault not yet recovered from
    grasp_sensing: bool = True      # the width tells a held object from an empty hand (GRASP_EMPTY)


class ModeRequest(_Message):
    """`driver/mode` query payload; an empty transition asks for the mode without changing it."""

    transition: Literal["", "configure", "activate", "deactivate", "recover"] = ""


class DriverStatus(_Message):
    timestamp: Time
    seq: _Seq
    robot: _Name
    mode: Mode
    ok: bool
    message: _Text = ""
    commands: _Seq = 0              # joint-velocity commands applied so far
    expired: _Seq = 0               # times a command's time-to-live ran out
    refused: dict[_Name, _Seq] = msgspec.field(default_factory=dict)   # fault code -> commands refused
    limited: dict[_Name, _Seq] = msgspec.field(default_factory=dict)   # v_max/a_max/j_max -> writes it changed
    holder: _Name | None = None     # the sender holding the robot; None: free for the next one
    fault: _Text = ""               # a hardware fault's reason until an operator's `recover`; "" none


class DriverFault(_Message):
    timestamp: Time
    seq: _Seq
    robot: _Name
    code: _Name
    message: _Text
    state: RobotState | None = None     # HARDWARE_FAULT: the last state read before it


class InvokeRequest(_Message):
    version: Annotated[int, msgspec.Meta(ge=0)] = 0        # 0: the newest stored version
    start_segment: Annotated[int, msgspec.Meta(ge=0)] = 0  # resume a cascade at segment k (evaluation resets)


class CancelRequest(_Message):
    """`goals/<id>/cancel` query payload (none: the defaults): who asks, in their own words (e.g.
    "alice@lab-pc pid 4242"); the goal's end says it, so a log tells who stopped a goal."""

    by: Annotated[str, msgspec.Meta(max_length=MAX_CANCEL_BY, pattern=r"^[^\x00-\x1f\x7f]*$")] = ""


class SimReset(_Message):
    """`sim/reset` query payload: put the scene in the state the task's scripted demo had at
    `demo_state` (0: its start, k: after its k-th gripper action), as `cascade eval` resets do."""

    demo_state: Annotated[int, msgspec.Meta(ge=0)] = 0


class ErrorReply(_Message):
    code: Literal["NOT_FOUND", "INVALID_STATE", "DRIVER_UNAVAILABLE", "INVALID_ARGUMENT",
                  "ARTIFACT_CORRUPT", "LOG_UNAVAILABLE", "UNAVAILABLE", "INTERNAL"]
    message: _Text


class GoalAccepted(_Message):
    goal_id: _Name
    skill: _Name
    version: _Seq


class _AboutAGoal(_Message):
    timestamp: Time
    seq: _Seq
    robot: _Name
    goal_id: _Name
    skill: _Name
    version: _Seq


def segment_of(k: int, n: int) -> str:
    """"segment 1 of 0-2": segments are numbered from 0 everywhere, and "of 3" read as 1-based."""
    return f"segment {k} of 0-{n - 1}" if n else f"segment {k}"


class GoalStatus(_AboutAGoal):
    state: GoalState
    segment: _Seq = 0               # 0-based index of the segment being executed
    segments: _Seq = 0
    phase: _Name = ""
    progress: Annotated[float, msgspec.Meta(ge=0, le=1)] = 0.0   # within the segment
    reason: _Text = ""
    steps: list[_Seq] = []          # control steps spent in each segment so far
    t: Annotated[float, msgspec.Meta(ge=0)] = 0.0   # robot time of the last state the goal stepped on


class SkillInfo(msgspec.Struct, forbid_unknown_fields=True):
    name: _Name
    versions: list[int]
    method: _Name
    segments: _Seq


class SkillList(_Message):
    timestamp: Time
    seq: _Seq
    skills: list[SkillInfo]


class ServiceStatus(_Message):
    timestamp: Time
    seq: _Seq
    robot: _Name
    driver_alive: bool
    driver_mode: Mode | Literal["unknown"]
    goal_id: _Name = ""
    skill: _Name = ""
    state: _Name = "idle"
    tick_us_p50: Annotated[float, msgspec.Meta(ge=0)] = 0.0   # one state's handling, over the last ticks
    tick_us_p99: Annotated[float, msgspec.Meta(ge=0)] = 0.0
    dropped: _Seq = 0               # states superseded by a newer one before they were handled
    rejected: _Seq = 0              # states refused (malformed, implausible, stale); see rejected_reasons
    rejected_reasons: dict[_Name, _Seq] = msgspec.field(default_factory=dict)   # reason code -> count
    clipped: dict[_Name, _Seq] = msgspec.field(default_factory=dict)   # command-path limit -> times it clipped
    log_alarm: _Text = ""           # why the session log is not being written, "" while it is
    log_dropped: _Seq = 0           # records the log writer could not take (its queue was full)
    driver: _Name = ""              # the driver's kind and arm, from its description ("" until it arrives)
    arm: _Name = ""                 # e.g. "7 joints, ee fr3_ee"
    driver_refused: _Text = ""      # why the service refused the driver's description, "" if it did not
    ready: bool = False             # the driver is alive, described and active: a goal can start (if none runs)


class ExecutorTrace(_Message):
    """service -> log only: one executor decision (what `cascade replay --rerun` compares)."""

    timestamp: Time
    seq: _Seq
    goal_id: _Name
    state_seq: _Seq
    t: float
    segment: _Seq
    phase: _Name
    estimate: _Vector
    ee_velocity: _Vector
    qdot: _Joints
    gripper: float
    clipped: list[_Name] = msgspec.field(default_factory=list)   # the limits that changed this command
    abort: _Text = ""               # the executor's verdict, "" while the goal goes on


class GoalConfig(_AboutAGoal):
    """service -> log only: what a goal ran with, so `cascade replay --rerun` can run it again."""

    executor: dict                  # the ExecutorConfig, as msgspec.to_builtins wrote it
    start_segment: _Seq = 0
    driver: DriverInfo | None = None    # the arm it ran on (the rerun's kinematic model); None: a Panda
    manifest_sha256: Annotated[str, msgspec.Meta(max_length=64)] = ""   # the artifact that ran; "": not logged


class TaskReport(_Message):
    """A simulated driver's answer on `sim/task`: ground truth, for scoring, never for control."""

    timestamp: Time
    seq: _Seq
    robot: _Name
    task: _Name
    success: bool
    detail: _Text = ""


LOG_DEBUG, LOG_INFO, LOG_WARNING, LOG_ERROR, LOG_FATAL = 1, 2, 3, 4, 5     # Log.level, foxglove.Log's


class Log(_Message):
    """foxglove.Log; `level` one of LOG_DEBUG .. LOG_FATAL (1-5; 0 unknown)."""

    timestamp: Time
    level: Annotated[int, msgspec.Meta(ge=0, le=5)]
    message: _Text
    name: _Name
    file: _Name = ""
    line: _Seq = 0


SCHEMAS: dict[type, str] = {
    RobotState: "cascade.RobotState", JointVelocityCommand: "cascade.JointVelocityCommand",
    GripperCommand: "cascade.GripperCommand", DriverInfo: "cascade.DriverInfo",
    ModeRequest: "cascade.ModeRequest", DriverStatus: "cascade.DriverStatus",
    DriverFault: "cascade.DriverFault", InvokeRequest: "cascade.InvokeRequest", CancelRequest: "cascade.CancelRequest",
    ErrorReply: "cascade.ErrorReply", GoalAccepted: "cascade.GoalAccepted",
    GoalStatus: "cascade.GoalStatus", SkillList: "cascade.SkillList",
    ServiceStatus: "cascade.ServiceStatus", ExecutorTrace: "cascade.ExecutorTrace",
    GoalConfig: "cascade.GoalConfig", TaskReport: "cascade.TaskReport", SimReset: "cascade.SimReset",
    PoseInFrame: "foxglove.PoseInFrame", Log: "foxglove.Log",
}
BY_SCHEMA = {name: cls for cls, name in SCHEMAS.items()}
_ENCODER = msgspec.json.Encoder()
_DECODERS = {cls: msgspec.json.Decoder(cls) for cls in SCHEMAS}
_MAX_BYTES = {DriverInfo: MAX_URDF_BYTES + MAX_BYTES, GoalConfig: MAX_URDF_BYTES + MAX_BYTES}


def decode(payload: bytes, cls: type):
    """A `cls` message from JSON bytes, or ProtocolError saying what is wrong with it."""
    if cls not in _DECODERS:
        raise ProtocolError(f"{cls!r} is not a message of the protocol (robots.protocol.messages)")
    limit = _MAX_BYTES.get(cls, MAX_BYTES)
    if len(payload) > limit:
        raise ProtocolError(f"{SCHEMAS[cls]}: {len(payload)} bytes is over the {limit}-byte limit")
    try:
        return _DECODERS[cls].decode(payload)
    except (msgspec.ValidationError, msgspec.DecodeError) as e:
        raise ProtocolError(f"{SCHEMAS[cls]}: {e}") from None


def decode_request(payload, cls: type):
    """A query's payload (a ZBytes, bytes or None) as `cls`; no or blank payload: the defaults."""
    data = b"" if payload is None else payload if isinstance(payload, bytes) else payload.to_bytes()
    return decode(data, cls) if data.strip() else cls()


def encode(message) -> bytes:
    """JSON bytes of `message`; ProtocolError if a receiver would reject them (NaN, range, size)."""
    try:
        payload = _ENCODER.encode(message)
    except (TypeError, ValueError, OverflowError) as e:     # a field of no JSON type, an int of 4,300 digits
        raise ProtocolError(f"{type(message).__name__}: cannot be encoded ({e})") from None
    decode(payload, type(message))
    return payload


def schema_name(cls: type) -> str:
    return SCHEMAS[cls]


def json_schema(cls: type) -> bytes:
    """The JSON Schema of `cls`, for MCAP schema records (encoding "jsonschema")."""
    return json.dumps(msgspec.json.schema(cls)).encode()

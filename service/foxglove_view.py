"""Foxglove-native views of a robot's session: derived from its traffic, recorded next to it
(service/journal.py) and streamed live (service/foxglove_live.py).

The protocol topics are recorded as they are (JSON with JSON Schema, service/recorder.py). From
them this module derives the channels Foxglove's panels understand, with foxglove-sdk's
well-known schemas (protobuf, the descriptors that package ships; nothing is re-declared here):

  /<robot>/joint_states       foxglove.JointStates     the measured joints (RobotState.joints)
  /<robot>/tf                 foxglove.FrameTransforms world -> <robot>/<link> for every link, FK of
                                                       the measured joints (the driver's URDF)
  /<robot>/ee_pose            foxglove.PoseInFrame     the end effector (FK), world frame
  /<robot>/estimate           foxglove.Point3InFrame   the executor's estimate (ExecutorTrace.estimate)
  /<robot>/target             foxglove.Point3InFrame   the current segment's subgoal
  /<robot>/arm                foxglove.SceneUpdate     the arm as a line through its joints, with
                                                       the estimate and the target as spheres
  /<robot>/scene              foxglove.SceneUpdate     the cascade's subgoals, its demo path and
                                                       the path executed so far
  /<robot>/log                foxglove.Log             every goal's start and end (success too)
                                                       and what the robot's log topic says
  /<robot>/executor           JSON (cascade.ExecutorView)  segment, phase, gripper command and width
  /<robot>/robot_description  JSON std_msgs/String {"data": URDF}: the 3D panel's URDF layer,
                                                       source "topic", frame prefix "<robot>/"

A view is paced by robot time: at most `rate_hz` per second (the protocol topics keep every
message), the scene, whose executed path grows, every SCENE_S and when the segment changes.
Every derived message is stamped with its log time, so that transforms line up with playback.
`RobotView` is used by the journal's writer thread only: it never runs on the control path.
"""

import json
from typing import NamedTuple

import foxglove.messages as fm
import numpy as np
import pinocchio as pin

from robots.kinematics import ArmModel
from robots.protocol import messages as m

WORLD = "world"
SCENE_S = 0.5                  # robot seconds between scene updates (the executed path grows)
PATH_POINTS = 2000             # the executed path is thinned to at most this many points
DEMO_POINTS = 1000
_PROTOBUF = "protobuf"


class JsonSchema(NamedTuple):
    """A JSON channel's schema, shaped like foxglove.Schema (name, encoding, data)."""

    name: str
    encoding: str
    data: bytes


EXECUTOR_VIEW = JsonSchema("cascade.ExecutorView", "jsonschema", json.dumps({
    "type": "object", "properties": {
        "goal_id": {"type": "string"}, "t": {"type": "number"}, "segment": {"type": "integer"},
        "segments": {"type": "integer"}, "phase": {"type": "string"}, "gripper_command": {"type": "number"},
        "gripper_width": {"type": "number"}}}).encode())
ROBOT_DESCRIPTION = JsonSchema("std_msgs/String", "jsonschema", json.dumps({
    "type": "object", "properties": {"data": {"type": "string"}}}).encode())


class Out(NamedTuple):
    """One derived message: where it goes and its bytes."""

    topic: str
    schema: object              # foxglove.Schema or JsonSchema: .name, .encoding, .data
    encoding: str               # the message encoding: "protobuf" or "json"
    payload: bytes


def topic(robot: str, name: str) -> str:
    """The Foxglove channel `name` of `robot` (outside cascade/v1/**: replay never republishes it)."""
    return f"/{robot}/{name}"


def _stamp(ns: int) -> fm.Timestamp:
    return fm.Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


def _point(p) -> fm.Point3:
    return fm.Point3(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def _proto(name: str, message) -> Out:
    return Out(name, type(message).get_schema(), _PROTOBUF, message.encode())


_IDENTITY = fm.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
_ORIGIN = fm.Pose(position=fm.Vector3(x=0.0, y=0.0, z=0.0), orientation=_IDENTITY)
_LEVELS = {m.LOG_DEBUG: fm.LogLevel.Debug, m.LOG_INFO: fm.LogLevel.Info, m.LOG_WARNING: fm.LogLevel.Warning,
           m.LOG_ERROR: fm.LogLevel.Error, m.LOG_FATAL: fm.LogLevel.Fatal}
_END_LEVEL = {"succeeded": fm.LogLevel.Info, "canceled": fm.LogLevel.Warning, "aborted": fm.LogLevel.Error}


def _color(r: float, g: float, b: float, a: float = 1.0) -> fm.Color:
    return fm.Color(r=r, g=g, b=b, a=a)


class RobotView:
    """The Foxglove channels of one robot, fed its records in the order they were logged."""

    def __init__(self, robot: str, rate_hz: float):
        # 1e-6 to spare: a 200 Hz robot's t = k * 0.005 must give every 4th state at 50 Hz
        self.robot, self.period = robot, (1.0 - 1e-6) / rate_hz
        self.arm: ArmModel | None = None
        self._links: list[tuple[int, str]] = []
        self.subgoals: list[np.ndarray] = []
        self.demo: np.ndarray = np.zeros((0, 3))
        self.path: list[fm.Point3] = []     # made once each: a scene update reuses them
        self._static: list[fm.SceneEntity] = []   # subgoals and demo path, remade on a segment switch
        self._static_segment = -1
        self.goal_id = ""
        self.segments = 0
        self.trace: m.ExecutorTrace | None = None
        # A state's views wait for its decision (the trace logged right after it), so that the
        # estimate, segment and phase shown with a state are those computed from it.
        self._pending: tuple[m.RobotState, int] | None = None
        self.gripper_width = 0.0
        self.last_view_t = self.last_scene_t = -np.inf
        self.segment_shown = -1
        self.end_text = ""          # the end this view logged, which robot.py logs too when it has a reason

    # -- inputs -------------------------------------------------------------------------------

    def goal_started(self, goal, config: m.GoalConfig, log_ns: int) -> list[Out]:
        """A goal begins: its arm (the driver's URDF), its cascade (subgoals, demo path). A state
        still waiting for its decision is the last goal's tail, not this goal's: dropped."""
        self.goal_id, self.path, self.trace, self.end_text, self._pending = config.goal_id, [], None, "", None
        self.last_view_t = self.last_scene_t = -np.inf
        cascade = getattr(getattr(getattr(goal, "executor", None), "plan", None), "cascade", None)
        self.segments = len(cascade.segments) if cascade is not None else 0
        self.subgoals = [np.asarray(s.subgoal, dtype=float)[:3] for s in cascade.segments] if cascade else []
        demo = np.asarray(cascade.demo_positions, dtype=float)[:, :3] if cascade is not None else np.zeros((0, 3))
        self.demo = demo[:: max(1, len(demo) // DEMO_POINTS)] if len(demo) else demo
        self.segment_shown, self._static = config.start_segment, []
        out = []
        if config.driver is not None:
            self.arm = ArmModel.of(config.driver)
            model = self.arm.model
            self._links = [(i, f"{self.robot}/{f.name}") for i, f in enumerate(model.frames)
                           if f.type == pin.FrameType.BODY]
            out.append(Out(topic(self.robot, "robot_description"), ROBOT_DESCRIPTION, "json",
                           json.dumps({"data": config.driver.urdf}).encode()))
        out.append(self._log(log_ns, fm.LogLevel.Info, f"goal {config.goal_id} started: {config.skill} "
                             f"v{config.version} on {self.robot}, from {m.segment_of(config.start_segment, self.segments)}"))
        out.extend(self._scene(log_ns))
        return out

    def record(self, schema_name: str, payload: bytes, log_ns: int, state: m.RobotState | None = None) -> list[Out]:
        """What one logged record adds to the views (`state`: the record's RobotState if the
        caller decoded it already). Malformed payloads raise ProtocolError."""
        if schema_name == "cascade.RobotState":
            out = self._flush()                      # a state no decision answered: shown as it was
            self._pending = (state or m.decode(payload, m.RobotState), log_ns)
            return out
        if schema_name == "cascade.ExecutorTrace":
            self.trace = m.decode(payload, m.ExecutorTrace)
            return self._flush() if self._pending and self._pending[0].seq == self.trace.state_seq else []
        if schema_name == "cascade.GoalStatus":
            return self._status(m.decode(payload, m.GoalStatus), log_ns)
        if schema_name == "foxglove.Log":
            log = m.decode(payload, m.Log)
            if log.message == self.end_text:
                return []             # the end of the goal, already logged from its status
            return [self._log(log_ns, _LEVELS.get(log.level, fm.LogLevel.Unknown), log.message, log.name)]
        return []

    # -- the views ----------------------------------------------------------------------------

    def _flush(self) -> list[Out]:
        if self._pending is None:
            return []
        (state, log_ns), self._pending = self._pending, None
        return self._state(state, log_ns)

    def _state(self, state: m.RobotState, log_ns: int) -> list[Out]:
        self.gripper_width = state.gripper_width
        if state.t - self.last_view_t < self.period or self.arm is None or len(state.joints.position) != self.arm.nq:
            return []
        self.last_view_t = state.t
        stamp = _stamp(log_ns)
        q = self.arm.check_q(state.joints.position)
        model, data = self.arm.model, self.arm.data
        pin.framesForwardKinematics(model, data, q)
        transforms, oMf = [], data.oMf
        for frame_id, child in self._links:
            x, y, z, qx, qy, qz, qw = pin.SE3ToXYZQUAT(oMf[frame_id]).tolist()
            transforms.append(fm.FrameTransform(
                timestamp=stamp, parent_frame_id=WORLD, child_frame_id=child,
                translation=fm.Vector3(x=x, y=y, z=z), rotation=fm.Quaternion(x=qx, y=qy, z=qz, w=qw)))
        ee_p, (ex, ey, ez, ew) = oMf[self.arm.ee_frame_id].translation.copy(), \
            pin.SE3ToXYZQUAT(oMf[self.arm.ee_frame_id]).tolist()[3:]
        self._extend_path(ee_p)
        names = state.joints.name if len(state.joints.name) == len(q) else self.arm.joint_names
        out = [
            _proto(topic(self.robot, "joint_states"), fm.JointStates(timestamp=stamp, joints=[
                fm.JointState(name=n, position=p, velocity=v)
                for n, p, v in zip(names, state.joints.position, state.joints.velocity)])),
            _proto(topic(self.robot, "tf"), fm.FrameTransforms(transforms=transforms)),
            _proto(topic(self.robot, "ee_pose"), fm.PoseInFrame(timestamp=stamp, frame_id=WORLD, pose=fm.Pose(
                position=_point_v(ee_p), orientation=fm.Quaternion(x=ex, y=ey, z=ez, w=ew)))),
        ]
        segment = self.trace.segment if self.trace is not None else self.segment_shown
        target = self.subgoals[min(segment, len(self.subgoals) - 1)] if self.subgoals else None
        if self.trace is not None:
            out.append(_proto(topic(self.robot, "estimate"), fm.Point3InFrame(
                timestamp=stamp, frame_id=WORLD, point=_point(self.trace.estimate))))
        if target is not None:
            out.append(_proto(topic(self.robot, "target"), fm.Point3InFrame(
                timestamp=stamp, frame_id=WORLD, point=_point(target))))
        out.append(self._arm(stamp, data, ee_p, target))
        out.append(Out(topic(self.robot, "executor"), EXECUTOR_VIEW, "json", json.dumps({
            "goal_id": self.goal_id, "t": state.t, "segment": segment, "segments": self.segments,
            "phase": self.trace.phase if self.trace is not None else "",
            "gripper_command": self.trace.gripper if self.trace is not None else 0.0,
            "gripper_width": state.gripper_width}).encode()))
        if segment != self.segment_shown or state.t - self.last_scene_t >= SCENE_S - 1e-6:
            self.segment_shown, self.last_scene_t = segment, state.t
            out.extend(self._scene(log_ns))
        return out

    def _extend_path(self, p: np.ndarray) -> None:
        self.path.append(_point(p))
        if len(self.path) > PATH_POINTS:
            self.path = self.path[::2]

    def _arm(self, stamp, data, ee_p, target) -> Out:
        joints = [data.oMi[j].translation for j in range(1, self.arm.model.njoints)]
        spheres = []
        if self.trace is not None:
            spheres.append(_sphere(self.trace.estimate, 0.02, _color(1.0, 0.6, 0.0)))
        if target is not None:
            spheres.append(_sphere(target, 0.03, _color(0.1, 0.9, 0.2, 0.8)))
        entity = fm.SceneEntity(
            timestamp=stamp, frame_id=WORLD, id=f"{self.robot}/arm", lines=[fm.LinePrimitive(
                type=fm.LinePrimitiveLineType.LineStrip, pose=_ORIGIN, thickness=0.02,
                points=[_point(p) for p in [np.zeros(3), *joints, ee_p]], color=_color(0.6, 0.6, 0.7))],
            spheres=spheres)
        return _proto(topic(self.robot, "arm"), fm.SceneUpdate(entities=[entity]))

    def _scene(self, log_ns: int) -> list[Out]:
        """The subgoals (the current one larger, green), the demo path and the executed path.
        Only the executed path is made anew each time (it is most of the cost: ~2 µs a point)."""
        stamp = _stamp(log_ns)
        if not self._static or self._static_segment != self.segment_shown:
            self._static, self._static_segment = self._static_entities(stamp), self.segment_shown
        entities = list(self._static)
        if len(self.path) >= 2:
            entities.append(fm.SceneEntity(timestamp=stamp, frame_id=WORLD, id=f"{self.robot}/executed", lines=[
                fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip, pose=_ORIGIN, thickness=4.0,
                                 scale_invariant=True, points=self.path, color=_color(1.0, 0.6, 0.0))]))
        if not self.subgoals and len(entities) == 1:
            return []
        return [_proto(topic(self.robot, "scene"), fm.SceneUpdate(entities=entities))]

    def _static_entities(self, stamp) -> list[fm.SceneEntity]:
        current = self.segment_shown
        subgoals = [_sphere(g, 0.035 if i == current else 0.025,
                            _color(0.1, 0.9, 0.2) if i == current else _color(0.2, 0.5, 1.0, 0.8))
                    for i, g in enumerate(self.subgoals)]
        labels = [fm.TextPrimitive(pose=_pose(g + np.array([0.0, 0.0, 0.04])), billboard=True, font_size=14.0,
                                   scale_invariant=True, color=_color(1, 1, 1), text=f"subgoal {i}")
                  for i, g in enumerate(self.subgoals)]
        entities = [fm.SceneEntity(timestamp=stamp, frame_id=WORLD, id=f"{self.robot}/subgoals",
                                   spheres=subgoals, texts=labels)]
        if len(self.demo) >= 2:
            entities.append(fm.SceneEntity(timestamp=stamp, frame_id=WORLD, id=f"{self.robot}/demo", lines=[
                fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip, pose=_ORIGIN, thickness=4.0,
                                 scale_invariant=True, points=[_point(p) for p in self.demo],
                                 color=_color(0.2, 0.5, 1.0, 0.6))]))
        return entities

    def _status(self, status: m.GoalStatus, log_ns: int) -> list[Out]:
        if status.state not in _END_LEVEL:
            return []
        self.end_text = f"goal {status.goal_id} {status.state}" + (f": {status.reason}" if status.reason else "")
        out = [self._log(log_ns, _END_LEVEL[status.state], self.end_text)]
        out.extend(self._scene(log_ns))
        return out

    def _log(self, log_ns: int, level, text: str, name: str = "") -> Out:
        return _proto(topic(self.robot, "log"), fm.Log(timestamp=_stamp(log_ns), level=level, message=text,
                                                       name=name or f"cascade/{self.robot}"))


def _point_v(p) -> fm.Vector3:
    return fm.Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def _pose(p) -> fm.Pose:
    return fm.Pose(position=_point_v(p), orientation=_IDENTITY)


def _sphere(p, size: float, color: fm.Color) -> fm.SpherePrimitive:
    return fm.SpherePrimitive(pose=_pose(p), size=fm.Vector3(x=size, y=size, z=size), color=color)

"""Foxglove-native session logs (issue 13) through the real journal: indexed files that mcap's
seeking reader (what Foxglove's indexed reader does) reads in full, a lockstep robot logged at
its own clock, the Foxglove channels beside the protocol topics, and the live WebSocket view."""

import base64
import json
import socket
import struct
import time

import msgspec
import pytest
from mcap.reader import NonSeekingReader, make_reader
from websockets.sync.client import connect

from robots.protocol import keys
from robots.protocol import messages as m
from robots.protocol.session import ZenohSettings, open_session
from service import logfile
from service.config import LogPolicy
from service.journal import Journal
from tests.unit.test_foxglove_view import (
    ROBOT,
    a_goal,
    decode_foxglove,
    goal_config,
    state,
    status,
    trace,
)

STATE = keys.robot_key(ROBOT, keys.STATE)
TRACE = keys.robot_key(ROBOT, keys.EXECUTOR_TRACE)
COMMAND = keys.robot_key(ROBOT, keys.CMD_JOINT_VELOCITY)
FOXGLOVE_TOPICS = {f"/{ROBOT}/{name}" for name in (
    "joint_states", "tf", "ee_pose", "estimate", "target", "arm", "scene", "log", "executor", "robot_description")}


@pytest.fixture
def session():
    with open_session(ZenohSettings("peer")) as s:
        yield s


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_goal(journal: Journal, stepping: str, steps: int, dt: float, pace_s: float = 0.0) -> list[int]:
    """A goal of `steps` control steps at robot time k * dt, each state then its command and
    trace, as service/robot.py records them; the wall log times the states were handed over at."""
    goal, handed = a_goal(), []
    journal.goal_started(ROBOT, goal, goal_config(stepping))
    journal.record(ROBOT, keys.goal_status(ROBOT, "g1"), "cascade.GoalStatus", m.encode(status("accepted")))
    for k in range(steps):
        now = time.time_ns()
        handed.append(now)
        journal.record_many(ROBOT, [
            (STATE, "cascade.RobotState", m.encode(state(k * dt, seq=k)), now),
            (COMMAND, "cascade.JointVelocityCommand", m.encode(m.JointVelocityCommand(
                timestamp=m.now(), seq=k, velocity=[0.0] * 7, ttl_s=0.2, state_seq=k)), now),
            (TRACE, "cascade.ExecutorTrace", m.encode(trace(k * dt, segment=int(k >= steps // 2), state_seq=k)),
             now)])
        time.sleep(pace_s)
    journal.record(ROBOT, keys.goal_status(ROBOT, "g1"), "cascade.GoalStatus", m.encode(status("succeeded")))
    journal.goal_ended(ROBOT, goal)
    return handed


def test_a_lockstep_goal_s_log_is_indexed_robot_timed_and_foxglove_native(session, tmp_path):
    journal = Journal(session, [ROBOT], LogPolicy(dir=str(tmp_path)))
    started = time.monotonic()
    try:
        run_goal(journal, "lockstep", steps=300, dt=0.05, pace_s=0.001)   # 15 s of robot time
    finally:
        journal.close()
    wall_s = time.monotonic() - started
    (path,) = tmp_path.glob("*.mcap")

    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        indexed = list(reader.iter_messages())         # chunk index -> chunks, in log-time order
    with open(path, "rb") as f:
        streamed = list(NonSeekingReader(f).iter_messages())
    assert len(indexed) == len(streamed) == summary.statistics.message_count > 900
    assert len(summary.chunk_indexes) >= 2 and all(c.message_index_offsets for c in summary.chunk_indexes)
    assert all(c.compression == "zstd" for c in summary.chunk_indexes)

    # Log time is robot time: 15 s of simulated time plays back as 15 s, however fast it ran.
    states = [(msgspec.json.decode(msg.data)["t"], msg.log_time) for _, c, msg in streamed if c.topic == STATE]
    (t0, first), (t1, last) = states[0], states[-1]
    assert (last - first) / 1e9 == pytest.approx(t1 - t0, abs=1e-6) and wall_s < t1 - t0
    assert all(msg.log_time == first + round(msgspec.json.decode(msg.data)["t"] * 1e9)
               for _, c, msg in streamed if c.topic == STATE)
    metadata = logfile.info(path).metadata
    assert metadata["session"]["log_time"] == "robot" and metadata["clock"]["log_time"] == "robot"

    # The Foxglove channels, each message fit for its Foxglove schema.
    topics = {c.topic: (s, c) for s, c, _ in streamed}
    assert FOXGLOVE_TOPICS <= set(topics) and STATE in topics and TRACE in topics
    for schema, channel, msg in streamed:
        if channel.message_encoding == "protobuf":
            assert schema.encoding == "protobuf" and schema.name.startswith("foxglove.")
            decode_foxglove(schema.name, schema.data, msg.data)
    logs = [decode_foxglove("foxglove.Log", s.data, msg.data).message for s, c, msg in streamed
            if c.topic == f"/{ROBOT}/log"]
    assert logs[0].startswith("goal g1 started") and logs[-1] == "goal g1 succeeded"
    joint_states = sum(1 for _, c, _ in streamed if c.topic == f"/{ROBOT}/joint_states")
    assert joint_states == 300         # 20 Hz of robot time, under the 50 Hz view rate: every state
    (urdf,) = [a for a in summary.attachment_indexes if a.name == f"{ROBOT}.urdf"]
    description = [msg for _, c, msg in streamed if c.topic == f"/{ROBOT}/robot_description"]
    assert json.loads(description[0].data)["data"].startswith("<?xml") and urdf.media_type == "application/xml"


def test_a_realtime_goal_keeps_the_wall_clock(session, tmp_path):
    journal = Journal(session, [ROBOT], LogPolicy(dir=str(tmp_path), foxglove=False))
    try:
        handed = run_goal(journal, "realtime", steps=20, dt=0.01)
    finally:
        journal.close()
    (path,) = tmp_path.glob("*.mcap")
    states = [r.log_time_ns for r in logfile.read_messages(path) if r.topic == STATE]
    assert states == handed
    assert logfile.info(path).metadata["session"]["log_time"] == "wall"
    assert not {r.topic for r in logfile.read_messages(path)} & FOXGLOVE_TOPICS     # log.foxglove: false


def receive_json(ws, op: str, timeout: float = 10.0) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        frame = ws.recv(timeout=max(0.01, deadline - time.monotonic()))
        if isinstance(frame, str) and json.loads(frame).get("op") == op:
            return json.loads(frame)
    raise AssertionError(f"no {op!r} from the Foxglove server in {timeout} s")


def advertised(ws, wanted: set, timeout: float = 10.0) -> dict:
    """topic -> channel of every channel advertised, once all `wanted` topics have been."""
    channels, deadline = {}, time.monotonic() + timeout
    while not wanted <= set(channels):
        message = receive_json(ws, "advertise", max(0.1, deadline - time.monotonic()))
        channels.update({c["topic"]: c for c in message["channels"]})
    return channels


def test_the_live_view_advertises_the_channels_and_streams_a_goal(session, tmp_path):
    port = free_port()
    journal = Journal(session, [ROBOT], LogPolicy(dir=str(tmp_path), foxglove_port=port))
    try:
        assert journal.live_url() == f"ws://127.0.0.1:{port}"
        with connect(journal.live_url(), subprotocols=["foxglove.sdk.v1"], open_timeout=10) as ws:
            assert receive_json(ws, "serverInfo")["name"] == "service"
            goal = a_goal()
            journal.goal_started(ROBOT, goal, goal_config("lockstep"))
            # A state's views wait for its decision, or for the next state when none comes.
            journal.record_many(ROBOT, [(STATE, "cascade.RobotState", m.encode(state(0.0)), time.time_ns()),
                                        (STATE, "cascade.RobotState", m.encode(state(0.05, seq=1)), time.time_ns())])
            channels = advertised(ws, {f"/{ROBOT}/joint_states", f"/{ROBOT}/tf", f"/{ROBOT}/log"})
            assert channels[f"/{ROBOT}/tf"]["schemaName"] == "foxglove.FrameTransforms"
            assert channels[f"/{ROBOT}/tf"]["encoding"] == "protobuf"
            # foxglove-sdk's server can send an advertise before it takes subscriptions to that
            # channel; a subscribe sent at once is then refused as "unknown channel". So it is
            # sent again, states recorded meanwhile, until a message frame comes.
            frame, k, deadline = None, 2, time.monotonic() + 20.0
            while frame is None and time.monotonic() < deadline:
                ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                    {"id": 1, "channelId": channels[f"/{ROBOT}/joint_states"]["id"]}]}))
                for _ in range(40):
                    journal.record_many(ROBOT, [(STATE, "cascade.RobotState", m.encode(state(k * 0.05, seq=k)),
                                                 time.time_ns())])
                    k += 1
                    try:
                        received = ws.recv(timeout=0.01)
                    except TimeoutError:
                        continue
                    if isinstance(received, bytes):
                        frame = received
                        break
            assert frame is not None, "no message frame within 20 s"
            opcode, subscription, log_time = struct.unpack_from("<BIQ", frame)
            assert (opcode, subscription) == (1, 1) and log_time > 0
            channel = channels[f"/{ROBOT}/joint_states"]          # a protobuf schema travels as base64
            joints = decode_foxglove(channel["schemaName"], base64.b64decode(channel["schema"]), frame[13:])
            assert [j.name for j in joints.joints] == list(state(0.0).joints.name)
            journal.goal_ended(ROBOT, goal)
    finally:
        journal.close()

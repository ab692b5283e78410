"""The wire protocol: keys built and parsed in one place, messages validated whole."""

import math
import threading

import msgspec
import pytest

from robots.errors import ProtocolError
from robots.protocol import keys, messages as m
from robots.protocol.session import ZenohSettings, build_config, open_session, put
from tests.processes import free_endpoint


def state(**changes) -> m.RobotState:
    fields = dict(timestamp=m.now(), seq=3, t=1.25,
                  joints=m.JointStates([f"j{i}" for i in range(7)], [0.1] * 7, [0.0] * 7),
                  ee_pose=m.PoseInFrame(m.now(), "world", m.Pose(m.Vector3(0.4, 0.0, 0.3),
                                                                m.Quaternion(1.0, 0.0, 0.0, 0.0))),
                  gripper_width=0.04, mode="active")
    return m.RobotState(**{**fields, **changes})


def test_keys_round_trip_through_parse():
    assert keys.parse(keys.robot_key("panda0", keys.STATE)) == keys.Key("panda0", "state")
    assert keys.parse(keys.invoke("panda0", "pick.v2")) == keys.Key("panda0", "invoke", "pick.v2")
    assert keys.parse(keys.goal_status("p1", "abc123")) == keys.Key("p1", "goal/status", "abc123")
    assert keys.parse(keys.goal_cancel("p1", "abc123")) == keys.Key("p1", "goal/cancel", "abc123")
    assert keys.replayed("cascade/v1/panda0/cmd/gripper") == "cascade/v1/replay/panda0/cmd/gripper"


@pytest.mark.parametrize("bad", ["cascade/v1/panda0/unknown", "cascade/v2/panda0/state", "state",
                                 "cascade/v1/replay/state", "cascade/v1/pa@nda/state",
                                 "cascade/v1/panda0/skills/x/delete"])
def test_parse_rejects_keys_outside_the_protocol(bad):
    with pytest.raises(ProtocolError):
        keys.parse(bad)


@pytest.mark.parametrize("robot", ["", "replay", "a/b", "*", "x" * 65, "-lead", "panda0\n"])
def test_bad_robot_ids_are_refused_when_building(robot):
    with pytest.raises(ProtocolError):
        keys.robot_key(robot, keys.STATE)


def test_messages_round_trip_and_name_their_schema():
    msg = state()
    assert m.decode(m.encode(msg), m.RobotState) == msg
    assert m.schema_name(m.PoseInFrame) == "foxglove.PoseInFrame"
    schema = msgspec.json.decode(m.json_schema(m.GoalStatus))
    assert "GoalStatus" in schema["$defs"]


@pytest.mark.parametrize("payload", [
    b"{", b"[]", b'{"timestamp": {"sec": 0, "nsec": 0}, "seq": 0}',
    b'{"timestamp": {"sec": 0, "nsec": 0}, "seq": 0, "command": null}',
    b'{"timestamp": {"sec": 0, "nsec": 0}, "seq": 0, "command": 2.0}',
    b'{"timestamp": {"sec": 0, "nsec": 0}, "seq": -1, "command": 1.0}',
    b'{"timestamp": {"sec": 0, "nsec": 0}, "seq": 0, "command": 1e999}',
    b'{"timestamp": {"sec": 0, "nsec": 0}, "seq": 0, "command": 1.0, "extra": 1}',
])
def test_malformed_messages_raise_a_typed_error(payload):
    with pytest.raises(ProtocolError):
        m.decode(payload, m.GripperCommand)


def test_oversized_messages_are_refused_before_parsing():
    with pytest.raises(ProtocolError, match="limit"):
        m.decode(b" " * (m.MAX_BYTES + 1), m.GripperCommand)


def test_encode_refuses_what_a_receiver_would_reject():
    with pytest.raises(ProtocolError):
        m.encode(m.JointVelocityCommand(timestamp=m.now(), seq=0, velocity=[math.nan] * 7, ttl_s=0.1))
    with pytest.raises(ProtocolError):
        m.encode(state(gripper_width=math.inf))


def test_default_config_is_loopback_without_scouting():
    config = build_config(ZenohSettings.for_role("listener"))
    assert config.get_json("scouting/multicast/enabled") == "false"
    assert config.get_json("scouting/gossip/enabled") == "false"
    assert config.get_json("listen/endpoints") == '["tcp/127.0.0.1:7447"]'
    assert config.get_json("connect/endpoints") == "[]"


def test_two_sessions_on_loopback_exchange_a_validated_message():
    endpoint = free_endpoint()
    received, got = [], threading.Event()
    with open_session(ZenohSettings("router", listen=(endpoint,))) as a, \
            open_session(ZenohSettings(connect=(endpoint,))) as b:
        key = keys.robot_key("panda0", keys.STATE)

        def on_sample(sample):
            received.append((m.decode(sample.payload.to_bytes(), m.RobotState), str(sample.encoding)))
            got.set()

        sub = a.declare_subscriber(key, on_sample)
        msg = state()
        for _ in range(100):      # the link comes up asynchronously
            put(b, key, msg)
            if got.wait(0.05):
                break
        sub.undeclare()
    assert received and received[0][0] == msg
    assert received[0][1] == "application/json;cascade.RobotState"


@pytest.mark.parametrize("wait_s", [float("nan"), float("inf"), 0, -1.0, True])
def test_a_connect_wait_that_is_no_time_is_a_protocol_error_before_any_session(wait_s):
    # NaN and inf reached Zenoh's config as untyped errors; 0 failed even with the service up.
    from robots.protocol.session import ZenohSettings, build_config

    with pytest.raises(ProtocolError, match="ZenohSettings.wait_s must be a number of seconds"):
        build_config(ZenohSettings(connect=("tcp/127.0.0.1:7447",), wait_s=wait_s))


@pytest.mark.parametrize("settings, said", [
    (ZenohSettings("router", listen=("tcp/127.0.0.1:99999",)), "invalid port value"),
    (ZenohSettings(config_file="no-such-file.json5"), "No such file or directory"),
])
def test_a_zenoh_error_reads_without_its_rust_source_location(settings, said):
    # "... invalid port value at /root/.cargo/git/checkouts/zenoh-.../lib.rs:62."
    with pytest.raises(ProtocolError, match=said) as refused:
        open_session(settings)
    assert ".rs:" not in str(refused.value) and "/.cargo/" not in str(refused.value)
    assert "ZenohSettings(" not in str(refused.value)


def test_a_progress_line_numbers_the_segment_from_0_and_shows_the_range():
    # "segment 2 of 3" on the last segment read as 1-based, where every other message counts from 0
    from tools.cli.invoke import describe

    status = m.GoalStatus(timestamp=m.now(), seq=1, robot="r", goal_id="g", skill="pick", version=1,
                          state="running", segment=2, segments=3, phase="moving", progress=0.45)
    assert describe(status) == "running   segment 2 of 0-2 moving    45.0%"
    assert describe(msgspec.structs.replace(status, state="aborted", reason="GRASP_EMPTY: ...")).endswith(
        "%  GRASP_EMPTY: ...")

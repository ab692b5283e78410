"""Session logs: what the recorder writes is what the log reader, info and CSV / JSON-lines export see."""

import csv
import io
import shutil
import threading
import time
from datetime import datetime

import msgspec
import pytest
from mcap.reader import make_reader

from robots.errors import ProtocolError
from robots.protocol import keys, messages as m
from service import logfile
from service.recorder import PERMISSIVE_SCHEMA, Recorder, service_run_path, session_path
from skills.errors import InvalidArgument, NotFound
from tests.session_logs import ROBOT, T0, goal, state


def sample_traffic():
    """(topic, message) pairs of several types and topics, as a session records them."""
    command = m.JointVelocityCommand(timestamp=m.now(), seq=0, velocity=[0.1, -0.1], ttl_s=0.1)
    log = m.Log(timestamp=m.now(), level=2, message="segment 1 of 3", name="executor")
    return [(keys.robot_key(ROBOT, keys.STATE), state(0)),
            (keys.robot_key(ROBOT, keys.CMD_JOINT_VELOCITY), command),
            (keys.goal_status(ROBOT, "g1"), goal("g1", 0, "accepted")),
            (keys.robot_key(ROBOT, keys.LOG), log),
            (keys.robot_key(ROBOT, keys.STATE), state(1))]


def test_round_trip_keeps_every_topic_schema_and_payload(tmp_path):
    path = tmp_path / "run.mcap"
    traffic = sample_traffic()
    with Recorder(path, metadata={"robot": ROBOT, "skill": "ketchup"}) as rec:
        for i, (topic, msg) in enumerate(traffic):
            rec.write_message(topic, msg, T0 + i * 1_000_000)
        rec.write("other/raw", "cascade.RobotState", m.encode(state(7)), T0 + 9_000_000, T0)

    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        by_topic = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
        assert {c.message_encoding for c in summary.channels.values()} == {"json"}
        records = list(reader.iter_messages(log_time_order=False))
    expected_topics = {topic for topic, _ in traffic} | {"other/raw"}
    assert set(by_topic) == expected_topics
    for topic, msg in traffic:
        schema = by_topic[topic]
        assert (schema.name, schema.encoding) == (m.schema_name(type(msg)), "jsonschema")
        assert schema.data == m.json_schema(type(msg))
    assert [(c.topic, r.data) for _, c, r in records] == \
        [(t, m.encode(msg)) for t, msg in traffic] + [("other/raw", m.encode(state(7)))]
    # the sender's timestamp is the publish time; an explicit one is kept
    assert records[0][2].publish_time == 1_700_000_000 * 10**9 + 0
    assert records[-1][2].publish_time == T0

    back = list(logfile.read_messages(path))
    assert [(r.topic, r.schema_name, r.data, r.log_time_ns) for r in back] == \
        [(c.topic, s.name, r.data, r.log_time) for s, c, r in records]
    assert [r.sequence for r in back if r.topic.endswith("/state")] == [0, 1]
    assert logfile.info(path).metadata == {"session": {"robot": ROBOT, "skill": "ketchup"}}


def test_unknown_schema_is_permissive_and_empty_means_schemaless(tmp_path):
    path = tmp_path / "x.mcap"
    with Recorder(path) as rec:
        rec.write("a", "vendor.Thing", b'{"x": 1}', T0)
        rec.write("b", "", b'{"y": 2}', T0 + 1)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    channels = {c.topic: c.schema_id for c in summary.channels.values()}
    assert summary.schemas[channels["a"]].data == PERMISSIVE_SCHEMA
    assert channels["b"] == 0
    assert [(r.topic, r.schema_name) for r in logfile.read_messages(path)] == [("a", "vendor.Thing"), ("b", "")]


def test_concurrent_writers_lose_nothing(tmp_path):
    path = tmp_path / "threads.mcap"
    per_thread = 300
    with Recorder(path) as rec:
        def writer(k):
            for i in range(per_thread):
                rec.write(f"t/{k}", "test.Counter", b'{"i": %d}' % i, time.time_ns())
        threads = [threading.Thread(target=writer, args=(k,)) for k in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    got = {}
    for r in logfile.read_messages(path):
        got.setdefault(r.topic, []).append((r.sequence, msgspec.json.decode(r.data)["i"]))
    assert {t: v for t, v in got.items()} == {f"t/{k}": [(i, i) for i in range(per_thread)] for k in range(4)}


def test_flushes_on_time_even_without_new_messages(tmp_path):
    path, snapshot = tmp_path / "live.mcap", tmp_path / "snapshot.mcap"
    with Recorder(path, flush_interval_s=0.02) as rec:
        rec.write("a", "test.Counter", b'{"i": 0}', T0)
        time.sleep(0.2)
        shutil.copy(path, snapshot)          # what a kill -9 now would leave
    assert not logfile.is_complete(snapshot)
    assert [r.data for r in logfile.read_messages(snapshot)] == [b'{"i": 0}']


def test_write_after_close_is_refused(tmp_path):
    rec = Recorder(tmp_path / "c.mcap")
    rec.close()
    rec.close()
    with pytest.raises(ValueError, match="closed"):
        rec.write("a", "", b"{}", T0)


def test_file_names_say_when_robot_skill_and_goal(tmp_path):
    at = datetime(2025, 3, 4, 5, 6, 7)
    assert session_path(tmp_path, ROBOT, "ketchup", "g42", at) == tmp_path / "20250304-050607_panda0_ketchup_g42.mcap"
    first = service_run_path(tmp_path, "service", at)
    assert first == tmp_path / "20250304-050607_service.mcap"
    Recorder(first).close()
    assert service_run_path(tmp_path, "service", at) == tmp_path / "20250304-050607_service-2.mcap"
    with pytest.raises(ProtocolError):
        session_path(tmp_path, "../etc", "ketchup", "g1", at)


def test_info_reports_topics_duration_and_goal_outcomes(tmp_path):
    path = tmp_path / "goals.mcap"
    with Recorder(path) as rec:
        events = [("g1", "accepted", ""), ("g1", "running", ""), ("g1", "succeeded", ""),
                  ("g2", "accepted", ""), ("g2", "aborted", "subgoal 2 not reached in 30 s")]
        for i, (goal_id, st, reason) in enumerate(events):
            rec.write_message(keys.goal_status(ROBOT, goal_id), goal(goal_id, i, st, reason), T0 + i * 10**9)
            rec.write_message(keys.robot_key(ROBOT, keys.STATE), state(i), T0 + i * 10**9 + 1)
    log = logfile.info(path)
    assert log.complete and log.damage == "" and log.messages == 10
    assert log.duration_s == pytest.approx(4.0, abs=1e-6)
    assert {(t.topic, t.schema_name, t.messages) for t in log.topics} == {
        (keys.goal_status(ROBOT, "g1"), "cascade.GoalStatus", 3),
        (keys.goal_status(ROBOT, "g2"), "cascade.GoalStatus", 2),
        (keys.robot_key(ROBOT, keys.STATE), "cascade.RobotState", 5)}
    assert [(g.goal_id, g.skill, g.version, g.state, g.reason) for g in log.goals] == [
        ("g1", "ketchup", 2, "succeeded", ""), ("g2", "ketchup", 2, "aborted", "subgoal 2 not reached in 30 s")]
    assert (log.goals[0].last_ns - log.goals[0].first_ns) == 2 * 10**9


def test_csv_export_flattens_nested_fields_and_lists(tmp_path):
    path = tmp_path / "csv.mcap"
    with Recorder(path) as rec:
        for i in range(3):
            rec.write_message(keys.robot_key(ROBOT, keys.STATE), state(i), T0 + i)
        rec.write_message(keys.goal_status(ROBOT, "g1"), goal("g1", 0, "accepted"), T0 + 5)
    out = io.StringIO()
    assert logfile.export_csv(path, keys.robot_key(ROBOT, keys.STATE), out) == 3
    rows = list(csv.reader(io.StringIO(out.getvalue())))
    assert rows[0] == ["log_time", "publish_time", "timestamp.sec", "timestamp.nsec", "seq", "t",
                       "joints.name.0", "joints.name.1", "joints.position.0", "joints.position.1",
                       "joints.velocity.0", "joints.velocity.1", "ee_pose.timestamp.sec",
                       "ee_pose.timestamp.nsec", "ee_pose.frame_id", "ee_pose.pose.position.x",
                       "ee_pose.pose.position.y", "ee_pose.pose.position.z", "ee_pose.pose.orientation.x",
                       "ee_pose.pose.orientation.y", "ee_pose.pose.orientation.z",
                       "ee_pose.pose.orientation.w", "gripper_width", "mode"]
    assert len(rows) == 4
    assert rows[3][:3] == [str(T0 + 2), str(1_700_000_000 * 10**9 + 2), "1700000000"]
    assert float(rows[3][rows[0].index("joints.position.0")]) == pytest.approx(0.2)
    with pytest.raises(NotFound, match="has no topic"):
        logfile.export_csv(path, "cascade/v1/panda0/nothing", io.StringIO())


def test_csv_export_puts_a_list_in_its_indexed_columns_whether_empty_or_not(tmp_path):
    # `clipped` was `[]` in a column of its own where empty, and empty there where it held
    # something (in `clipped.0`): the rows a speed cap clipped showed an empty `clipped` cell.
    path, topic = tmp_path / "lists.mcap", keys.robot_key(ROBOT, keys.LOG)
    with Recorder(path) as rec:
        for n, payload in enumerate([b'{"clipped": [], "seq": 1}', b'{"clipped": ["linear_speed"], "seq": 2}']):
            rec.write(topic, "", payload, T0 + n)
    out = io.StringIO()
    assert logfile.export_csv(path, topic, out) == 2
    rows = list(csv.DictReader(io.StringIO(out.getvalue())))
    assert "clipped" not in rows[0] and [r["clipped.0"] for r in rows] == ["", "linear_speed"]


@pytest.mark.parametrize("payload, column", [(b'{"a.b": 1, "a": {"b": 2}}', "a.b"), (b'{"0.1": 1, "0": [0, 2]}', "0.1"),
                                             (b'{"log_time": 5}', "log_time")])
def test_csv_export_refuses_two_fields_in_one_column_and_jsonl_keeps_both(tmp_path, payload, column):
    # One of the two used to replace the other without a word (a payload's log_time the record's).
    path, topic = tmp_path / "clash.mcap", keys.robot_key(ROBOT, keys.LOG)
    with Recorder(path) as rec:                    # any peer may publish on a key the service records
        rec.write(topic, "", payload, T0)
    with pytest.raises(InvalidArgument, match=rf"log time {T0}: .*{column}.*--jsonl"):
        logfile.export_csv(path, topic, io.StringIO())
    out = io.StringIO()
    assert logfile.export_jsonl(path, topic, out) == 1
    assert msgspec.json.decode(out.getvalue())["message"] == msgspec.json.decode(payload)


def test_a_payload_nested_deeper_than_columns_go_is_one_json_cell_and_deeper_than_json_is_corrupt(tmp_path):
    path, topic = tmp_path / "deep.mcap", keys.robot_key(ROBOT, keys.LOG)
    with Recorder(path) as rec:                    # what any peer may publish on a key the service records
        rec.write(topic, "", b"[" * 600 + b"1" + b"]" * 600, T0)
        rec.write(topic + "/x", "", b"[" * 5000 + b"]" * 5000, T0 + 1)
    out = io.StringIO()
    assert logfile.export_csv(path, topic, out) == 1
    header, row = list(csv.reader(io.StringIO(out.getvalue())))
    assert header[-1] == ".".join(["0"] * 32) and msgspec.json.decode(row[-1]) == msgspec.json.decode(
        b"[" * 568 + b"1" + b"]" * 568)
    with pytest.raises(logfile.LogCorrupt, match="not JSON that can be read"):
        logfile.export_jsonl(path, topic + "/x", io.StringIO())

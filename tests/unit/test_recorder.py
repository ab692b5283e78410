"""Session logs: what the recorder writes is what the log reader, info, CSV export and recover see."""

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

ROBOT = "panda0"
T0 = 1_700_000_000_000_000_000


def state(seq: int) -> m.RobotState:
    return m.RobotState(timestamp=m.Time(1_700_000_000, seq), seq=seq, t=0.05 * seq,
                        joints=m.JointStates(["j1", "j2"], [0.1 * seq, -0.2], [0.0, 0.5]),
                        ee_pose=m.PoseInFrame(m.Time(1_700_000_000, seq), "world",
                                              m.Pose(m.Vector3(0.4, 0.0, 0.3), m.Quaternion(0.0, 0.0, 0.0, 1.0))),
                        gripper_width=0.04, mode="active")


def goal(goal_id: str, seq: int, state: str, reason: str = "") -> m.GoalStatus:
    return m.GoalStatus(timestamp=m.now(), seq=seq, robot=ROBOT, goal_id=goal_id, skill="ketchup",
                        version=2, state=state, reason=reason)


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


def test_recover_rewrites_a_truncated_file_into_a_valid_indexed_one(tmp_path):
    path = tmp_path / "full.mcap"
    with Recorder(path) as rec:
        for i in range(50):
            rec.write_message(keys.robot_key(ROBOT, keys.STATE), state(i), T0 + i)
            if i % 10 == 9:
                rec.flush()         # a chunk of 10, as the flusher closes one every 50 ms
    data = path.read_bytes()
    with open(path, "rb") as f:
        third_chunk = make_reader(f).get_summary().chunk_indexes[2].chunk_start_offset
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: third_chunk + 5])     # + 5: the cut lands inside the third chunk
    salvaged = list(logfile.read_messages(cut))
    assert len(salvaged) == 20
    assert [msgspec.json.decode(r.data)["seq"] for r in salvaged] == list(range(len(salvaged)))
    damaged = logfile.info(cut)
    assert not damaged.complete and "truncated" in damaged.damage

    out = tmp_path / "cut.recovered.mcap"
    assert logfile.recover(cut, out) == len(salvaged)
    with open(out, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary.statistics.message_count == len(salvaged)
        assert summary.chunk_indexes, "the recovered file is indexed"
        assert [s.data for s in summary.schemas.values()] == [m.json_schema(m.RobotState)]
        assert [r.data for _, _, r in reader.iter_messages()] == [r.data for r in salvaged]
    assert logfile.info(out).complete


def test_missing_empty_and_foreign_files_are_typed_errors(tmp_path):
    with pytest.raises(NotFound):
        logfile.info(tmp_path / "none.mcap")
    (tmp_path / "empty.mcap").write_bytes(b"")
    with pytest.raises(logfile.LogCorrupt, match="empty"):
        logfile.read_messages(tmp_path / "empty.mcap")
    (tmp_path / "notes.mcap").write_text("not a log")
    with pytest.raises(logfile.LogCorrupt, match="not an MCAP file"):
        logfile.info(tmp_path / "notes.mcap")


def test_a_file_its_writer_still_has_open_is_told_from_a_killed_writer_s(tmp_path):
    # Read right after `invoke --wait`, a goal's log (open a moment longer for messages in
    # flight) read as a killed writer's, and `log info` said to recover it.
    from tools.cli.log import render_info

    path = tmp_path / "open.mcap"
    rec = Recorder(path)
    for i in range(5):
        rec.write_message(keys.robot_key(ROBOT, keys.STATE), state(i), T0 + i)
    rec.flush()
    live = logfile.info(path)
    assert not live.complete and live.being_written and live.messages == 5
    assert "BEING WRITTEN" in render_info(live) and "recover" not in render_info(live)
    assert "still being written" in logfile.reading_note(path)
    with pytest.raises(logfile.InvalidArgument, match="still being written"):
        logfile.recover(path, tmp_path / "copy.mcap")
    killed = tmp_path / "killed.mcap"
    killed.write_bytes(path.read_bytes())              # the same bytes, no writer holding them
    assert not logfile.info(killed).being_written and "INCOMPLETE" in render_info(logfile.info(killed))
    rec.close()
    done = logfile.info(path)
    assert done.complete and not done.being_written


def test_a_file_just_created_holds_nothing_yet_while_its_writer_has_it_open(tmp_path):
    # Read before its writer flushed the magic, a goal's new log was "empty: its writer stopped
    # before writing anything (kill -9)", and a reader waiting for its first message failed.
    from service.recorder import create_new
    from skills.mcap_file import MAGIC
    from tools.cli.log import render_info

    path = tmp_path / "new.mcap"
    with create_new(path) as file:
        for written in (b"", MAGIC[:3]):
            file.write(written)
            file.flush()
            live = logfile.info(path)
            assert live.being_written and live.messages == 0 and not live.goals
            assert "BEING WRITTEN" in render_info(live) and list(logfile.read_messages(path)) == []
            assert "still being written" in logfile.reading_note(path)
            with pytest.raises(logfile.InvalidArgument, match="still being written"):
                logfile.recover(path, tmp_path / "copy.mcap")
    with pytest.raises(logfile.LogCorrupt, match="ends inside the MCAP magic"):      # closed, never finished
        logfile.info(path)


def test_a_goal_the_log_holds_no_end_of_says_so_unless_the_file_is_still_being_written(tmp_path):
    # A killed service's log, and its recovered copy, read "running" as if the goal still ran.
    from tools.cli.log import render_info

    path = tmp_path / "open.mcap"
    rec = Recorder(path)
    rec.write_message(keys.goal_status(ROBOT, "g1"), goal("g1", 0, "running"), T0)
    rec.flush()
    assert logfile.NO_END not in render_info(logfile.info(path))        # it may well still run
    killed = tmp_path / "killed.mcap"
    killed.write_bytes(path.read_bytes())
    assert f"running ({logfile.NO_END})" in render_info(logfile.info(killed))
    # the plot's title says what log info says (it called a goal still being logged unended)
    from tools.plot_run import outcome
    assert (outcome(path, "g1"), outcome(killed, "g1")) == (", running", f", running ({logfile.NO_END})")
    rec.close()


def test_a_file_cut_inside_its_magic_says_so(tmp_path):
    (tmp_path / "five.mcap").write_bytes(b"\x89MCAP")
    with pytest.raises(logfile.LogCorrupt, match="ends inside the MCAP magic"):
        logfile.info(tmp_path / "five.mcap")


def _chunked(path, compression="zstd"):
    """40 states in 4 chunks of 10; the chunks' index entries."""
    with Recorder(path, compression=compression) as rec:
        for i in range(40):
            rec.write_message(keys.robot_key(ROBOT, keys.STATE), state(i), T0 + i)
            if i % 10 == 9:
                rec.flush()
    with open(path, "rb") as f:
        return make_reader(f).get_summary().chunk_indexes


def _seqs(path) -> list[int]:
    return [msgspec.json.decode(r.data)["seq"] for r in logfile.read_messages(path) if r.topic.endswith("/state")]


def _data_end(data: bytes) -> int:
    """Where a finished file's data end record starts: a killed writer's file ends before it."""
    at = 8
    while data[at] != 0x0F:
        at += 9 + int.from_bytes(data[at + 1:at + 9], "little")
    return at


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
def test_a_damaged_compressed_chunk_is_skipped_and_reading_goes_on(tmp_path, compression):
    # Reading used to stop at the first damage: one bad chunk lost the rest of the file.
    path = tmp_path / "log.mcap"
    chunks = _chunked(path, compression)
    data = path.read_bytes()
    for n, index in enumerate(chunks[1:3]):        # one finished file, one cut short as a kill leaves it
        damaged = bytearray(data)
        middle = index.chunk_start_offset + index.chunk_length // 2
        damaged[middle:middle + 16] = bytes(16)
        broken = tmp_path / f"broken{n}.mcap"
        broken.write_bytes(damaged if n == 0 else damaged[: chunks[3].chunk_start_offset + 5])
        lost = range(10 * (n + 1), 10 * (n + 2))
        kept = range(40) if n == 0 else range(30)
        assert _seqs(broken) == [i for i in kept if i not in lost]
        damage = logfile.info(broken).damage
        assert damage.startswith(f"bytes {index.chunk_start_offset}-") and "skipped" in damage
        assert ("truncated" in damage) == (n == 1)


def test_a_file_cut_between_two_chunks_is_still_truncated(tmp_path):
    # A kill can leave the file ending on a record's boundary: with no data end, it is cut short.
    path = tmp_path / "log.mcap"
    chunks = _chunked(path)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:chunks[2].chunk_start_offset])
    assert _seqs(cut) == list(range(20))
    log = logfile.info(cut)
    assert not log.complete and log.damage == f"reading stopped at byte {chunks[2].chunk_start_offset}: the file is truncated (no footer)"


def test_a_chunk_whose_length_is_damaged_is_passed_over_to_the_next_chunk(tmp_path):
    path = tmp_path / "log.mcap"
    chunks = _chunked(path)
    damaged = bytearray(path.read_bytes())
    damaged[chunks[1].chunk_start_offset + 1:chunks[1].chunk_start_offset + 9] = (7).to_bytes(8, "little")
    path.write_bytes(damaged)
    assert _seqs(path) == [*range(10), *range(20, 40)]
    assert f"bytes {chunks[1].chunk_start_offset}-{chunks[2].chunk_start_offset} skipped" in logfile.info(path).damage


@pytest.mark.parametrize("opcode, said", [(0x07, "skipped"), (0x0B, "no MCAP record there (opcode 0x0b"),
                                          (0x05, "the data section's CRC does not match")])
def test_a_chunk_whose_opcode_is_damaged_is_damage_not_an_empty_index(tmp_path, opcode, said):
    # A message index, statistics or a message where the chunk was: taken as read whole, unnoted.
    path = tmp_path / "log.mcap"
    chunks = _chunked(path)
    damaged = bytearray(path.read_bytes())
    damaged[chunks[1].chunk_start_offset] = opcode
    path.write_bytes(damaged)
    assert _seqs(path) == [*range(10), *range(20, 40)]
    assert said in logfile.info(path).damage


def test_a_chunk_whose_length_runs_into_the_next_keeps_the_next(tmp_path):
    path = tmp_path / "log.mcap"
    chunks = _chunked(path)
    damaged = bytearray(path.read_bytes())
    grown = chunks[2].chunk_start_offset + chunks[2].chunk_length // 2 - chunks[1].chunk_start_offset - 9
    damaged[chunks[1].chunk_start_offset + 1:chunks[1].chunk_start_offset + 9] = grown.to_bytes(8, "little")
    path.write_bytes(damaged)
    assert _seqs(path) == [*range(10), *range(20, 40)]      # chunk 1's frame is damaged; chunk 2 reads whole


def test_metadata_after_a_damaged_chunk_of_a_killed_file_is_kept(tmp_path):
    path = tmp_path / "log.mcap"
    with Recorder(path, flush_interval_s=None) as rec:
        for i in range(30):
            rec.write_message(keys.robot_key(ROBOT, keys.STATE), state(i), T0 + i)
            if i % 10 == 9:
                rec.flush()
                rec.add_metadata(f"clock{i}", {"offset_ns": str(i)})
    with open(path, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    data = path.read_bytes()
    damaged = bytearray(data[:_data_end(data)])
    damaged[chunks[1].chunk_start_offset + 1:chunks[1].chunk_start_offset + 9] = (7).to_bytes(8, "little")
    killed = tmp_path / "killed.mcap"
    killed.write_bytes(damaged)
    log = logfile.info(killed)
    assert [name for name, _ in log.metadata_records] == ["clock9", "clock19", "clock29"]
    assert _seqs(killed) == [*range(10), *range(20, 30)]


def test_the_channels_of_a_skipped_first_chunk_come_from_a_finished_file_s_summary(tmp_path):
    # A killed file has no other record of them: its messages on them are lost, and counted.
    path = tmp_path / "log.mcap"
    chunks = _chunked(path)
    damaged = bytearray(path.read_bytes())
    damaged[chunks[0].chunk_start_offset + chunks[0].chunk_length - 8] ^= 0xFF
    path.write_bytes(damaged)
    assert _seqs(path) == list(range(10, 40))
    killed = tmp_path / "killed.mcap"
    killed.write_bytes(damaged[:chunks[3].chunk_start_offset + 5])
    assert _seqs(killed) == []
    assert "20 messages name a channel or schema that no readable record defines" in logfile.info(killed).damage


def test_recover_keeps_what_follows_a_damaged_chunk(tmp_path):
    path = tmp_path / "log.mcap"
    chunks = _chunked(path)
    damaged = bytearray(path.read_bytes())
    damaged[chunks[1].chunk_start_offset + chunks[1].chunk_length - 8] ^= 0xFF
    killed = tmp_path / "killed.mcap"
    killed.write_bytes(damaged[:chunks[3].chunk_start_offset + 5])
    out = tmp_path / "recovered.mcap"
    assert logfile.recover(killed, out) == 20
    assert _seqs(out) == [*range(10), *range(20, 30)]
    recovered = logfile.info(out)
    assert recovered.complete and recovered.damage == ""
    assert "skipped" in recovered.metadata["recovered"]["skipped"] and "truncated" in recovered.metadata["recovered"]["stopped"]
    notes = [r for r in logfile.read_messages(out) if logfile.is_gap(r)]       # where the hole is
    assert len(notes) == 1 and notes[0].topic == keys.robot_key(ROBOT, keys.LOG) and notes[0].log_time_ns == T0 + 20


@pytest.mark.parametrize("cut", [False, True])
def test_any_few_flipped_bytes_read_up_to_the_damage_or_are_log_corrupt(tmp_path, cut):
    """Seeded byte flips anywhere in a zstd log, finished or cut short as a kill leaves it:
    every read either works or raises a typed error, never another exception."""
    import random

    from skills.errors import SkillError

    path = tmp_path / "log.mcap"
    with Recorder(path) as rec:
        for i in range(300):
            rec.write_message(keys.robot_key(ROBOT, keys.STATE), state(i), T0 + i)
            if i % 50 == 49:
                rec.flush()
    data = path.read_bytes()
    data = data[: 2 * len(data) // 3] if cut else data
    broken = tmp_path / "broken.mcap"
    for trial in range(60):
        rng = random.Random(trial)
        damaged = bytearray(data)
        for _ in range(rng.randrange(1, 4)):
            damaged[rng.randrange(8, len(damaged))] ^= rng.randrange(1, 256)
        broken.write_bytes(damaged)
        try:
            read = len(list(logfile.read_messages(broken)))
            logfile.info(broken)
        except SkillError:
            continue
        assert read <= 300

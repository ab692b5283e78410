"""Reading session logs back: finished files and files whose writer was killed.

The reading itself knows nothing of the protocol and lives in skills/mcap_file.py, which the
demo reader (skills/demo_mcap.py) shares: records front to back, CRCs checked, a damaged
stretch skipped, reading stopped at a record cut short (where a killed writer's file ends).
What is here reads the protocol in it (goals, gap notes) and writes: CSV and JSON lines
exports, and `recover`, which rewrites what could be read into a valid, indexed file. Messages
come back in file order, which is the order they were recorded.
"""

import csv
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

import msgspec
from mcap.writer import Writer

from robots.errors import ProtocolError
from robots.protocol import keys, messages
from skills.errors import InvalidArgument, NotFound
from skills.files import whole
from skills.mcap_file import LogCorrupt, LogMessage, McapFile, read_messages
from skills.mcap_file import message as _message

__all__ = ["EXPORT_FORMATS", "GoalInfo", "LogCorrupt", "LogInfo", "LogMessage", "TopicInfo", "export", "export_csv",
           "export_jsonl", "info", "is_complete", "read_messages", "recover"]


@dataclass(frozen=True)
class TopicInfo:
    topic: str
    schema_name: str
    messages: int


@dataclass(frozen=True)
class GoalInfo:
    robot: str
    goal_id: str
    skill: str
    version: int
    state: str              # the last state recorded: accepted | running | succeeded | aborted | canceled
    reason: str
    first_ns: int
    last_ns: int

    def outcome(self, being_written: bool) -> str:
        """"aborted: <reason>"; a goal the log holds no end of says so, unless its writer still
        writes (a killed service's log read "running")."""
        lost = self.state not in messages.TERMINAL and not being_written
        return self.state + (f": {self.reason}" if self.reason else "") + (f" ({NO_END})" if lost else "")


NO_END = "no end recorded: the log ends before the goal did"


@dataclass(frozen=True)
class LogInfo:
    path: Path
    complete: bool          # False: the writer died; the counts are what could be salvaged
    damage: str             # what reading skipped and where it stopped ("" when it read every record)
    messages: int
    topics: tuple[TopicInfo, ...]
    start_ns: int           # first and last log time (0 when there are no messages)
    end_ns: int
    goals: tuple[GoalInfo, ...]
    metadata: dict = field(default_factory=dict)
    dropped: int = 0        # records the service dropped (its writer behind), as its gap notes count them
    metadata_records: tuple = ()   # (name, data) of every metadata record, in order (`metadata`: the last by name)
    attachments: int = 0
    being_written: bool = False    # not complete because its writer still has it open (not killed)

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9


def is_complete(path) -> bool:
    """Whether the log's writer finished it (summary and footer present)."""
    return McapFile(path).complete


def info(path) -> LogInfo:
    """Topics with schema and count, time span, goals with their last state, completeness."""
    log = McapFile(path)
    counts: dict[tuple[str, str], int] = {}
    goals: dict[tuple[str, str], GoalInfo] = {}
    start = end = dropped = 0
    for n, (schema, channel, msg) in enumerate(log.records()):
        m = _message(schema, channel, msg)
        counts[(m.topic, m.schema_name)] = counts.get((m.topic, m.schema_name), 0) + 1
        start = m.log_time_ns if n == 0 else min(start, m.log_time_ns)
        end = max(end, m.log_time_ns)
        note_goal(goals, m)
        dropped += lost_records(m)
    return LogInfo(log.path, log.complete, log.damage, sum(counts.values()),
                   tuple(TopicInfo(t, s, c) for (t, s), c in counts.items()), start, end,
                   tuple(goals.values()), log.metadata(), dropped, tuple(log.metadata_records()),
                   len(log.attachments()), log.being_written)


BEING_WRITTEN = "its writer has it open; a goal's log closes a moment after the goal ends, to keep the last messages in flight"
GAP_LOG_NAME = "service/log-gap"     # the `name` of the note the journal writes where records were dropped
_GAP = re.compile(r"^(\d+) records? of this robot")


def gap_note(count: int) -> messages.Log:
    """What the journal writes where it dropped `count` records (its writer was behind)."""
    return messages.Log(timestamp=messages.now(), level=messages.LOG_ERROR, name=GAP_LOG_NAME,
                        message=f"{count} records of this robot were dropped here: the log writer was behind")


def damage_note(what: str) -> messages.Log:
    """What `recover` writes where it passed over a damaged stretch of the log it copies."""
    return messages.Log(timestamp=messages.now(), level=messages.LOG_ERROR, name=GAP_LOG_NAME,
                        message=f"records of this robot may be missing here: the log this copy was recovered "
                                f"from was damaged ({what})"[:messages.MAX_TEXT])


def is_gap(record: LogMessage) -> bool:
    """Whether the record is a note that records are missing where it stands (dropped, or damaged)."""
    if not record.topic.endswith("/" + keys.LOG):
        return False
    note = decoded(record, messages.Log)
    return note is not None and note.name == GAP_LOG_NAME


def lost_records(record: LogMessage) -> int:
    """How many records a gap note says were dropped where it stands; 0 for any other message."""
    if not record.topic.endswith("/" + keys.LOG):
        return 0
    note = decoded(record, messages.Log)
    found = _GAP.match(note.message) if note is not None and note.name == GAP_LOG_NAME else None
    return int(found[1]) if found else 0


def reading_note(path) -> str:
    """A line for a tool that read `path`: where reading stopped, or "" when it read to the end."""
    log = McapFile(path)
    for _ in log.records():
        pass
    if not log.damage:
        return ""
    if log.being_written:
        return f"note: {log.path} is still being written ({BEING_WRITTEN}); what follows is what it holds so far"
    return (f"note: {log.path} is cut short or damaged ({log.damage}); what follows is what could be read "
            f"(`cascade log info {log.path}`)")


def decoded(record: LogMessage, cls):
    """The record as `cls`, or None: a state the service refused as malformed was logged as it
    came, and is no more a decision's state when read back than it was when it arrived."""
    try:
        return messages.decode(record.data, cls)
    except ProtocolError:
        return None


class Decisions:
    """Each executor decision of a log with the state it answered: the newest state of its robot
    and seq before it in the file (a driver restarted within a per-run log counts its seqs from 0
    again). A record that does not decode is skipped, as the service skipped it."""

    def __init__(self):
        self._states: dict[tuple[str, int], messages.RobotState] = {}

    def take(self, key, record: LogMessage):
        """(trace, its state or None) when `record` (on parsed `key`) is a decision, else None."""
        if key.topic == keys.STATE:
            state = decoded(record, messages.RobotState)
            if state is not None:
                self._states[(key.robot, state.seq)] = state
        elif key.topic == keys.EXECUTOR_TRACE:
            trace = decoded(record, messages.ExecutorTrace)
            if trace is not None:
                return trace, self._states.get((key.robot, trace.state_seq))
        return None


def note_goal(goals: dict, m: LogMessage) -> None:
    """Fold a `goals/<id>/status` message into the goal's entry; other messages are ignored."""
    try:
        key = keys.parse(m.topic)
    except ProtocolError:        # not a live protocol key (e.g. a replayed one): not a goal event
        return
    if key.topic != "goal/status":
        return
    try:
        status = messages.decode(m.data, messages.GoalStatus)
    except ProtocolError:
        # A status the protocol rejects was never acted on by a client either; the topic
        # count in `info` still shows it.
        return
    first = goals.get((key.robot, status.goal_id))
    goals[(key.robot, status.goal_id)] = GoalInfo(
        key.robot, status.goal_id, status.skill, status.version, status.state, status.reason,
        first.first_ns if first else m.log_time_ns, m.log_time_ns)


EXPORT_FORMATS = ("csv", "jsonl")


def export(path, topic: str, out, fmt: str = "csv") -> int:
    """Write `topic`'s messages to `out` (a path or a text stream) as CSV or JSON lines; returns
    the number of rows. A path is written under a temporary name and renamed, so it never holds
    half an export (Ctrl-C, a full disk, a corrupt message half way).

    csv: columns log_time, publish_time (ns since the Unix epoch), then the JSON payload's fields,
    nested keys joined with '.' and list items as key.0, key.1, ... in order of first appearance;
    two fields that would share a column (`a.b` beside `a: {b}`) are InvalidArgument.
    jsonl: one JSON object per message, `{"log_time": ns, "publish_time": ns, "message": payload}`,
    the payload as recorded (nested, typed)."""
    if fmt not in EXPORT_FORMATS:
        raise InvalidArgument(f"export format {fmt!r}: one of {', '.join(EXPORT_FORMATS)}")
    rows = _topic_rows(McapFile(path), topic)
    write = _write_csv if fmt == "csv" else _write_jsonl
    if not isinstance(out, (str, os.PathLike)):
        write(out, rows)
        return len(rows)
    with whole(out) as partial, open(partial, "w", newline="") as f:
        write(f, rows)
    return len(rows)


def export_csv(path, topic: str, out) -> int:
    """`export(path, topic, out, "csv")`."""
    return export(path, topic, out, "csv")


def export_jsonl(path, topic: str, out) -> int:
    """`export(path, topic, out, "jsonl")`."""
    return export(path, topic, out, "jsonl")


def _topic_rows(log: McapFile, topic: str) -> list[tuple[int, int, object]]:
    """(log_time, publish_time, decoded JSON payload) of every message on `topic`, in file order;
    NotFound (naming the topics there are) when the log has no such topic."""
    rows, topics = [], set()
    for schema, channel, msg in log.records():
        topics.add(channel.topic)
        if channel.topic != topic:
            continue
        if channel.message_encoding != "json":
            raise InvalidArgument(f"{log.path}: topic {topic} is {channel.message_encoding!r}, "
                                  "only JSON messages can be exported")
        try:
            payload = msgspec.json.decode(msg.data)
        except (msgspec.DecodeError, RecursionError) as e:     # RecursionError: nested too deep to read
            raise LogCorrupt(f"{log.path}: {topic} message at log time {msg.log_time} is not "
                             f"JSON that can be read: {e}") from None
        rows.append((msg.log_time, msg.publish_time, payload))
    if topic not in topics:
        raise NotFound(f"{log.path} has no topic {topic!r}; it has: {', '.join(sorted(topics)) or 'none'}")
    return rows


FLAT_DEPTH = 32    # CSV columns for fields nested this deep; below it, the rest of a value is one JSON cell


def _flatten(value, prefix: str = "", depth: int = 0) -> dict:
    """The CSV cells of a payload; InvalidArgument where two fields would share a column
    ({"a.b": 1, "a": {"b": 2}}), rather than one silently replacing the other. An empty list or
    object adds no cell: written as `[]` in a column of its own, it left that column empty on
    the rows where the list held something (those went to `a.0`)."""
    if depth < FLAT_DEPTH and isinstance(value, (dict, list)) and not value and prefix:
        return {}
    if depth < FLAT_DEPTH and isinstance(value, (dict, list)) and value:
        items = value.items() if isinstance(value, dict) else enumerate(value)
        cells = {}
        for key, item in items:
            for column, cell in _flatten(item, f"{prefix}{key}.", depth + 1).items():
                if column in cells:
                    raise InvalidArgument(f"two fields are both column {column!r} in CSV: export "
                                          "this topic as JSON lines (--jsonl)")
                cells[column] = cell
        return cells
    return {prefix[:-1] or "value": _cell(value)}


def _flatten_at(log_time: int, payload) -> dict:
    try:
        cells = _flatten(payload)
        if {"log_time", "publish_time"} & cells.keys():
            raise InvalidArgument("a field is named log_time or publish_time, the columns of the "
                                  "record's times: export this topic as JSON lines (--jsonl)")
    except InvalidArgument as e:
        raise InvalidArgument(f"the message at log time {log_time}: {e}") from None
    return cells


def _cell(value):
    """CSV text of a JSON leaf: JSON spelling for booleans, empty for null, [] / {} as such."""
    if value is None:
        return ""
    if isinstance(value, (bool, list, dict)):
        return msgspec.json.encode(value).decode()
    return value


def _write_csv(f: TextIO, rows: list) -> None:
    flat = [{"log_time": log_time, "publish_time": publish_time, **_flatten_at(log_time, payload)}
            for log_time, publish_time, payload in rows]
    columns = {"log_time": None, "publish_time": None}
    for row in flat:
        columns.update(dict.fromkeys(row))
    writer = csv.DictWriter(f, fieldnames=list(columns), restval="", lineterminator="\n")
    writer.writeheader()
    writer.writerows(flat)


def _write_jsonl(f: TextIO, rows: list) -> None:
    for log_time, publish_time, payload in rows:
        f.write(msgspec.json.encode({"log_time": log_time, "publish_time": publish_time,
                                     "message": payload}).decode())
        f.write("\n")


def recover(path, out) -> int:
    """Rewrite every readable message of `path` into a valid, indexed (chunked) MCAP at `out`,
    with the same schemas, channels, metadata and header; returns the number of messages.
    Where reading passed over a damaged stretch, each robot seen so far gets a damage note on
    its log topic there (so that `replay --rerun` and `log info` see the hole), and a "recovered"
    metadata record says what was skipped and where reading stopped.

    Written under a temporary name and renamed, so `out` never holds half a file."""
    log = McapFile(path)
    out = Path(out)
    if log.being_written:
        raise InvalidArgument(f"recover {log.path}: it is still being written ({BEING_WRITTEN}): nothing to recover yet")
    if out.resolve() == log.path.resolve():
        raise InvalidArgument(f"recover {log.path}: the output must be another file (e.g. --out "
                              f"{log.path.with_suffix('.recovered.mcap')})")
    header, metadata, attachments = log.header(), log.metadata_records(), log.attachments()
    count = 0
    with whole(out) as partial, open(partial, "wb") as f:
        writer = Writer(f, enable_data_crcs=True)
        writer.start(header.profile, header.library)
        for name, data in metadata:
            writer.add_metadata(name, data)
        for a in attachments:
            writer.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        schema_ids, channel_ids, notes = {0: 0}, {}, _Notes(writer)
        for schema, channel, msg in log.records():
            notes.after_skips(log.skipped, msg.log_time)
            notes.saw(channel.topic)
            if schema is not None and schema.id not in schema_ids:
                schema_ids[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channel_ids:
                channel_ids[channel.id] = writer.register_channel(
                    channel.topic, channel.message_encoding, schema_ids[channel.schema_id],
                    dict(channel.metadata))
            writer.add_message(channel_ids[channel.id], msg.log_time, msg.data, msg.publish_time,
                               msg.sequence)
            count += 1
        if log.damage:
            writer.add_metadata("recovered", {"source": str(log.path), "skipped": "; ".join(log.skipped),
                                              "stopped": log.stopped})
        writer.finish()
    return count


class _Notes:
    """`recover`'s damage notes: one per robot seen so far at each stretch the reading skipped."""

    def __init__(self, writer: Writer):
        self.writer, self.robots, self.noted = writer, set(), 0
        self._schema, self._channels = None, {}

    def saw(self, topic: str) -> None:
        try:
            self.robots.add(keys.parse(topic).robot)
        except ProtocolError:
            pass

    def after_skips(self, skipped: list, log_time: int) -> None:
        """Before the message at `log_time`: a note per robot if a stretch was skipped since the last."""
        if len(skipped) == self.noted:
            return
        self.noted = len(skipped)
        note = messages.encode(damage_note(skipped[-1]))
        for robot in sorted(self.robots):
            self.writer.add_message(self._channel(keys.robot_key(robot, keys.LOG)), log_time, note, log_time, 0)

    def _channel(self, topic: str) -> int:
        if self._schema is None:
            self._schema = self.writer.register_schema(messages.schema_name(messages.Log), "jsonschema",
                                                       messages.json_schema(messages.Log))
        if topic not in self._channels:
            self._channels[topic] = self.writer.register_channel(topic, "json", self._schema)
        return self._channels[topic]

"""Session logs: an MCAP writer that survives a kill -9 of the process that writes it.

The file is chunked and indexed, as Foxglove's indexed reader (and mcap's `SeekingReader`) need:
an unchunked MCAP has no chunk or message index, so they read no message from it and the app
refuses to load one over 1 GB. The mcap library's default writer closes a chunk only at 1 MiB,
so a service killed with kill -9 would lose everything since the last one (a 0-byte file for
a short run). Here a chunk is closed, with its message indexes, and handed
to the operating system every `flush_interval_s` (50 ms; also when no message arrives) or at
CHUNK_BYTES, whichever comes first, by a background thread; so a killed process loses at most
the chunk in progress. The page cache outlives the process, so no fsync is needed for that
guarantee (it would be for power loss). Chunks are zstd-compressed (`compression`); closing
writes the chunk indexes, statistics and summary. A write error (a full disk) shows when the
chunk is written, at the next flush, not at the message. An owner that already has a thread of its own for the file (service/journal.py) passes
`flush_interval_s=None` and calls `flush()` itself. `service.logfile` reads such a file back up
to where it was cut (and past any damaged chunk) and `recover` rebuilds its index.

Protocol messages are JSON (message encoding "json") with their JSON Schema registered (schema
encoding "jsonschema"); `write_encoded` takes any other encoding with its own schema (the
Foxglove channels: protobuf with foxglove-sdk's descriptors, service/foxglove_view.py), `attach`
an attachment and `add_metadata` a metadata record. Writes may come from several threads, so
every write holds one lock.

A file that cannot be created or written (read-only directory, disk full) raises LogUnwritable,
a fresh one each time: re-raising one stored exception grows its traceback with every raise.
After the first failure the recorder writes nothing more, since what follows a torn record
could not be read anyway.
"""

import importlib.metadata
import os
import threading
from datetime import datetime
from pathlib import Path
from typing import BinaryIO, Callable, NoReturn, Protocol

from mcap.writer import CompressionType, Writer

from robots.protocol import keys, messages
from skills.errors import SkillError
from skills.files import free_name
from skills.mcap_file import hold

PERMISSIVE_SCHEMA = b'{"type": "object"}'
LOG_TIME_MAX = 2**63 - 1      # ns: MCAP's times are uint64, most readers' int64
CHUNK_BYTES = 256 * 1024      # a chunk closes at this size even between flushes
COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


class SchemaDef(Protocol):
    """A schema record's content (foxglove.Schema is one)."""

    name: str
    encoding: str
    data: bytes


class LogUnwritable(SkillError):
    """A log file cannot be created or written; `reason` is the operating system's word for why
    (e.g. "No space left on device"), the same for every file that fails for that cause."""

    code = "LogUnwritable"

    def __init__(self, path, reason: str):
        super().__init__(f"{path}: cannot write the log: {reason}")
        self.path, self.reason = Path(path), reason


def create_new(path: Path) -> BinaryIO:
    """Exclusive creation: a log is never overwritten (session_path picks a name that is free);
    held (skills/mcap_file.py `hold`) until closed, so readers can tell it is still being written.
    It is held under a hidden name first and then linked into place, so that no reader finds it
    under its own name unheld and takes it for a killed writer's."""
    path = Path(path)
    hidden = path.with_name(f".{path.name}.{os.getpid()}.new")
    file = open(hidden, "xb")
    try:
        hold(file)
        os.link(hidden, path)        # FileExistsError, as "xb" would: never overwritten
    except FileExistsError:
        file.close()
        raise
    except OSError:          # a file system without flock or hard links: the log works, readers cannot tell
        file.close()
        file = open(path, "xb")
    finally:
        hidden.unlink(missing_ok=True)
    return file


def make_dir(path: Path) -> None:
    """The log directory and its parents; LogUnwritable if one cannot be made."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except FileExistsError:      # mkdir's word for "a file of that name is in the way"
        raise LogUnwritable(path, f"{path} is not a directory") from None
    except OSError as e:
        raise LogUnwritable(path, _reason(e)) from None


def _reason(error: OSError) -> str:
    return error.strerror or str(error)


def _library() -> str:
    """The header's writer name, so a log says which release wrote it."""
    try:
        return f"skill-cascade {importlib.metadata.version('skill-cascade')}"
    except importlib.metadata.PackageNotFoundError:    # run from a source tree, not installed
        return "skill-cascade"


class Recorder:
    """`with Recorder(path) as rec: rec.write(topic, schema_name, payload, log_time_ns)`.

    `metadata` (str -> str, e.g. robot, skill, goal id, service version) is stored as one MCAP
    metadata record named "session". Closing writes the summary; a file whose writer died
    without closing is still readable with `service.logfile`. `opener(path)` creates the file
    (a buffered binary file object; tests pass one that stalls or fails). `compression`: of the
    chunks, "zstd", "lz4" or "none"."""

    def __init__(self, path, *, flush_interval_s: float | None = 0.05, metadata: dict | None = None,
                 opener: Callable[[Path], BinaryIO] = create_new, compression: str = "zstd"):
        if flush_interval_s is not None and not flush_interval_s > 0:
            raise ValueError(f"flush_interval_s must be > 0 or None, got {flush_interval_s}")
        if compression not in COMPRESSION:
            raise ValueError(f"compression must be one of {', '.join(COMPRESSION)}, got {compression!r}")
        self.path = Path(path)
        self._lock = threading.Lock()
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str], int] = {}
        self._sequence: dict[int, int] = {}
        self._dirty = False
        self._closed = False
        self._failed = ""             # why writing stopped; "" while it works
        self._file = self._create(opener)
        try:
            # The data section's CRC in the data end: a reader then sees damage that no record's own
            # check would (service/logfile.py).
            self._writer = Writer(self._file, chunk_size=CHUNK_BYTES, compression=COMPRESSION[compression],
                                  enable_data_crcs=True)
            self._writer.start(profile="", library=_library())
            if metadata:
                self._writer.add_metadata("session", {str(k): str(v) for k, v in metadata.items()})
            # The header is on disk at once: even a recorder killed before its first message
            # leaves a file that reads as an empty log rather than as "not an MCAP file".
            self._file.flush()
        except OSError as e:
            self._closed = True
            self._close_file()
            raise LogUnwritable(self.path, _reason(e)) from None
        self._stop = threading.Event()
        self._flusher = None
        if flush_interval_s is not None:
            self._flusher = threading.Thread(target=self._flush_loop, args=(flush_interval_s,),
                                             name=f"mcap-flush {self.path.name}", daemon=True)
            self._flusher.start()

    def _create(self, opener) -> BinaryIO:
        make_dir(self.path.parent)
        try:
            return opener(self.path)
        except OSError as e:
            raise LogUnwritable(self.path, _reason(e)) from None

    def write(self, topic: str, schema_name: str, payload: bytes, log_time_ns: int,
              publish_time_ns: int | None = None) -> None:
        """Append one JSON message; its schema and channel are registered on first use.

        `schema_name` is the Zenoh encoding's schema (e.g. "cascade.RobotState"); a name the
        protocol does not know gets a permissive object schema, and "" no schema at all."""
        self._add(topic, schema_name, lambda: self._register_channel(topic, schema_name), payload,
                  log_time_ns, publish_time_ns)

    def write_encoded(self, topic: str, schema: SchemaDef, message_encoding: str, payload: bytes,
                      log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Append one message of any encoding with its own schema (e.g. a foxglove-sdk message:
        `schema=fm.JointStates.get_schema()`, "protobuf", `msg.encode()`)."""
        def register() -> int:
            schema_id = self._schemas.get(schema.name)
            if schema_id is None:
                schema_id = self._writer.register_schema(schema.name, schema.encoding, bytes(schema.data))
                self._schemas[schema.name] = schema_id
            return self._new_channel(topic, schema.name, message_encoding, schema_id)
        self._add(topic, schema.name, register, payload, log_time_ns, publish_time_ns)

    def _add(self, topic: str, schema_name: str, register: Callable[[], int], payload: bytes,
             log_time_ns: int, publish_time_ns: int | None) -> None:
        for name, value in (("log time", log_time_ns), ("publish time", publish_time_ns)):
            if value is not None and not 0 <= value <= LOG_TIME_MAX:   # in the chunk it would spoil the chunk
                raise ValueError(f"{topic}: {name} {value} ns is outside 0 .. {LOG_TIME_MAX}")
        with self._lock:
            self._check_open()
            try:
                channel_id = self._channels.get((topic, schema_name))
                if channel_id is None:
                    channel_id = register()
                sequence = self._sequence[channel_id]
                self._sequence[channel_id] = sequence + 1
                self._writer.add_message(channel_id, log_time=log_time_ns, data=bytes(payload),
                                         publish_time=log_time_ns if publish_time_ns is None
                                         else publish_time_ns, sequence=sequence)
            except OSError as e:
                self._fail(e)
            self._dirty = True

    def attach(self, name: str, media_type: str, data: bytes, log_time_ns: int) -> None:
        """An MCAP attachment (e.g. the driver's URDF), listed in the summary's attachment index."""
        with self._lock:
            self._check_open()
            try:
                self._writer.add_attachment(log_time_ns, log_time_ns, name, media_type, bytes(data))
            except OSError as e:
                self._fail(e)
            self._dirty = True

    def add_metadata(self, name: str, values: dict) -> None:
        """One more MCAP metadata record (str -> str), e.g. which clock the log times are."""
        with self._lock:
            self._check_open()
            try:
                self._writer.add_metadata(name, {str(k): str(v) for k, v in values.items()})
            except OSError as e:
                self._fail(e)
            self._dirty = True

    def write_message(self, topic: str, msg, log_time_ns: int) -> None:
        """Append a protocol message (validated like a wire message); its publish time is the
        sender's `timestamp` when it has one."""
        stamp = getattr(msg, "timestamp", None)
        publish = stamp.sec * 1_000_000_000 + stamp.nsec if isinstance(stamp, messages.Time) else None
        self.write(topic, messages.schema_name(type(msg)), messages.encode(msg), log_time_ns, publish)

    def flush(self) -> None:
        """Close the chunk in progress (with its message index) and hand what was written to
        the operating system (what a kill -9 then cannot lose)."""
        with self._lock:
            self._check_open()
            if not self._dirty:
                return
            try:
                self._writer.flush()
            except OSError as e:
                self._fail(e)
            self._dirty = False

    def close(self) -> None:
        """Write the summary and close the file; idempotent. A file that failed is closed as it
        is (readable up to the failure) and LogUnwritable says why."""
        if self._closed:
            return
        self._stop.set()
        if self._flusher is not None:
            self._flusher.join()
        with self._lock:
            self._closed = True
            try:
                if not self._failed:
                    self._writer.finish()
            except OSError as e:
                self._failed = _reason(e)
            finally:
                self._close_file()
        if self._failed:
            raise LogUnwritable(self.path, self._failed)

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _register_channel(self, topic: str, schema_name: str) -> int:
        schema_id = 0   # MCAP's "no schema": allowed for self-describing JSON
        if schema_name:
            schema_id = self._schemas.get(schema_name)
            if schema_id is None:
                cls = messages.BY_SCHEMA.get(schema_name)
                data = messages.json_schema(cls) if cls else PERMISSIVE_SCHEMA
                schema_id = self._writer.register_schema(schema_name, "jsonschema", data)
                self._schemas[schema_name] = schema_id
        return self._new_channel(topic, schema_name, "json", schema_id)

    def _new_channel(self, topic: str, schema_name: str, message_encoding: str, schema_id: int) -> int:
        channel_id = self._writer.register_channel(topic, message_encoding, schema_id)
        self._channels[(topic, schema_name)] = channel_id
        self._sequence[channel_id] = 0
        return channel_id

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"{self.path}: write to a closed Recorder")
        if self._failed:
            raise LogUnwritable(self.path, self._failed)

    def _fail(self, error: OSError) -> NoReturn:
        self._failed = _reason(error)
        raise LogUnwritable(self.path, self._failed) from None

    def _close_file(self) -> None:
        """Close the file even when its buffer cannot be flushed (the descriptor is released
        either way); the flush's error is the failure already noted, or a new one."""
        try:
            self._file.close()
        except OSError as e:
            self._failed = self._failed or _reason(e)

    def _flush_loop(self, interval: float) -> None:
        # Event.wait returns early on close, so closing never waits a whole interval.
        while not self._stop.wait(interval):
            try:
                self.flush()
            except LogUnwritable:     # e.g. disk full: reported by the next write or close
                return


def session_path(log_dir, robot: str, skill: str, goal_id: str, started_at) -> Path:
    """`<log_dir>/<YYYYmmdd-HHMMSS>_<robot>_<skill>_<goal_id>.mcap`: one file per goal.

    `started_at` is a datetime or Unix seconds (shown in local time, as a person looks for it)."""
    parts = (keys.check_robot(robot), keys.check_id(skill, "skill name"),
             keys.check_id(goal_id, "goal id"))
    return _free(Path(log_dir), _stamp(started_at), parts)


def service_run_path(log_dir, service: str, started_at) -> Path:
    """`<log_dir>/<YYYYmmdd-HHMMSS>_<service>.mcap`: one file per service run."""
    return _free(Path(log_dir), _stamp(started_at), (keys.check_id(service, "service name"),))


def _stamp(started_at) -> str:
    when = started_at if isinstance(started_at, datetime) else datetime.fromtimestamp(started_at)
    return when.strftime("%Y%m%d-%H%M%S")


def _free(log_dir: Path, stamp: str, parts: tuple) -> Path:
    """The name, or with `-2`, `-3`, ... when a run in the same second already has it."""
    return free_name(log_dir / ("_".join((stamp, *parts)) + ".mcap"))

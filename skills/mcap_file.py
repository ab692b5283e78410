"""Reading MCAP files back: finished files and files whose writer was killed.

Records are read front to back, each on its own and checked: a chunk's CRC and its length
against its fields, an index's length, an attachment's CRC, and at the data end the data
section's CRC. A damaged record is skipped: reading goes on at the record its length points to
if that one reads whole, else at the next chunk, attachment or metadata record that does (one
with its own CRC, or followed by another record that reads whole). Reading stops at a record
cut short, or at the end of a file with no data end: where a killed writer's file ends.
Everything before is intact, because the project's recorder only ever appends whole records
(service/recorder.py). `skipped` and `stopped` (together `damage`) say what was passed over and
where reading stopped. Messages come back in file order, which is the order they were
recorded. A finished file's summary also names the channels and schemas of messages whose chunk
of first use was skipped, and indexes its metadata.

A writer holds an exclusive `flock` on its file until it closes it (`hold`; the kernel drops it
when the writer dies), so that a reader can tell a file still being written from one whose writer
was killed (`McapFile.being_written`).

Nothing here knows the wire protocol: the session-log tools (service/logfile.py) and the demo
reader (skills/demo_mcap.py) both read through `McapFile` and `read_messages`.
"""

import fcntl
import io
import mmap
import re
import struct
import zlib
from pathlib import Path
from typing import Iterator, NamedTuple

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader, make_reader
from mcap.records import (Attachment, Channel, Chunk, DataEnd, Header, Message, MessageIndex, Metadata,
                          Schema)
from mcap.stream_reader import breakup_chunk
from zstandard import ZstdError

from skills.errors import InvalidArgument, NotFound, SkillError

MAGIC = b"\x89MCAP0\r\n"
# A damaged length field must not make the reader allocate gigabytes: protocol messages are at
# most 64 KiB and our records never reach this.
RECORD_SIZE_LIMIT = 64 * 2**20
FRAME = struct.Struct("<BQ")      # a record's opcode and content length
# The records of a data section, each read by its class; a writer's summary follows its data end.
READERS = {Opcode.HEADER: Header, Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel, Opcode.MESSAGE: Message,
           Opcode.CHUNK: Chunk, Opcode.MESSAGE_INDEX: MessageIndex, Opcode.ATTACHMENT: Attachment,
           Opcode.METADATA: Metadata, Opcode.DATA_END: DataEnd}
PRIVATE = 0x80                    # opcodes from here on are private records, which a reader skips
# Where a damaged stretch may end: a record that carries its own CRC or is followed by another.
RESUMES = re.compile(b"[" + bytes([Opcode.CHUNK, Opcode.ATTACHMENT, Opcode.METADATA]) + b"]")
# What a damaged record raises inside the mcap reader: CRC errors are ValueErrors, a cut string
# is a UnicodeDecodeError, a damaged compressed chunk a ZstdError (lz4: RuntimeError), a field
# read past the record's end a struct.error or EndOfFile (an McapError), and a length field that
# names gigabytes a MemoryError or an OverflowError.
DAMAGE = (McapError, struct.error, ValueError, KeyError, ZstdError, RuntimeError, MemoryError, OverflowError)
TRUNCATED = "the file is truncated (no footer)"
CUT = "a record runs past the end of the file"
NOTHING_YET = "its writer has written nothing yet"


def hold(file) -> None:
    """The writer's claim on a file it has just created, until it closes it or dies."""
    fcntl.flock(file.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)


def being_written(path) -> bool:
    """Whether a writer still holds `path` open (see `hold`)."""
    try:
        with open(path, "rb") as f:
            fcntl.flock(f.fileno(), fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    except OSError:
        return False
    return False


class LogCorrupt(SkillError):
    """A file is not an MCAP log, or is damaged beyond what can be read."""

    code = "LogCorrupt"


class LogMessage(NamedTuple):
    topic: str
    schema_name: str        # "" for a channel without schema
    encoding: str           # the channel's message encoding, "json" for the recorder's logs
    data: bytes
    log_time_ns: int
    publish_time_ns: int
    sequence: int


class McapFile:
    """One file: checked at once, then read in passes."""

    def __init__(self, path):
        self.path = Path(path)
        if not self.path.exists():
            raise NotFound(f"{self.path}: no such log file")
        if not self.path.is_file():
            raise InvalidArgument(f"{self.path} is not a file; pass an .mcap log")
        with open(self.path, "rb") as f:
            head = f.read(len(MAGIC))
        self._started = head == MAGIC
        self.skipped: list[str] = []   # the damaged stretches the last `records()` passed over
        self.stopped = ""              # where it stopped short of the data's end, and why
        if self._started:
            self._summary = self._read_summary()
            self.complete = self._summary is not None
            self.being_written = not self.complete and being_written(self.path)
        elif MAGIC.startswith(head) and being_written(self.path):
            # just created: its writer has not flushed its magic yet, so it holds nothing so far
            self._summary, self.complete, self.being_written = None, False, True
        elif not head:
            raise LogCorrupt(f"{self.path} is empty: its writer stopped before writing anything "
                             "(a chunked writer killed with kill -9 leaves this); nothing to read")
        elif MAGIC.startswith(head):
            raise LogCorrupt(f"{self.path} ends inside the MCAP magic ({len(head)} of its {len(MAGIC)} bytes): "
                             "its writer stopped before writing its header; nothing to read")
        else:
            raise LogCorrupt(f"{self.path} is not an MCAP file (it does not start with the MCAP magic)")

    @property
    def damage(self) -> str:
        """What the last `records()` skipped and where it stopped ("" when it read every record whole)."""
        return "; ".join([*self.skipped, *([self.stopped] if self.stopped else [])])

    def _read_summary(self):
        """The summary a finished writer leaves at the end (valid footer and summary), else None."""
        with open(self.path, "rb") as f:
            try:
                return make_reader(f).get_summary()
            except (*DAMAGE, OSError):   # OSError: a file shorter than a footer
                return None

    def records(self) -> Iterator:
        """(schema or None, channel, message) mcap records, in file order, past any damage."""
        self.skipped, self.stopped = [], ""
        schemas = dict(self._summary.schemas) if self.complete else {}
        channels = dict(self._summary.channels) if self.complete else {}
        orphans = 0          # messages whose channel or schema record was in a skipped stretch
        for record in self._scan():
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is None or (channel.schema_id and channel.schema_id not in schemas):
                    orphans += 1
                    continue
                yield schemas.get(channel.schema_id), channel, record
        if orphans:
            self.skipped.append(f"{orphans} messages name a channel or schema that no readable record defines "
                                "(its record was in a skipped stretch, or the message is damaged)")

    def _scan(self, noted: bool = True) -> Iterator:
        """The records of the data section, each checked (a chunk's records in its place), a
        damaged stretch skipped; noted in `skipped` and `stopped` unless not `noted`."""
        skipped = self.skipped if noted else []
        if not self._started:
            if noted:
                self.stopped = f"reading stopped at byte 0: {NOTHING_YET}"
            return
        private = []        # private records: noted unless the data section's CRC vouches for them
        with open(self.path, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as data:
            at, end = len(MAGIC), len(data)
            while at < end:
                records, after, why = _record_at(data, at)
                if records is None:
                    resume = _resume(data, at, after)
                    if resume is None:
                        if noted:
                            cut = why == CUT and not self.complete
                            self.stopped = f"reading stopped near byte {at}: {TRUNCATED if cut else why}"
                        return
                    skipped.append(f"bytes {at}-{resume} skipped ({why})")
                    at = resume
                    continue
                if data[at] >= PRIVATE:
                    private.append(f"bytes {at}-{after} skipped (a private record, opcode 0x{data[at]:02x})")
                for record in records:
                    if isinstance(record, DataEnd):
                        if noted:      # the CRC of the whole data section: once, for the pass that notes
                            skipped += self._data_end(data, at, record, skipped, private)
                        return
                    yield record
                at = after
            if noted:      # the file ends between two records, with no data end: a killed writer's
                self.stopped = f"reading stopped at byte {end}: {TRUNCATED}"
                skipped += private

    def _data_end(self, data, at: int, record: DataEnd, skipped: list, private: list) -> list[str]:
        """What the data end adds to what was skipped: the data section's CRC, where it does not
        match and nothing was skipped to explain it (damage no record's own check caught), and a
        summary that the writer wrote and that does not read."""
        notes = []
        crc_matches = record.data_section_crc == 0 or _crc32(data, at) == record.data_section_crc
        if not crc_matches and not skipped:
            notes.append(f"the data section's CRC does not match (damage before byte {at} that no record's "
                         "own check caught)")
        if not crc_matches or record.data_section_crc == 0:
            notes += private
        if not self.complete:
            notes.append("the writer finished (its data end is there), but its summary or footer is damaged")
        return notes

    def metadata(self) -> dict[str, dict[str, str]]:
        """By name; a name written twice (a per-run log's `clock` per goal) keeps its last record."""
        return dict(self.metadata_records())

    def metadata_records(self) -> list[tuple[str, dict[str, str]]]:
        """Every metadata record, in file order (a finished file's through its index)."""
        found = self._indexed("iter_metadata")
        if found is None:
            found = [r for r in self._scan(noted=False) if isinstance(r, Metadata)]
        return [(r.name, dict(r.metadata)) for r in found]

    def attachments(self) -> list:
        """Every attachment record (e.g. a driver's URDF), in file order."""
        found = self._indexed("iter_attachments")
        return found if found is not None else [r for r in self._scan(noted=False) if isinstance(r, Attachment)]

    def _indexed(self, what: str) -> list | None:
        """A finished file's records through its summary's index; None without one, or when they are damaged."""
        if not self.complete:
            return None
        with open(self.path, "rb") as f:
            try:
                return list(getattr(SeekingReader(f, validate_crcs=True, record_size_limit=RECORD_SIZE_LIMIT), what)())
            except DAMAGE:
                return None

    def header(self) -> Header:
        first = next(self._scan(noted=False), None)
        if not isinstance(first, Header):
            raise LogCorrupt(f"{self.path}: no MCAP header record after the magic; nothing to read")
        return first


def _record_at(data, at: int) -> tuple[list | None, int, str]:
    """(the records of the top-level record at byte `at` or None, the byte after it as its frame
    says, why it is None)."""
    if at + FRAME.size > len(data):
        return None, len(data), CUT
    opcode, length = FRAME.unpack_from(data, at)
    after = at + FRAME.size + length
    if length > RECORD_SIZE_LIMIT or (opcode not in READERS and opcode < PRIVATE):
        return None, after, f"no MCAP record there (opcode 0x{opcode:02x}, length {length})"
    if after > len(data):
        return None, after, CUT
    try:
        return _decode(opcode, data[at + FRAME.size:after]), after, ""
    except DAMAGE as e:
        return None, after, f"{'struct.error' if isinstance(e, struct.error) else type(e).__name__}: {e}"


def _decode(opcode: int, body: bytes) -> list:
    """The records one top-level record holds: a chunk's, or itself; none for an index or a
    private record. A chunk or an index must fill its length exactly (the writer pads neither),
    a chunk and an attachment must match their CRCs."""
    if opcode >= PRIVATE:
        return []
    stream = ReadDataStream(io.BytesIO(body))
    if opcode == Opcode.MESSAGE:
        return [Message.read(stream, len(body))]
    record = READERS[opcode].read(stream)
    if stream.count > len(body) or (opcode in (Opcode.CHUNK, Opcode.MESSAGE_INDEX) and stream.count != len(body)):
        raise ValueError(f"the record's fields take {stream.count} bytes, its length says {len(body)}")
    if opcode == Opcode.CHUNK:
        return breakup_chunk(record, validate_crc=True)
    if opcode == Opcode.ATTACHMENT:
        crc = struct.unpack_from("<I", body, len(body) - 4)[0]
        if crc and zlib.crc32(body[:-4]) != crc:
            raise ValueError("the attachment's CRC does not match")
    return [] if opcode == Opcode.MESSAGE_INDEX else [record]


def _resume(data, at: int, after: int) -> int | None:
    """Where to go on after a damaged record at `at`: the record its length points to if that
    reads whole (the damage was inside it), else the next place a record reads whole with its
    own CRC or with another whole record after it; None for neither."""
    if after < len(data) and _record_at(data, after)[0] is not None:
        return after
    for candidate in RESUMES.finditer(data, at + 1):
        start = candidate.start()
        records, end, _ = _record_at(data, start)
        if records is not None and (_has_crc(data, start) or end == len(data) or _record_at(data, end)[0] is not None):
            return start
    return None


def _has_crc(data, at: int) -> bool:
    """Whether the chunk or attachment at `at` carries a CRC, which its reading checked: without
    one, bytes that happen to parse could pass for it."""
    opcode, length = FRAME.unpack_from(data, at)
    if opcode == Opcode.CHUNK:       # after the message start and end times and the uncompressed size
        return struct.unpack_from("<I", data, at + FRAME.size + 24)[0] != 0
    if opcode == Opcode.ATTACHMENT:  # the last four bytes
        return struct.unpack_from("<I", data, at + FRAME.size + length - 4)[0] != 0
    return False


def _crc32(data, end: int, step: int = 1 << 24) -> int:
    """The CRC-32 of data[:end], a piece at a time (a log may be gigabytes)."""
    view, crc = memoryview(data), 0
    try:
        for start in range(0, end, step):
            crc = zlib.crc32(view[start:min(start + step, end)], crc)
    finally:
        view.release()
    return crc


def read_messages(path) -> Iterator[LogMessage]:
    """Every readable message of a finished or unfinished file, in file order.

    The file is checked when this is called (NotFound, LogCorrupt), not at the first message."""
    log = McapFile(path)
    return (message(schema, channel, msg) for schema, channel, msg in log.records())


def message(schema, channel, msg) -> LogMessage:
    """A LogMessage of one mcap (schema, channel, message) record."""
    return LogMessage(channel.topic, schema.name if schema else "", channel.message_encoding,
                      msg.data, msg.log_time, msg.publish_time, msg.sequence)

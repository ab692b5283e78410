"""Reading MCAP files back: finished files and files whose writer was killed.

Messages are read front to back with `NonSeekingReader`, CRCs checked, which stops at the
first damaged or truncated record; everything before it is intact, because the project's
recorder only ever appends whole records (service/recorder.py). A file whose writer died has
no summary; a finished one's summary and footer also serve its metadata index. Messages come
back in file order, which is the order they were recorded.

Nothing here knows the wire protocol: the session-log tools (service/logfile.py) and the demo
reader (skills/demo_mcap.py) both read through `McapFile` and `read_messages`.
"""

import struct
from pathlib import Path
from typing import Iterator, NamedTuple

from mcap.exceptions import EndOfFile, McapError
from mcap.reader import NonSeekingReader, SeekingReader, make_reader
from mcap.records import Header
from mcap.stream_reader import StreamReader
from zstandard import ZstdError

from skills.errors import InvalidArgument, NotFound, SkillError

MAGIC = b"\x89MCAP0\r\n"
# A damaged length field must not make the reader allocate gigabytes: protocol messages are at
# most 64 KiB and our records never reach this.
RECORD_SIZE_LIMIT = 64 * 2**20
# What a truncated or overwritten record raises inside the mcap reader: CRC errors are
# ValueErrors, a cut string is a UnicodeDecodeError, a damaged compressed chunk a ZstdError
# (lz4: RuntimeError), a message whose channel the damage took a KeyError, and a length field
# that names gigabytes in a finished file (read without the record size limit) a MemoryError or
# an OverflowError.
DAMAGE = (McapError, struct.error, ValueError, KeyError, ZstdError, RuntimeError, MemoryError, OverflowError)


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
    """One file: checked at once, then read in passes (a NonSeekingReader reads only once)."""

    def __init__(self, path):
        self.path = Path(path)
        if not self.path.exists():
            raise NotFound(f"{self.path}: no such log file")
        if not self.path.is_file():
            raise InvalidArgument(f"{self.path} is not a file; pass an .mcap log")
        with open(self.path, "rb") as f:
            head = f.read(len(MAGIC))
        if not head:
            raise LogCorrupt(f"{self.path} is empty: its writer stopped before writing anything "
                             "(a chunked writer killed with kill -9 leaves this); nothing to read")
        if head != MAGIC:
            raise LogCorrupt(f"{self.path} is not an MCAP file (it does not start with the MCAP magic)")
        self.complete = self._has_summary()
        self.damage = ""

    def _has_summary(self) -> bool:
        """A valid footer and summary at the end: only a writer that finished leaves them."""
        with open(self.path, "rb") as f:
            try:
                make_reader(f).get_summary()
                return True
            except (*DAMAGE, OSError):   # OSError: a file shorter than a footer
                return False

    def _reader(self, f, seeking: bool = False):
        """Messages front to back, finished file or not, CRCs checked (a damaged compressed chunk
        can decompress without error into other bytes): a seeking reader reads ahead, so damage
        in one chunk lost the messages of the chunk before it too. Metadata of a finished file
        through its index (`seeking`), without reading the chunks."""
        kind = SeekingReader if seeking and self.complete else NonSeekingReader
        return kind(f, validate_crcs=True, record_size_limit=RECORD_SIZE_LIMIT)

    def _guarded(self, records: Iterator, f) -> Iterator:
        """`records` up to the first damage; the damage is noted, not raised."""
        while True:
            try:
                item = next(records)
            except StopIteration:
                return
            except DAMAGE as e:
                # A short read is EndOfFile or, inside a fixed-size field, struct.error.
                cut = isinstance(e, (EndOfFile, struct.error))
                why = "the file is truncated (no footer)" if cut else f"{type(e).__name__}: {e}"
                self.damage = f"reading stopped near byte {f.tell()}: {why}"
                return
            yield item

    def records(self) -> Iterator:
        """(schema or None, channel, message) mcap records, in file order."""
        with open(self.path, "rb") as f:
            yield from self._guarded(self._reader(f).iter_messages(log_time_order=False), f)

    def metadata(self) -> dict[str, dict[str, str]]:
        """By name; a name written twice (a per-run log's `clock` per goal) keeps its last record."""
        return dict(self.metadata_records())

    def metadata_records(self) -> list[tuple[str, dict[str, str]]]:
        """Every metadata record, in file order."""
        with open(self.path, "rb") as f:
            return [(m.name, dict(m.metadata)) for m in self._guarded(self._reader(f, seeking=True).iter_metadata(), f)]

    def attachments(self) -> list:
        """Every attachment record (e.g. a driver's URDF), in file order."""
        with open(self.path, "rb") as f:
            return list(self._guarded(self._reader(f, seeking=True).iter_attachments(), f))

    def header(self) -> Header:
        with open(self.path, "rb") as f:
            first = next(self._guarded(StreamReader(f, record_size_limit=RECORD_SIZE_LIMIT).records, f), None)
        if not isinstance(first, Header):
            raise LogCorrupt(f"{self.path}: no MCAP header record after the magic; nothing to read")
        return first


def read_messages(path) -> Iterator[LogMessage]:
    """Every readable message of a finished or unfinished file, in file order.

    The file is checked when this is called (NotFound, LogCorrupt), not at the first message."""
    log = McapFile(path)
    return (message(schema, channel, msg) for schema, channel, msg in log.records())


def message(schema, channel, msg) -> LogMessage:
    """A LogMessage of one mcap (schema, channel, message) record."""
    return LogMessage(channel.topic, schema.name if schema else "", channel.message_encoding,
                      msg.data, msg.log_time, msg.publish_time, msg.sequence)

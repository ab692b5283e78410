"""Files that appear whole or not at all, and output paths checked before the work that fills them.

A reader (a user, `cascade train`, the service's store scan, a crash) must never find half a
file under the name it asked for: everything the project writes goes to a temporary name beside
the target and is renamed onto it when complete (os.replace: atomic within a filesystem)."""

import os
import stat
import tempfile
from contextlib import contextmanager
from pathlib import Path

from skills.errors import InvalidArgument


def is_number(text: str) -> bool:
    """Whether `text` is a whole number in ASCII digits, as version folders, `demo_<i>` groups and
    episode indices are named: str.isdigit() alone also takes '²', which int() refuses."""
    return text.isascii() and text.isdigit()


@contextmanager
def whole(path):
    """Yields a temporary path beside `path` to write; renamed onto `path` when the block ends
    without an error, removed otherwise. The temporary name keeps the suffix, which writers
    (h5py, matplotlib, the MCAP writer) go by, and contains "partial"."""
    path = Path(path)
    partial = path.with_name(f".{path.stem}.{os.getpid()}.partial{path.suffix}")
    try:
        yield partial
        os.replace(partial, path)
    finally:
        partial.unlink(missing_ok=True)


MAX_STORED_BYTES = 1 << 30    # a stored skill's file is KBs to MBs; no file of a version is larger


def read_regular(path, limit: int = MAX_STORED_BYTES) -> bytes:
    """The bytes of the regular file at `path` (a symlink to one included), at most `limit` of
    them; OSError otherwise. A FIFO in a version folder blocked its reader for good (the
    service's, with the store's lock held for every robot) and /dev/zero filled the memory."""
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)      # a FIFO's open would wait for a writer
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise OSError(f"{path}: not a regular file")
        if info.st_size > limit:
            raise OSError(f"{path}: {info.st_size} bytes, more than the {limit} a stored file may have")
        with os.fdopen(fd, "rb", closefd=False) as f:
            data = f.read(info.st_size + 1)      # (read(limit) would reserve the whole limit first)
        if len(data) > info.st_size:             # it grew while read: what it holds now is not what was checked
            raise OSError(f"{path}: changed while it was read")
        return data
    finally:
        os.close(fd)


def write_whole(path, text: str) -> Path:
    """`text` written to `path` through whole(): a reader finds the old file or the new one."""
    path = Path(path)
    with whole(path) as partial:
        partial.write_text(text)
    return path


def free_name(path) -> Path:
    """`path`, or <stem>-2, -3, ... beside it when a file already holds the name: never an
    existing file's (another run's log in the same second, an earlier failed recording)."""
    path = candidate = Path(path)
    n = 1
    while candidate.exists():
        n += 1
        candidate = path.with_name(f"{path.stem}-{n}{path.suffix}")
    return candidate


def check_new_file(path, force: bool = False, flag: str = "--out", reading=()) -> None:
    """check_writable, and: a file already at `path` is kept unless `force`, and a file being read
    (`reading`) is never the output, even with `force` (its export would replace it)."""
    path = Path(path)
    for source in reading:
        if path.exists() and path.resolve() == Path(source).resolve():
            raise InvalidArgument(f"{flag} {path} is the file being read; choose another {flag}")
    if path.exists() and not force and not path.is_dir():
        raise InvalidArgument(f"{flag} {path} exists; pass --force to overwrite it, or choose another {flag}")
    check_writable(path, flag)


def check_writable(path, flag: str = "--out", folder: bool = False) -> None:
    """InvalidArgument unless a file (or, with `folder`, files in a folder) can be created at
    `path`: the nearest existing folder on the way is a folder, and a file can be made in it
    (tried, not guessed from permissions, which root and read-only mounts make unreliable).
    Checked before a recording or a training, so that minutes of work are not lost to a path
    that was never writable. Nothing is left behind."""
    path = Path(path)
    if path.is_dir() and not folder:
        raise InvalidArgument(f"{flag} {path}: a folder is in the way; name a file")
    if path.exists() and not path.is_dir() and not path.is_file():     # replaced whole, it would be gone
        raise InvalidArgument(f"{flag} {path}: not a regular file (a device, a pipe or a socket); name a file")
    if path.exists() and not path.is_dir() and folder:
        raise InvalidArgument(f"{flag} {path}: a file is in the way; name a folder")
    existing = path if folder else path.parent
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise InvalidArgument(f"{flag} {path}: {existing} is a file, not a folder")
    try:
        with tempfile.TemporaryFile(dir=existing):
            pass
    except OSError as e:
        raise InvalidArgument(f"{flag} {path}: cannot write in {existing} ({e.strerror or e})") from None

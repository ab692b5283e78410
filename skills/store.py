"""The skill store's layout: `<store>/<name>/<version>/`, versions 1, 2, 3, ...

A new version is written into a hidden `.incoming-<version>-<pid>` directory and renamed into
place, so a reader never sees a half-written version. `<name>/.last-version` keeps the highest
number ever handed out, so a number is never given to a second artifact, even after the
leftovers of a writer that died were removed.

Concurrent writers are kept apart by two flocks, which the kernel releases when a process dies
(kill -9 included): the skill directory's, held only while a number is reserved or leftovers
are cleaned, and each writer's on its own incoming directory, held until that is renamed into
place. An incoming directory whose flock is free therefore belongs to a writer that is gone.
A writer creates and locks its directory under the skill's flock, and the cleaner looks under
it too, so the cleaner never sees a live writer's directory unlocked.
"""

import fcntl
import os
import re
import shutil
from contextlib import contextmanager
from pathlib import Path

from skills.errors import InvalidArgument, NotFound
from skills.files import is_number, whole

NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}\Z")   # \Z: "$" would also take a name ending in a newline
INCOMING = ".incoming-"
_INCOMING_NUMBER = re.compile(r"^\.incoming-(\d+)-\d+\Z")
LAST = ".last-version"


def check_name(name: str) -> str:
    if not isinstance(name, str) or not NAME.match(name) or is_number(name):
        raise InvalidArgument(f"skill name {name!r}: use 1-64 letters, digits, '_', '-', '.', "
                              "starting with a letter or digit, not all digits")
    return name


def check_store(store: Path) -> Path:
    """A store is a directory; one that does not exist yet is made when the first skill is saved."""
    store = Path(store)
    if store.exists() and not store.is_dir():
        raise InvalidArgument(f"store {store}: not a directory")
    blocking = next((p for p in store.parents if p.exists() and not p.is_dir()), None)
    if blocking is not None:        # it could never be made: nothing would ever be stored or served there
        raise InvalidArgument(f"store {store}: {blocking} is a file, not a folder")
    return store


def numbered(skill_dir: Path) -> list[int]:
    """Every version directory, complete or not, oldest first; none for a skill directory that
    is not there, or is removed while it is read (a running service's store is shared)."""
    try:
        return sorted(int(p.name) for p in skill_dir.iterdir() if is_number(p.name) and p.is_dir())
    except (FileNotFoundError, NotADirectoryError):
        return []


def versions(skill_dir: Path) -> list[int]:
    """Complete versions (those with a manifest), oldest first."""
    return [v for v in numbered(skill_dir) if (skill_dir / str(v) / "manifest.json").is_file()]


def resolve_version(path: Path) -> Path:
    """A version directory from either `<store>/<name>/<version>` or `<store>/<name>` (newest)."""
    if (path / "manifest.json").is_file():
        return path
    if is_number(path.name):
        if not path.is_dir():
            raise NotFound(f"{path}: no such skill version")
        return path
    found = versions(path)
    if not found:
        raise NotFound(f"{path}: no stored skill here (expected <store>/<name>[/<version>])")
    return path / str(found[-1])


def skill_dirs(store: Path) -> list[Path]:
    """The directories of the store that are named like skills, by name."""
    store = Path(store)
    if not store.is_dir():
        return []
    return [p for p in sorted(store.iterdir()) if p.is_dir() and NAME.match(p.name) and not is_number(p.name)]


def list_skills(store: Path) -> dict[str, list[int]]:
    return {p.name: found for p in skill_dirs(store) if (found := versions(p))}


def publish(store: Path, name: str, write) -> Path:
    """Create the next version of `name` and return its directory.

    `write(directory, version)` fills a hidden directory, which is then renamed into place.
    The number stays handed out if `write` fails or the process dies."""
    skill_dir = Path(store) / check_name(name)
    skill_dir.mkdir(parents=True, exist_ok=True)
    with _locked(skill_dir):
        _clean(skill_dir)
        version = _highest(skill_dir) + 1
        _record(skill_dir, version)
        incoming = skill_dir / f"{INCOMING}{version}-{os.getpid()}"
        incoming.mkdir()
        held = _try_lock(incoming)
    target = skill_dir / str(version)
    try:
        write(incoming, version)
        os.rename(incoming, target)
        return target
    finally:
        if incoming.exists():
            shutil.rmtree(incoming, ignore_errors=True)
        os.close(held)


def clean(store: Path) -> list[Path]:
    """Remove what writers that are gone left behind in every skill of `store`; returns the
    removed paths. A store this process may not write is left as it is, and so is a folder
    that no writer of ours made (no `.last-version`, no stored version): `--store` naming the
    wrong folder must not empty its numbered subfolders."""
    removed = []
    for skill_dir in skill_dirs(store):
        if not ((skill_dir / LAST).is_file() or versions(skill_dir)):
            continue
        try:
            with _locked(skill_dir):
                removed += _clean(skill_dir)
        except OSError:
            continue
    return removed


def _clean(skill_dir: Path) -> list[Path]:
    """With the skill's flock held. The counter is raised before anything is removed, so no
    removed number is handed out again."""
    leftovers = [p for p in sorted(skill_dir.iterdir()) if _left_over(p)]
    if leftovers and _highest(skill_dir) > _stored(skill_dir):
        _record(skill_dir, _highest(skill_dir))
    for path in leftovers:
        if path.is_dir():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink()
    return leftovers


def _left_over(path: Path) -> bool:
    """An incoming directory no live writer holds (a dead one's is never taken up again), an
    empty version directory (reserved by releases before `.last-version`), or an interrupted
    counter write. An entry gone by the time it is looked at (a writer renamed its incoming
    directory into place: it does that without the skill's lock) is not left over."""
    if path.name.startswith(INCOMING) and path.is_dir():
        try:
            held = _try_lock(path)
        except FileNotFoundError:
            return False
        if held is not None:
            os.close(held)
        return held is not None
    if is_number(path.name) and path.is_dir():
        return not any(path.iterdir())
    return path.name.startswith(LAST + ".")


def _highest(skill_dir: Path) -> int:
    """The highest number handed out: the counter, or what the directory shows (a store from
    before the counter, or one whose counter was lost)."""
    found = [int(m.group(1)) for p in skill_dir.iterdir() if (m := _INCOMING_NUMBER.match(p.name))]
    return max([_stored(skill_dir), *found, *numbered(skill_dir)])


def _stored(skill_dir: Path) -> int:
    try:
        return int((skill_dir / LAST).read_text())
    except (FileNotFoundError, ValueError):
        return 0


def _record(skill_dir: Path, number: int) -> None:
    """Replaced whole, so a writer killed half-way leaves the previous count, never a torn one."""
    with whole(skill_dir / LAST) as partial:
        partial.write_text(f"{number}\n")


@contextmanager
def _locked(directory: Path):
    fd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


def _try_lock(directory: Path) -> int | None:
    """An open descriptor holding `directory`'s flock, or None when someone else holds it."""
    fd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return fd
    except BlockingIOError:
        os.close(fd)
        return None

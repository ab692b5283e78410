"""The skill store's layout: `<store>/<name>/<version>/`, versions 1, 2, 3, ...

A new version is written into a hidden temporary directory and renamed into place, so a
reader never sees a half-written version and two writers never share a number.
"""

import os
import re
import shutil
import tempfile
from pathlib import Path

from skills.errors import InvalidArgument, NotFound

NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


def check_name(name: str) -> str:
    if not isinstance(name, str) or not NAME.match(name) or name.isdigit():
        raise InvalidArgument(f"skill name {name!r}: use 1-64 letters, digits, '_', '-', '.', "
                              "starting with a letter or digit, not all digits")
    return name


def versions(skill_dir: Path) -> list[int]:
    """Complete versions (those with a manifest), oldest first."""
    if not skill_dir.is_dir():
        return []
    return sorted(int(p.name) for p in skill_dir.iterdir()
                  if p.name.isdigit() and (p / "manifest.json").is_file())


def resolve_version(path: Path) -> Path:
    """A version directory from either `<store>/<name>/<version>` or `<store>/<name>` (newest)."""
    if (path / "manifest.json").is_file():
        return path
    if path.name.isdigit():
        if not path.is_dir():
            raise NotFound(f"{path}: no such skill version")
        return path
    found = versions(path)
    if not found:
        raise NotFound(f"{path}: no stored skill here (expected <store>/<name>[/<version>])")
    return path / str(found[-1])


def list_skills(store: Path) -> dict[str, list[int]]:
    store = Path(store)
    if not store.is_dir():
        return {}
    return {p.name: versions(p) for p in sorted(store.iterdir())
            if p.is_dir() and NAME.match(p.name) and versions(p)}


def publish(store: Path, name: str, write) -> Path:
    """Create the next version of `name` and return its directory.

    The number is reserved with an atomic mkdir; `write(tmpdir, version)` fills a hidden
    directory, which is then renamed over the reserved (empty) one. Until then the version has
    no manifest, so readers skip it."""
    skill_dir = Path(store) / check_name(name)
    skill_dir.mkdir(parents=True, exist_ok=True)
    version = _reserve(skill_dir)
    target = skill_dir / str(version)
    tmp = Path(tempfile.mkdtemp(prefix=".incoming-", dir=skill_dir))
    try:
        write(tmp, version)
        os.rename(tmp, target)
        return target
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
        if target.is_dir() and not any(target.iterdir()):
            target.rmdir()


def _reserve(skill_dir: Path) -> int:
    taken = [int(p.name) for p in skill_dir.iterdir() if p.name.isdigit()]
    version = max(taken, default=0) + 1
    while True:
        try:
            (skill_dir / str(version)).mkdir()
            return version
        except FileExistsError:
            version += 1

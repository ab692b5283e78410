"""The skills a service can run: the store, read on every request so new versions are live.

Listing reads manifests only. Loading verifies every hash (skills.artifact) and any signature
(skills.signature), and keeps the cascade with a fingerprint of the version's files (size,
times, inode). A published version should never change, but if its files do (a flipped byte,
a restored backup, a signature added), the next load sees a new fingerprint and verifies it
all again, so what is served is always what verifies now.

With `skills.require_signature`, only versions signed by one of `skills.trusted_keys` load.
"""

import threading
from pathlib import Path

from robots.protocol.messages import SkillInfo
from service.config import SkillPolicy
from skills.artifact import fingerprint, read_manifest
from skills.cascade import Cascade
from skills.errors import ArtifactCorrupt, NotFound
from skills.signature import check, trusted_keys
from skills.store import check_name, check_store, list_skills, versions


class Catalog:
    def __init__(self, store, skills: SkillPolicy | None = None):
        self.store = check_store(store)
        self._trusted = trusted_keys(skills.trusted_keys) if skills is not None and skills.require_signature else None
        self._loaded: dict[Path, tuple[tuple, Cascade]] = {}
        self._lock = threading.Lock()

    def list(self) -> list[SkillInfo]:
        found = []
        for name, numbers in list_skills(self.store).items():
            try:
                manifest = read_manifest(self.store / name / str(numbers[-1]))
            except ArtifactCorrupt:   # listed so the user sees it; invoking it is refused
                if (self.store / name).is_dir():      # else removed while listing: not listed
                    found.append(SkillInfo(name, numbers, "corrupt", 0))
                continue
            found.append(SkillInfo(name, numbers, manifest["method"], len(manifest["segments"])))
        return found

    def load(self, name: str, version: int = 0) -> Cascade:
        """Version `version` of `name` (0: the newest); NotFound or ArtifactCorrupt (its
        subclass SignatureRefused when a signature is missing or not trusted) otherwise."""
        check_name(name)
        numbers = versions(self.store / name)
        if not numbers:
            raise NotFound(f"no skill {name!r} in {self.store}")
        chosen = numbers[-1] if version == 0 else version
        if chosen not in numbers:
            raise NotFound(f"skill {name!r} has no version {version} (has {numbers})")
        path = self.store / name / str(chosen)
        with self._lock:
            try:
                seen = fingerprint(path)   # before reading: a change while verifying shows next time
            except FileNotFoundError:
                raise NotFound(f"skill {name!r} version {chosen} was removed from {self.store}") from None
            cached = self._loaded.pop(path, None)
            if cached is not None and cached[0] == seen:
                cascade = cached[1]
            else:
                cascade = Cascade.load(path)
                check(path, cascade.manifest, self._trusted)
            self._loaded[path] = (seen, cascade)
            return cascade

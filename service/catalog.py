"""The skills a service can run: the store, read on every request so new versions are live.

Listing reads manifests only; loading verifies every hash (skills.artifact) once per version
directory and keeps the cascade, since a published version never changes.
"""

import threading
from pathlib import Path

from robots.protocol.messages import SkillInfo
from skills.artifact import read_manifest
from skills.cascade import Cascade
from skills.errors import ArtifactCorrupt, NotFound
from skills.store import check_name, list_skills, versions


class Catalog:
    def __init__(self, store):
        self.store = Path(store)
        self._loaded: dict[Path, Cascade] = {}
        self._lock = threading.Lock()

    def list(self) -> list[SkillInfo]:
        found = []
        for name, numbers in list_skills(self.store).items():
            try:
                manifest = read_manifest(self.store / name / str(numbers[-1]))
            except ArtifactCorrupt:   # listed so the user sees it; invoking it is refused
                found.append(SkillInfo(name, numbers, "corrupt", 0))
                continue
            found.append(SkillInfo(name, numbers, manifest["method"], len(manifest["segments"])))
        return found

    def load(self, name: str, version: int = 0) -> Cascade:
        """Version `version` of `name` (0: the newest); NotFound or ArtifactCorrupt otherwise."""
        check_name(name)
        numbers = versions(self.store / name)
        if not numbers:
            raise NotFound(f"no skill {name!r} in {self.store}")
        chosen = numbers[-1] if version == 0 else version
        if chosen not in numbers:
            raise NotFound(f"skill {name!r} has no version {version} (has {numbers})")
        path = self.store / name / str(chosen)
        with self._lock:
            if path not in self._loaded:
                self._loaded[path] = Cascade.load(path)
            return self._loaded[path]

"""A skill cascade: the segments in order, each with its subgoal, gripper action and policy."""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from skills.policy import Policy


@dataclass(frozen=True)
class CascadeSegment:
    subgoal: np.ndarray            # (d,) world frame, metres
    orientation: np.ndarray | None  # (4,) xyzw at the subgoal, or None
    gripper: float                 # action on arrival: -1 open, +1 close, 0 none
    epsilon: float                 # switching radius (m)
    policy: Policy
    policy_index: int
    start_frame: int
    end_frame: int
    waypoints: int                 # AWE waypoints in this segment's training data
    held_width: float | None = None  # the hand's opening while the demo held what this grasp took (m)


@dataclass(frozen=True)
class Cascade:
    """What `Cascade.load` returns; `manifest` is the verified manifest, as stored."""

    segments: list[CascadeSegment]
    policies: list[Policy]
    manifest: dict
    demo_positions: np.ndarray
    demo_gripper: np.ndarray
    path: Path | None = None

    @property
    def method(self) -> str:
        return self.manifest["method"]

    @property
    def dim(self) -> int:
        return self.manifest["dim"]

    @property
    def name(self) -> str | None:
        return self.manifest.get("name")

    @property
    def version(self) -> int | None:
        return self.manifest.get("version")

    @classmethod
    def load(cls, path) -> "Cascade":
        """Load a stored cascade: `<store>/<name>` (newest version) or `<store>/<name>/<version>`.
        Every hash and the schema are verified; a defect raises ArtifactCorrupt."""
        from skills.artifact import load_cascade

        return load_cascade(path)

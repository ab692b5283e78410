"""Pure learning: demonstrations, segmentation, AWE waypoints, stable neural dynamical systems,
baselines, cascades and their verified artifacts (numpy/torch only: no robot, no network).

    from skills import Cascade
    cascade = Cascade.load("store/pick")          # newest version, hashes verified
    cascade.segments[0].subgoal                   # (d,)
    cascade.segments[0].policy.velocity(X)        # (N, d) -> (N, d), m/s
    cascade.segments[0].policy.lyapunov(X)        # (N, d) -> (N,)
    cascade_fidelity(cascade)[0].max_deviation_m  # how far policy 0's rollout strays from its demo (m)
"""

from skills.cascade import Cascade, CascadeSegment
from skills.config import TrainConfig, load_config
from skills.demo import Demo
from skills.demo_io import example_demo_path, read_demo, write_demo_hdf5
from skills.errors import (ArtifactCorrupt, ConfigError, DemoError, FidelityError, InvalidArgument, NotFound,
                           SkillError)
from skills.fidelity import Fidelity, cascade_fidelity
from skills.segment import Segment, segment
from skills.waypoints import waypoints

__all__ = [
    "ArtifactCorrupt", "Cascade", "CascadeSegment", "ConfigError", "Demo", "DemoError", "Fidelity",
    "FidelityError", "InvalidArgument", "NotFound", "Segment", "SkillError", "TrainConfig", "cascade_fidelity",
    "example_demo_path", "load_config", "read_demo", "segment", "waypoints", "write_demo_hdf5",
]

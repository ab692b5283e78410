"""Pure learning: demonstrations, segmentation, AWE waypoints, stable neural dynamical systems,
baselines, cascades and their verified artifacts (numpy/torch only: no robot, no network).

    from skills import Cascade
    cascade = Cascade.load("store/pick")          # newest version, hashes verified
    cascade.segments[0].subgoal                   # (d,)
    cascade.segments[0].policy.velocity(X)        # (N, d) -> (N, d), m/s
    cascade.segments[0].policy.lyapunov(X)        # (N, d) -> (N,)
    cascade_fidelity(cascade)[0].max_deviation_m  # how far policy 0's rollout strays from its demo (m)

The names are imported when first used, so that a light module of the package (skills.errors,
skills.config) costs its importer no scipy, h5py or torch: the drivers read their YAML through
skills.config, and `cascade` imports skills.errors before any verb. `segment` and `waypoints`
are bound here at once: each is also the name of its module, which an import of that module
would otherwise leave in their place.
"""

import importlib

from skills.segment import Segment, segment
from skills.waypoints import waypoints

_HOMES = {
    "Cascade": "skills.cascade", "CascadeSegment": "skills.cascade",
    "TrainConfig": "skills.config", "load_config": "skills.config",
    "Demo": "skills.demo",
    "example_demo_path": "skills.demo_io", "read_demo": "skills.demo_io", "write_demo_hdf5": "skills.demo_io",
    "ArtifactCorrupt": "skills.errors", "ConfigError": "skills.errors", "DemoError": "skills.errors",
    "FidelityError": "skills.errors", "InvalidArgument": "skills.errors", "NotFound": "skills.errors",
    "SkillError": "skills.errors",
    "Fidelity": "skills.fidelity", "cascade_fidelity": "skills.fidelity",
}

__all__ = [
    "ArtifactCorrupt", "Cascade", "CascadeSegment", "ConfigError", "Demo", "DemoError", "Fidelity",
    "FidelityError", "InvalidArgument", "NotFound", "Segment", "SkillError", "TrainConfig", "cascade_fidelity",
    "example_demo_path", "load_config", "read_demo", "segment", "waypoints", "write_demo_hdf5",
]


def __getattr__(name: str):
    if name not in _HOMES:
        raise AttributeError(f"module 'skills' has no attribute {name!r}")
    value = getattr(importlib.import_module(_HOMES[name]), name)
    globals()[name] = value
    return value

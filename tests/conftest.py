"""Shared fixtures: small real things (demos, configs, stores), no mocks."""

import os

import numpy as np
import pytest

from skills import Demo, TrainConfig, learn, read_demo
from skills.demo_io import example_demo_path


def pick_place_positions(n_per_segment: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """A 3-segment 3-D path: approach, carry, retreat, with the gripper closing then opening."""
    a, b, c, d = (np.array(p) for p in ([0.4, 0.0, 0.4], [0.5, -0.1, 0.05], [0.45, 0.2, 0.1], [0.35, 0.1, 0.35]))
    t = np.linspace(0.0, 1.0, n_per_segment, endpoint=False)[:, None]
    bulge = np.sin(np.pi * t) * np.array([0.0, 0.0, 0.05])
    path = np.concatenate([a + t * (b - a), b + t * (c - b) + bulge, c + t * (d - c), d[None]])
    grip = np.full(len(path), -1.0)
    grip[n_per_segment:2 * n_per_segment] = 1.0
    return path, grip


_SCHEDULING = os.sched_getscheduler(0), os.sched_getparam(0)


@pytest.fixture(autouse=True, scope="module")
def scheduling_unchanged():
    """A module that leaves this process at another scheduling policy (libfranka raises its
    caller to SCHED_FIFO 99) fails here: every later test and child process would inherit it."""
    yield
    assert (os.sched_getscheduler(0), os.sched_getparam(0)) == _SCHEDULING, \
        "this module changed the test process's scheduling policy"


@pytest.fixture
def small_demo() -> Demo:
    positions, gripper = pick_place_positions()
    return Demo(positions, None, gripper, 0.05, "small-demo")


@pytest.fixture(scope="session")
def example_demo() -> Demo:
    return read_demo(example_demo_path())


@pytest.fixture
def fast_config() -> TrainConfig:
    return TrainConfig(epochs=300)


@pytest.fixture(scope="session")
def pick_store(tmp_path_factory):
    """A store with one skill, `pick` (`ours`, 300 epochs, on the shipped example demo), for the
    tests that only read it: trained once per test session."""
    store = tmp_path_factory.mktemp("pick-store")
    learn.save(learn.train(read_demo(example_demo_path()), TrainConfig(epochs=300)), store, "pick")
    return store


def rehashed(manifest_path, edit) -> None:
    """`edit` a stored manifest (a dict, in place) and give it a matching manifest_sha256: a
    consistent manifest, as anyone who can write the store can make one."""
    import hashlib
    import json

    from skills.artifact import _canonical

    manifest = json.loads(manifest_path.read_text())
    edit(manifest)
    manifest["manifest_sha256"] = hashlib.sha256(_canonical(manifest)).hexdigest()
    manifest_path.write_text(json.dumps(manifest))

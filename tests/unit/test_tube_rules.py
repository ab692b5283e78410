"""The prototype tube rules of tools/prototypes/tube_rules.py: their targets, and that the
product's rule is back after a run."""

import numpy as np

from skills import TrainConfig
from skills import train as train_module
from tools.prototypes.tube_rules import RULES, rule_in_training

CFG = TrainConfig(seed=2)


def _arc(samples: int = 40, turn: float = np.pi):
    """A demo on the unit circle about the goal, at constant angular speed `turn` per duration."""
    theta = np.linspace(0.0, turn, samples)
    z = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    return z, turn * np.stack([-np.sin(theta), np.cos(theta)], axis=1)


def test_every_rule_keeps_the_products_points():
    z, v = _arc()
    points, _ = train_module._tube(z, v, 0.2, CFG)
    for name, rule in RULES.items():
        if rule is not None:
            assert np.array_equal(rule(z, v, 0.2, CFG)[0], points), name


def test_transport_gives_each_point_its_nearest_samples_velocity():
    z, v = _arc()
    points, velocities = RULES["transport"](z, v, 0.2, CFG)
    nearest = np.argmin(np.linalg.norm(points[:, None] - z[None], axis=-1), axis=1)
    assert np.allclose(velocities, v[nearest])


def test_the_frame_rule_turns_the_offset_with_the_demo():
    """Beside a demo that circles the goal, the frame rule's field is the demo's rigid rotation:
    every point keeps its distance to the goal and its offset from the demo."""
    z, v = _arc()
    points, velocities = RULES["frame"](z, v, 0.2, CFG)
    rotation = np.pi * np.stack([-points[:, 1], points[:, 0]], axis=1)
    assert np.allclose(velocities, rotation, atol=1e-9)
    pulled = RULES["frame-pull"](z, v, 0.2, CFG)[1]
    assert np.all(np.einsum("ij,ij->i", pulled - velocities, points - z[np.argmin(
        np.linalg.norm(points[:, None] - z[None], axis=-1), axis=1)]) <= 0.0)


def test_shrink_pull_pulls_harder_as_the_demo_nears_its_end():
    z, v = _arc()
    points, velocities = RULES["shrink-pull"](z, v, 0.2, CFG)
    nearest = np.argmin(np.linalg.norm(points[:, None] - z[None], axis=-1), axis=1)
    gain = -np.einsum("ij,ij->i", velocities - v[nearest], points - z[nearest]) / np.maximum(
        np.sum((points - z[nearest]) ** 2, axis=1), 1e-12)
    early, late = nearest < len(z) // 4, nearest > 3 * len(z) // 4
    assert early.any() and late.any() and gain[early].max() < gain[late].min()


def test_the_products_rule_and_decrease_term_are_back_after_a_run():
    tube, decrease = train_module._tube, train_module._DemoDecrease
    try:
        with rule_in_training("frame", v_along=True):
            assert train_module._tube is RULES["frame"] and train_module._DemoDecrease is not decrease
            raise RuntimeError("a failed run")
    except RuntimeError:
        pass
    assert train_module._tube is tube and train_module._DemoDecrease is decrease

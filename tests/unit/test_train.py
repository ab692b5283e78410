"""Training data, batched training and the certificate on real (small) demos."""

from dataclasses import replace

import numpy as np
import pytest

from skills import Demo, TrainConfig, learn
from skills.certificate import passed
from skills.rollout import rollout_cascade
from skills.train import training_set


def test_training_set_is_normalised_and_ends_at_rest_on_the_subgoal(small_demo):
    cfg = TrainConfig()
    piece = small_demo.positions[:21]
    t = training_set(piece, small_demo.dt, cfg)
    assert t.z.shape == (cfg.samples, 3) and t.rollout.shape == (cfg.samples, cfg.horizon, 3)
    np.testing.assert_allclose(t.z[-1], 0.0, atol=1e-12)
    np.testing.assert_allclose(t.v[-1], 0.0)
    np.testing.assert_allclose(t.rollout[-1], 0.0, atol=1e-12)
    assert np.max(np.linalg.norm(t.z, axis=1)) <= 1.0 + 1e-9
    np.testing.assert_allclose(t.z[0] * t.length + t.goal, piece[0], atol=1e-12)
    assert t.duration == pytest.approx(20 * small_demo.dt)


def test_ours_learns_a_certified_cascade_that_reaches_every_subgoal(small_demo):
    trained = learn.train(small_demo, TrainConfig(epochs=800))
    assert len(trained.policies) == 3
    assert trained.fit.curve[-1].max() < trained.fit.curve[0].max()
    for cert in trained.certificates:
        assert cert["converged_fraction"] == 1.0
        assert cert["max_decrease_violation"] <= cert["tolerance"]
        assert cert["min_lyapunov_away"] > 0
        assert passed(cert, stable=True)


@pytest.mark.parametrize("method, policies", [("bc", 1), ("snds", 1), ("bc-seg", 3)])
def test_baselines_produce_the_same_artifact_type(tmp_path, small_demo, method, policies):
    trained = learn.train(small_demo, TrainConfig(method=method, epochs=100))
    cascade = learn.save(trained, tmp_path, method)
    assert len(cascade.policies) == policies and len(cascade.segments) == 3
    assert cascade.method == method
    assert {s.policy_index for s in cascade.segments} == set(range(policies))
    X = small_demo.positions[:5]
    assert cascade.segments[0].policy.velocity(X).shape == (5, 3)


def test_unsegmented_snds_converges_only_to_the_final_frame(small_demo):
    trained = learn.train(small_demo, TrainConfig(method="snds", epochs=300))
    np.testing.assert_array_equal(trained.policies[0].goal, small_demo.positions[-1])
    assert trained.certificates[0]["converged_fraction"] == 1.0


def test_training_is_reproducible_with_a_seed(small_demo):
    cfg = TrainConfig(epochs=50, seed=5)
    a, b = learn.train(small_demo, cfg), learn.train(small_demo, cfg)
    for pa, pb in zip(a.policies, b.policies):
        for name in pa.params:
            np.testing.assert_array_equal(pa.params[name], pb.params[name])
    c = learn.train(small_demo, replace(cfg, seed=6))
    assert not np.array_equal(a.policies[0].params["A0"], c.policies[0].params["A0"])


def test_two_dimensional_demos_train_too():
    t = np.linspace(0, np.pi, 60)
    pos = np.stack([np.cos(t), np.sin(t)], axis=1) * 30.0
    demo = Demo(pos, None, np.full(60, -1.0), 0.01, "arc")
    trained = learn.train(demo, TrainConfig(epochs=300, eta=0.3))
    assert trained.policies[0].dim == 2 and trained.certificates[0]["converged_fraction"] == 1.0


def test_example_cascade_rollout_reaches_every_subgoal(tmp_path, example_demo):
    cascade = learn.save(learn.train(example_demo, TrainConfig(epochs=1500)), tmp_path, "example")
    result = rollout_cascade(cascade, example_demo.positions[0], example_demo.dt, max_steps=1000)
    assert all(result.reached)

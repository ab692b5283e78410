"""Training data, batched training and the certificate on real (small) demos."""

from dataclasses import replace

import numpy as np
import pytest

from skills import Demo, TrainConfig, learn
from skills.certificate import passed
from skills.rollout import rollout_cascade
from skills.train import training_set


def test_training_set_is_normalised_and_ends_at_rest_on_the_subgoal(small_demo):
    cfg = TrainConfig(tube_samples=0)
    piece = small_demo.positions[:21]
    t = training_set(piece, small_demo.dt, cfg)
    assert t.z.shape == (cfg.samples, 3) and t.rollout.shape == (cfg.samples, cfg.horizon, 3)
    np.testing.assert_array_equal(t.demo, t.z)
    np.testing.assert_allclose(t.z[-1], 0.0, atol=1e-12)
    np.testing.assert_allclose(t.v[-1], 0.0)
    np.testing.assert_allclose(t.rollout[-1], 0.0, atol=1e-12)
    assert np.max(np.linalg.norm(t.z, axis=1)) <= 1.0 + 1e-9
    np.testing.assert_allclose(t.z[0] * t.length + t.goal, piece[0], atol=1e-12)
    assert t.duration == pytest.approx(20 * small_demo.dt)


def test_tube_points_lie_beside_the_demo_and_point_back_onto_it_upstream(small_demo):
    cfg = TrainConfig(tube_samples=40, tube_radius=0.03, tube_gain=4.0, tube_lookback=1.5)
    t = training_set(small_demo.positions[:21], small_demo.dt, cfg)
    plain = training_set(small_demo.positions[:21], small_demo.dt, replace(cfg, tube_samples=0))
    assert t.z.shape == (cfg.samples + 40, 3) and t.on_demo == cfg.samples
    np.testing.assert_array_equal(t.demo, plain.z)
    np.testing.assert_array_equal(t.v[:cfg.samples], plain.v)
    tube, tube_v, demo = t.z[cfg.samples:], t.v[cfg.samples:], plain.z
    gap = np.linalg.norm(tube[:, None] - demo[None], axis=-1)
    nearest = gap.argmin(1)
    assert gap.min(1).max() * t.length <= 0.03 + 1e-12 and gap.min(1).max() > 0
    # the demo's velocity there plus a pull towards the demo 1.5 deviations of arc length back
    for p, v, j in zip(tube, tube_v, nearest):
        back, u = 1.5 * np.linalg.norm(p - demo[j]), j
        while u > 0 and np.linalg.norm(np.diff(demo[u:j + 1], axis=0), axis=1).sum() < back:
            u -= 1
        np.testing.assert_allclose(v, plain.v[j] + 4.0 * (demo[u] - p), atol=1e-12)
        if 0 < u < j:   # backs up along the demo: against its direction of travel at z_j
            assert np.dot(v - plain.v[j], demo[j] - demo[j - 1]) < 0
    assert sum(1 for p, j in zip(tube, nearest) if j > 1) > 10


def test_no_lookback_pulls_onto_the_nearest_demo_sample(small_demo):
    cfg = TrainConfig(tube_samples=40, tube_radius=0.03, tube_gain=4.0, tube_lookback=0.0)
    t = training_set(small_demo.positions[:21], small_demo.dt, cfg)
    demo, tube = t.demo, t.z[cfg.samples:]
    nearest = np.linalg.norm(tube[:, None] - demo[None], axis=-1).argmin(1)
    np.testing.assert_allclose(t.v[cfg.samples:], t.v[nearest] - 4.0 * (tube - demo[nearest]), atol=1e-12)
    assert np.all(np.einsum("nd,nd->n", t.v[cfg.samples:] - t.v[nearest], tube - demo[nearest]) < 0)


def test_tube_points_do_not_enter_the_rollout_term(small_demo):
    """Loss and gradients of the demo's rollouts ignore the tube rows: changing a tube point's
    rollout target (which has no meaning) changes nothing."""
    from skills.learn import structure_for
    from skills.train import _Trainer

    cfg = TrainConfig(tube_samples=8, gamma=0.0, epochs=3)
    sets = [training_set(small_demo.positions[:21], small_demo.dt, cfg)]
    other = [replace(sets[0], rollout=sets[0].rollout + np.where(
        np.arange(len(sets[0].z))[:, None, None] >= cfg.samples, 5.0, 0.0))]
    runs = []
    for data in (sets, other):
        trainer = _Trainer(data, structure_for(cfg, 3), cfg)
        trainer.run(1, 3)
        runs.append((trainer.lr_, trainer.params.flat.copy()))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])


def test_ours_learns_a_certified_cascade_that_reaches_every_subgoal(small_demo):
    trained = learn.train(small_demo, TrainConfig(epochs=800))
    assert len(trained.policies) == len(trained.certificates) == 3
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


def test_float32_training_reduces_the_loss_without_overflow(small_demo):
    """Training runs in float32 (numba kernels, skills/snds_kernels.py; their gradients are
    checked against torch in test_snds.py): 300 epochs lower every policy's loss several-fold,
    with no overflow or invalid operation in the numpy parts on the way."""
    from skills.learn import pieces, structure_for
    from skills.segment import segment
    from skills.train import _Trainer

    cfg = TrainConfig(epochs=300)
    sets = [training_set(p, small_demo.dt, cfg) for p in pieces(small_demo, segment(small_demo), cfg)]
    trainer = _Trainer(sets, structure_for(cfg, 3), cfg)
    with np.errstate(over="raise", invalid="raise", divide="raise"):
        trainer.run(1, cfg.epochs)
    assert trainer.params.flat.dtype == np.float32
    curve = np.array(trainer.curve)
    assert np.all(np.isfinite(curve))
    assert np.all(curve[-1] < 0.5 * curve[0]), curve[[0, -1]]


def test_cascades_trained_together_equal_cascades_trained_alone(small_demo):
    """learn.train_many batches an evaluation's training seeds; each seed's cascade must be
    exactly the one train() makes alone (its initialisation, tube and selection its own)."""
    configs = [TrainConfig(epochs=60, seed=s, select_snapshots=3) for s in (0, 4)]
    together = learn.train_many(small_demo, configs)
    assert len(together) == len(configs)
    for cfg, batched in zip(configs, together):
        alone = learn.train(small_demo, cfg)
        assert len(alone.policies) == len(batched.policies) == 3
        for a, b in zip(alone.policies, batched.policies):
            for name in a.params:
                np.testing.assert_array_equal(a.params[name], b.params[name])
        np.testing.assert_array_equal(alone.fit.epoch, batched.fit.epoch)
        assert alone.fidelity == batched.fidelity
    with pytest.raises(ValueError, match="seed only"):
        learn.train_many(small_demo, [configs[0], replace(configs[1], epochs=61)])

import numpy as np

from tools.conditions import (CONDITIONS, SHOVE_DISTANCE, STRONG_SHOVE_DISTANCE, WORKSPACE_HIGH, WORKSPACE_LOW,
                              EpisodeDisturbance, place_start)
from tools.evaluate import EvalConfig, episodes_of


def test_deterministic_passes_the_measurement_through_and_noisy_adds_centimetre_noise():
    x = np.array([0.5, 0.0, 0.3])
    d = EpisodeDisturbance(CONDITIONS["deterministic"], np.random.default_rng(0), 20.0)
    assert np.array_equal(d.measured(x), x)
    n = EpisodeDisturbance(CONDITIONS["noisy"], np.random.default_rng(0), 20.0)
    samples = np.array([n.measured(x) for _ in range(4000)]) - x
    assert abs(samples.std() - 0.01) < 0.001 and np.all(np.abs(samples.mean(axis=0)) < 0.001)
    assert n.shove(0, 100, True, x) is None


def test_one_shove_in_each_of_the_first_two_segments_of_half_a_second_and_ten_centimetres():
    x = np.array([0.5, 0.0, 0.3])
    d = EpisodeDisturbance(CONDITIONS["perturbed"], np.random.default_rng(1), 20.0)
    for segment in (0, 1, 2):
        pushes = [d.shove(segment, step, True, x) for step in range(1, 80)]
        active = [p for p in pushes if p is not None]
        if segment == 2:
            assert not active
            continue
        assert len(active) == 10
        assert np.allclose(active, active[0])
        travel = np.linalg.norm(sum(active) * 0.05)
        assert abs(travel - SHOVE_DISTANCE) < 1e-9
        target = x + active[0] * 0.5
        assert np.all(target >= WORKSPACE_LOW) and np.all(target <= WORKSPACE_HIGH)


def test_no_shove_while_the_arm_is_gripping_and_episodes_reproduce_from_their_seed():
    x = np.array([0.5, 0.0, 0.3])
    d = EpisodeDisturbance(CONDITIONS["perturbed"], np.random.default_rng(2), 20.0)
    assert all(d.shove(0, step, False, x) is None for step in range(1, 80))
    a = EpisodeDisturbance(CONDITIONS["perturbed"], np.random.default_rng(5), 20.0)
    b = EpisodeDisturbance(CONDITIONS["perturbed"], np.random.default_rng(5), 20.0)
    assert a.at == b.at
    assert np.array_equal(a.measured(x), b.measured(x))


def test_strong_push_shoves_drive_twenty_centimetres_beyond_the_training_tube():
    x = np.array([0.5, 0.0, 0.3])
    d = EpisodeDisturbance(CONDITIONS["strong-push"], np.random.default_rng(3), 20.0)
    for segment in (0, 1):
        active = [p for p in (d.shove(segment, step, True, x) for step in range(1, 80)) if p is not None]
        assert len(active) == 10 and np.allclose(np.linalg.norm(active, axis=1), 0.4)   # 0.5 s at 0.4 m/s
        travel = np.linalg.norm(sum(active) * 0.05)
        assert abs(travel - STRONG_SHOVE_DISTANCE) < 1e-9 and travel > 0.12              # the tube's radius
        target = x + travel * active[0] / np.linalg.norm(active[0])
        assert np.all(target >= WORKSPACE_LOW) and np.all(target <= WORKSPACE_HIGH)
    assert CONDITIONS["strong-push"].noise == CONDITIONS["perturbed"].noise


def test_far_start_neither_shoves_nor_adds_noise_but_is_random_so_every_episode_runs():
    far = CONDITIONS["far-start"]
    d = EpisodeDisturbance(far, np.random.default_rng(0), 20.0)
    x = np.array([0.5, 0.0, 0.3])
    assert np.array_equal(d.measured(x), x) and d.shove(0, 20, True, x) is None and not d.pending(0)
    assert far.start_box == 0.10 and far.random and not CONDITIONS["deterministic"].random
    cfg = EvalConfig(episodes=7)
    assert [episodes_of(cfg, c) for c in ("deterministic", "noisy", "perturbed", "strong-push", "far-start")] \
        == [1, 7, 7, 7, 7]


def test_a_condition_without_a_start_box_leaves_the_arm_alone():
    class NoWorld:          # place_start must not touch the world at all
        def __getattr__(self, name):
            raise AssertionError(f"world.{name} used")

    for name in ("deterministic", "noisy", "perturbed", "strong-push"):
        assert place_start(NoWorld(), CONDITIONS[name], np.random.default_rng(0)) is None

"""The sim driver's disturbances: position noise and the shove schedule, seeded."""

import numpy as np
import pytest

from robots.driver import DriverConfigError
from robots.pybullet_panda.disturbance import Disturbance, DisturbanceConfig

DT = 0.05
CENTRE = np.array([0.5, 0.0, 0.3])


def disturbance(seed=0, **changes) -> Disturbance:
    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2)]
    return Disturbance(DisturbanceConfig(**changes), *rngs)


def shoves(d: Disturbance, steps: int, moving=lambda k: True) -> list[tuple[int, np.ndarray]]:
    return [(k, v) for k in range(steps) if (v := d.shove(DT, moving(k), CENTRE)) is not None]


def test_noise_has_the_configured_sigma_and_none_means_exact():
    assert np.array_equal(disturbance().measured(CENTRE), CENTRE)
    d = disturbance(noise=0.01)
    samples = np.array([d.measured(CENTRE) for _ in range(4000)]) - CENTRE
    assert samples.std(axis=0) == pytest.approx([0.01] * 3, rel=0.06)


def test_at_most_two_shoves_of_half_a_second_first_after_one_to_three_seconds_of_motion():
    for seed in range(20):
        pushed = shoves(disturbance(seed, perturb=True), 400)
        steps = [k for k, _ in pushed]
        assert len(steps) == 20                                 # 2 shoves x 0.5 s / 0.05 s
        first, second = steps[:10], steps[10:]
        assert first == list(range(first[0], first[0] + 10)) and second == list(range(second[0], second[0] + 10))
        assert 1.0 <= (first[0] + 1) * DT <= 3.0 + 1e-9
        assert 2.0 <= (second[0] - first[-1]) * DT <= 5.0 + 1e-9
        for _, v in pushed[:10]:
            assert np.linalg.norm(v) == pytest.approx(0.2)      # 10 cm in 0.5 s
            assert np.all(CENTRE + 0.1 * v / 0.2 >= [0.25, -0.4, 0.08])
            assert np.all(CENTRE + 0.1 * v / 0.2 <= [0.75, 0.4, 0.6])


def test_only_commanded_motion_counts_and_restart_allows_new_shoves():
    d = disturbance(3, perturb=True)
    assert shoves(d, 400, moving=lambda k: False) == []
    assert len(shoves(d, 400)) == 20 and shoves(d, 400) == []
    d.restart()
    assert len(shoves(d, 400)) == 20


def test_same_seed_same_schedule():
    a, b = (shoves(disturbance(7, perturb=True), 300) for _ in range(2))
    assert [k for k, _ in a] == [k for k, _ in b]
    assert all(np.array_equal(u, v) for (_, u), (_, v) in zip(a, b))


def test_bad_settings_are_refused():
    with pytest.raises(DriverConfigError, match="noise"):
        DisturbanceConfig(noise=-0.01)
    with pytest.raises(DriverConfigError, match="first_after"):
        DisturbanceConfig(first_after=(3.0, 1.0))
    for changes in (dict(first_after=(float("inf"), float("inf"))), dict(next_after=(0.0, float("inf")))):
        with pytest.raises(DriverConfigError, match="finite"):    # an infinite wait overflowed at the draw
            DisturbanceConfig(**changes)
    for shoves in (float("nan"), float("inf"), 1.5, True):
        with pytest.raises(DriverConfigError, match="whole number"):   # a count that never runs out
            DisturbanceConfig(shoves=shoves)


@pytest.mark.parametrize("noise", [float("nan"), float("inf"), 1e308, 1.5])
def test_a_noise_beyond_any_workspace_is_refused(noise):
    # 1e308 m of sensor noise overflowed every reading to infinity: the sim node died on its first state
    with pytest.raises(DriverConfigError, match="noise must be a sigma from 0 to 1 m"):
        DisturbanceConfig(noise=noise)

"""The star-shaped warp prototype (tools/prototypes/star_warp.py): its algebra, and that the
fitted warp makes a demo that swings out before it turns in approach the goal in y."""

import numpy as np

from tests.warps import assert_jacobians_exact
from tools.prototypes.star_warp import StarWarp


def swing_out():
    """Starts at distance 0.4, swings out to 1 on the far side and comes back in (in the
    spirit of LASA's DoubleBendedLine): |z| is not decreasing along it."""
    t = np.linspace(0.0, 1.0, 32)
    angle = np.pi * (0.9 + 1.1 * t)
    radius = 0.4 + 0.6 * np.sin(np.pi * np.minimum(1.4 * t, 1.0)) * (1.0 - t) ** 0.5 + 0.4 * (1 - t) * t
    return np.stack([np.cos(angle), np.sin(angle)], 1) * (radius * (1.0 - t) + 1e-3)[:, None]


def test_the_warp_keeps_rays_and_its_jacobian_solve_inverts_it():
    warp = StarWarp(swing_out(), delta=0.2)
    z = np.random.default_rng(0).normal(size=(50, 2))
    y = warp.psi(z)
    cos = (y * z).sum(1) / np.linalg.norm(y, axis=1) / np.linalg.norm(z, axis=1)
    np.testing.assert_allclose(cos, 1.0, atol=1e-12)                     # same ray, same side
    assert_jacobians_exact(warp, z)


def test_the_fitted_warp_turns_a_swing_out_into_an_approach():
    z = swing_out()
    r = np.linalg.norm(z, axis=1)
    assert np.any(np.diff(r[r > 0.05]) > 0.01)                           # it does swing out
    warp = StarWarp(z, delta=0.2)
    ry = np.linalg.norm(warp.psi(z[r > 0.05]), axis=1)
    assert warp.slack < 0.1 and np.all(np.diff(np.log(ry)) <= warp.slack)

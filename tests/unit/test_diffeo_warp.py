"""The diffeomorphic warp prototype (tools/prototypes/diffeo_warp.py): a bijection of the plane
that fixes the goal, whose Jacobian and its inverse are what they claim, and which unrolls a
demo that swings out and winds onto a ray into the goal."""

import numpy as np

from tests.warps import assert_jacobians_exact
from tools.prototypes.diffeo_warp import DiffeoWarp


def winding_swing_out(n: int = 200) -> np.ndarray:
    """Starts at distance 0.4, swings out to about 1.1 and winds half a turn into the goal
    (in the spirit of LASA's DoubleBendedLine): |z| is not monotone along it."""
    t = np.linspace(0.0, 1.0, n)
    angle = np.pi * t
    radius = (0.4 + 1.6 * np.sin(np.pi * t) ** 2) * (1.0 - t)
    return np.stack([np.cos(angle), np.sin(angle)], 1) * radius[:, None]


def jacobians(warp: DiffeoWarp, z: np.ndarray) -> np.ndarray:
    return np.stack([warp.jacobian_times(z, np.tile(e, (len(z), 1))) for e in np.eye(2)], axis=-1)


def test_the_warp_fixes_the_goal_and_its_jacobian_and_inverse_are_exact():
    warp = DiffeoWarp(winding_swing_out())
    np.testing.assert_allclose(warp.psi(np.zeros((1, 2))), 0.0, atol=1e-15)
    assert_jacobians_exact(warp, np.random.default_rng(0).normal(size=(50, 2)))


def test_the_warp_is_a_bijection_with_the_identity_far_away():
    warp = DiffeoWarp(winding_swing_out())
    g = np.linspace(-3.0, 3.0, 121)
    grid = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    assert np.all(np.linalg.det(jacobians(warp, grid)) > 0)              # no fold anywhere near
    far = 1e3 * np.array([[1.0, 0.0], [0.0, -1.0], [-0.6, 0.8]])
    shift = warp.psi(far) - far                                           # bumps have died out:
    np.testing.assert_allclose(shift, np.tile(-warp.origin, (3, 1)), atol=1e-9)   # a translation
    np.testing.assert_allclose(jacobians(warp, far), np.tile(np.eye(2), (3, 1, 1)), atol=1e-9)


def test_the_fitted_warp_unrolls_the_demo_onto_a_decreasing_ray():
    z = winding_swing_out()
    r = np.linalg.norm(z, axis=1)
    assert r.max() > 2 * r[0]                                             # it does swing out
    warp = DiffeoWarp(z)
    assert warp.residual < 0.1                                            # near its targets on the ray
    y = warp.psi(z)
    ry = np.linalg.norm(y, axis=1)
    inward = ry > 0.1 * ry[0]
    # in y the demo runs near one ray (within 20 degrees), never swings out beyond its start,
    # and |y| falls along most of it (|z| along 62 %)
    assert np.all((y[inward] @ y[0]) / (ry[inward] * ry[0]) > np.cos(np.radians(20)))
    assert ry.max() <= ry[0] and np.mean(np.diff(ry) < 0) > 0.85

"""What every warp prototype (tools/prototypes/) must satisfy: jacobian_times is the Jacobian of
psi, and jacobian_solve inverts it."""

import numpy as np


def assert_jacobians_exact(warp, z: np.ndarray, seed: int = 1) -> None:
    v = np.random.default_rng(seed).normal(size=z.shape)
    np.testing.assert_allclose(warp.jacobian_solve(z, warp.jacobian_times(z, v)), v, atol=1e-9)
    h = 1e-6
    for i in range(z.shape[1]):                                           # J against finite differences
        e = np.zeros(z.shape[1])
        e[i] = h
        column = (warp.psi(z + e) - warp.psi(z - e)) / (2 * h)
        np.testing.assert_allclose(warp.jacobian_times(z, np.tile(e / h, (len(z), 1))), column, atol=1e-5)

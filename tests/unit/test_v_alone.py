"""The V-alone prototype (tools/prototypes/v_alone.py): its two-layer V keeps the product's
roundness bound, and the fit tells a decreasing demo from one no V of that roundness follows."""

import numpy as np
import torch

from tools.prototypes.v_alone import one_layer, two_layer, uphill_share


def test_the_two_layer_v_is_as_round_as_the_one_layer_bound_for_random_weights():
    torch.manual_seed(3)
    eps = 0.05
    for _ in range(5):
        params, V = two_layer(16, eps)
        with torch.no_grad():
            for p in params:
                p.mul_(3.0)                               # far from the initialisation's scale
        z = 4.0 * torch.rand(1, 400, 2, dtype=torch.float64) - 2.0
        r2 = (z * z).sum(-1)
        value = V(z).detach()
        assert bool((value >= eps * r2 - 1e-9).all())
        assert bool((value <= (0.5 + eps) * r2 + 1e-9).all())


def test_a_straight_approach_is_left_downhill_and_a_circle_round_the_goal_is_not():
    s = np.linspace(0.0, 1.0, 32)[:, None]
    line_z, line_v = (1.0 - s) * np.array([1.0, 0.5]), np.tile([-1.0, -0.5], (32, 1))
    torch.manual_seed(0)
    assert uphill_share(*one_layer(8, 0.05), line_z, line_v, steps=300) == 0.0
    a = 2.0 * np.pi * s[:, 0]                             # unit speed round the goal: V cannot fall
    circle_z = np.stack([np.cos(a), np.sin(a)], 1)
    circle_v = 2.0 * np.pi * np.stack([-np.sin(a), np.cos(a)], 1)
    torch.manual_seed(0)
    assert uphill_share(*one_layer(8, 0.05), circle_z, circle_v, steps=300) > 0.5


def test_a_rate_that_falls_off_far_from_the_goal_asks_less_of_a_slow_approach():
    s = np.linspace(0.0, 1.0, 32)[:, None]
    z, v = (1.0 - 0.1 * s) * np.array([1.0, 0.0]), np.tile([-0.1, 0.0], (32, 1))   # too slow for alpha 1
    torch.manual_seed(0)
    uniform = uphill_share(*one_layer(8, 0.05), z, v, steps=300)
    torch.manual_seed(0)
    falling = uphill_share(*one_layer(8, 0.05), z, v, steps=300, v0=0.01)
    assert uniform == 1.0 and falling == 0.0

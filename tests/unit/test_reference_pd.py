"""The positive definite candidate the reference is held to (tools/prototypes/reference_pd.py):
the Bregman divergence of a convex network whose slope at the goal is not zero, and the swap
made on a loaded reference module (a stand-in here: the reference itself is not installed)."""

import types

import torch

from tools.prototypes.reference_pd import Bregman, hold_to_positive_definite


def sloped_convex(x):
    """Convex, with g(0) = log 2 and grad g(0) = (0.5, -1): what the reference's
    `Calibrate(PosDefICNN)` would leave in V as the linear term g(0) + grad g(0) . x."""
    return torch.nn.functional.softplus(x[:, :1] - 2.0 * x[:, 1:]) + 0.3 * (x ** 2).sum(1, keepdim=True)


def test_the_candidate_is_zero_at_the_goal_and_positive_elsewhere_with_no_slope_there():
    V = Bregman(sloped_convex, dim=2)
    x = torch.cat([torch.zeros(1, 2), 2.0 * torch.rand(500, 2, generator=torch.Generator().manual_seed(0)) - 1.0])
    x.requires_grad_(True)
    v = V(x)
    slope = torch.autograd.grad(v.sum(), x)[0]
    v, x = v.detach(), x.detach()
    assert abs(float(v[0])) < 1e-7
    assert bool((v[1:] >= 0.3 * (x[1:] ** 2).sum(1, keepdim=True) - 1e-6).all())   # >= the quadratic part
    naive = sloped_convex(x) - sloped_convex(torch.zeros(1, 2))                      # the reference's
    assert bool((naive[1:] < 0).any())                                               # is negative somewhere
    assert float(slope[0].abs().max()) < 1e-6


def test_the_loaded_module_builds_its_models_with_the_candidate_and_is_swapped_only_once():
    built = []

    def joint_lpf_ds_model(device=None, lsd=2, **kwargs):
        candidate = types.SimpleNamespace(f=sloped_convex)
        dynamics = types.SimpleNamespace(V=candidate)
        built.append(kwargs)
        return dynamics, candidate

    module = types.SimpleNamespace(joint_lpf_ds_model=joint_lpf_ds_model)
    hold_to_positive_definite(module)
    hold_to_positive_definite(module)            # a second load must not wrap the wrapper
    dynamics, candidate = module.joint_lpf_ds_model(device="cpu", lsd=2, alpha=0.01)
    assert built == [{"alpha": 0.01}]
    assert isinstance(dynamics.V, Bregman) and candidate is dynamics.V
    assert dynamics.V.g is sloped_convex

"""The SNDS policy written in torch with autograd: the reference that the numpy policy
(skills/snds.py, used for training and on the control path) is checked against.

Same equations as skills/snds.py; gradients come from torch.autograd, so the tests can
compare both the velocities and the hand-written reverse pass with it.
"""

import numpy as np
import torch
import torch.nn.functional as F

from skills.snds import TINY, Structure


def squareplus(a):
    return a + torch.sqrt(a * a + 1.0)


def _icnn(P, z):
    u = squareplus(P["u_raw"])
    u = (u / (u * (P["W"] * P["W"]).sum(1)).sum(-1, keepdim=True))[:, None]
    return (squareplus(z @ P["W"] + P["b"][:, None]) * u).sum(-1)


def lyapunov(P: dict, s: Structure, z: torch.Tensor) -> torch.Tensor:
    """V(z) for z (K, N, d); create_graph-friendly."""
    zero = torch.zeros_like(z[:, :1])
    I0 = _icnn(P, zero)
    zero.requires_grad_(True)
    J0 = torch.autograd.grad(_icnn(P, zero).sum(), zero, create_graph=True)[0]
    return _icnn(P, z) - I0 - (z * J0).sum(-1) + s.eps * (z * z).sum(-1)


def _mlp(P, z):
    return torch.tanh(z @ P["A0"] + P["c0"][:, None]) @ P["A2"]


def velocity(P: dict, s: Structure, z: torch.Tensor) -> torch.Tensor:
    if not s.stable:
        return _mlp(P, z)
    f = _mlp(P, z) - _mlp(P, torch.zeros_like(z[:, :1]))
    if not z.requires_grad:
        z = z.clone().requires_grad_(True)
    V = lyapunov(P, s, z)
    gV = torch.autograd.grad(V.sum(), z, create_graph=True)[0]
    q = (gV * f).sum(-1) + s.alpha * V
    n = torch.clamp((gV * gV).sum(-1), min=TINY)
    return f - gV * (F.relu(q) / n)[..., None]


def as_torch(P: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    return {k: torch.tensor(v, dtype=torch.float64, requires_grad=True) for k, v in P.items()}

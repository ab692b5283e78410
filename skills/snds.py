"""Stable neural dynamical systems (SNDS) in numpy, batched over the K policies of a cascade.

Every policy works in its segment's normalised coordinates z = (x - g) / L, so its
equilibrium is z = 0 (the subgoal) and the segment spans roughly the unit ball.

Lyapunov candidate (positive definite and convex by construction):
    I(z)  = sum_j u_j sq(w_j . z + b_j),  u = sq(u_raw) / c > 0   (input-convex; sq = squareplus)
    with c = sum_j sq(u_raw_j) |w_j|^2, which bounds I's Hessian by the identity (sq'' <= 1)
    V(z)  = I(z) - I(0) - grad I(0) . z + eps |z|^2
The first three terms are the Bregman divergence of a convex function (>= 0, = 0 at z = 0), so
V(0) = 0, eps |z|^2 <= V(z) <= (1/2 + eps) |z|^2, V is strictly convex and grad V(z) = 0 only at
z = 0: positive definite by construction, for any weights. The upper bound keeps V's level sets
round to within sqrt((1/2 + eps) / eps) (3.3 for eps = 0.05): a trajectory, which never leaves
its level set, never gets farther from the goal than that factor times its start distance.

Nominal dynamics f(z) = MLP(z) - MLP(0) (so f(0) = 0), projected so that V decreases:
    pi(z) = f - grad V * relu(grad V . f + alpha V) / |grad V|^2    =>  dV/dt <= -alpha V.

Plain behaviour cloning (stable=False) uses pi(z) = MLP(z): no Lyapunov network, no equilibrium.

This module is what a kept policy runs (float64, any batch). Training runs the same equations
through fused numba kernels with a hand-written reverse pass (skills/snds_kernels.py), and
pushes the gradients of the per-epoch constants back here (backward_constants); an op-for-op
torch reference in skills/snds_torch.py checks both in the tests.
"""

from dataclasses import dataclass

import numpy as np

LYAPUNOV_PARAMS = ("W", "b", "u_raw")
MLP_PARAMS = ("A0", "c0", "A2")
TINY = 1e-30


def floor(z: np.ndarray) -> float:
    """The least |grad V|^2 the projection divides by. In float64 (every policy that runs) only a
    guard against 0/0 at the subgoal. In float32 (training, skills/train.py) V and grad V carry
    rounding noise of ~1e-7 where both vanish, and r / |grad V|^2 would turn that noise into
    velocities of order 1 at the subgoal; float32's epsilon bounds the projection's correction
    there by the noise itself."""
    return TINY if z.dtype == np.float64 else float(np.finfo(z.dtype).eps)


@dataclass(frozen=True)
class Structure:
    """What a policy bank is, independent of its weights."""

    dim: int
    hidden: int
    stable: bool
    alpha: float = 1.0
    eps: float = 0.05

    def param_names(self) -> tuple[str, ...]:
        return (LYAPUNOV_PARAMS if self.stable else ()) + MLP_PARAMS

    def param_shapes(self, k: int) -> dict[str, tuple[int, ...]]:
        d, h = self.dim, self.hidden
        shapes = {"W": (k, d, h), "b": (k, h), "u_raw": (k, h),
                  "A0": (k, d, h), "c0": (k, h), "A2": (k, h, d)}
        return {name: shapes[name] for name in self.param_names()}


def init_params(structure: Structure, k: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    d, h = structure.dim, structure.hidden
    scale = {"W": 1.0 / np.sqrt(d), "b": 0.5, "u_raw": 0.5,
             "A0": 1.0 / np.sqrt(d), "c0": 0.5, "A2": 0.1 / np.sqrt(h)}
    return {name: rng.normal(0.0, scale[name], shape)
            for name, shape in structure.param_shapes(k).items()}


def squareplus(a):
    """sq(a) = a + sqrt(a^2 + 1): smooth, strictly convex, increasing, positive; no exp/log
    (the hot spot of training). Returns sq(a), sq'(a) and 1/sqrt(a^2 + 1) (sq'' = that cubed)."""
    r = np.sqrt(a * a + 1.0)
    ir = 1.0 / r
    return a + r, 1.0 + a * ir, ir


def _t(m):
    return m.transpose(0, 2, 1)


def constants(P: dict, s: Structure) -> dict:
    """Parameter-only terms shared by every point: I(0), grad I(0), MLP(0)."""
    c = {}
    c["m_0"] = np.tanh(P["c0"])
    c["f0"] = (c["m_0"][:, None] @ P["A2"])[:, 0]
    if s.stable:
        u, c["du"], _ = squareplus(P["u_raw"])
        c["u_pos"], c["w2"] = u, (P["W"] * P["W"]).sum(1)
        c["curvature"] = (u * c["w2"]).sum(-1)
        spb, sb, irb = squareplus(P["b"])
        c["ppb"] = irb * irb * irb
        c["u"], c["sb"], c["spb"] = u / c["curvature"][:, None], sb, spb
        c["I0"] = (spb * c["u"]).sum(-1)
        c["beta0"] = c["u"] * sb
        c["J0"] = np.einsum("kdh,kh->kd", P["W"], c["beta0"])
    return c


def forward(P: dict, C: dict, s: Structure, z: np.ndarray) -> np.ndarray:
    """Velocities pi(z) for z of shape (K, N, d)."""
    f = np.tanh(z @ P["A0"] + P["c0"][:, None]) @ P["A2"]
    if not s.stable:
        return f
    f = f - C["f0"][:, None]
    V, gV = lyapunov(P, C, s, z)
    r = np.maximum(np.vecdot(gV, f) + s.alpha * V, 0.0)
    n = np.maximum(np.vecdot(gV, gV), floor(gV))
    return f - (r / n)[..., None] * gV


def lyapunov(P: dict, C: dict, s: Structure, z: np.ndarray):
    """V(z) and grad V(z) for z of shape (K, N, d)."""
    sp, sa, _ = squareplus(z @ P["W"] + P["b"][:, None])
    J0 = C["J0"][:, None]
    V = (sp @ C["u"][..., None])[..., 0] - C["I0"][:, None] + np.vecdot(z, s.eps * z - J0)
    gV = (C["u"][:, None] * sa) @ _t(P["W"]) - J0 + 2.0 * s.eps * z
    return V, gV


def new_constant_grads(C: dict, s: Structure) -> dict:
    names = ("f0", "I0", "J0", "u") if s.stable else ()
    return {name: np.zeros_like(C[name]) for name in names}


def backward_constants(P: dict, C: dict, s: Structure, GC: dict, G: dict) -> None:
    """Push the accumulated gradients of I(0), grad I(0), MLP(0) and u into G."""
    if not s.stable:
        return
    m, g_f0 = C["m_0"], GC["f0"]
    G["A2"] += m[:, :, None] * g_f0[:, None, :]
    G["c0"] += np.einsum("kd,khd->kh", g_f0, P["A2"]) * (1.0 - m * m)
    u, sb = C["u"], C["sb"]
    g_J0, g_I0 = GC["J0"], GC["I0"]
    G["W"] += g_J0[:, :, None] * C["beta0"][:, None, :]
    g_beta0 = np.einsum("kd,kdh->kh", g_J0, P["W"])
    g_u = GC["u"] + g_I0[:, None] * C["spb"] + g_beta0 * sb
    G["b"] += g_I0[:, None] * u * sb + g_beta0 * u * C["ppb"]
    # u = u_pos / curvature, curvature = sum_j u_pos_j |w_j|^2
    c, u_pos = C["curvature"][:, None], C["u_pos"]
    S = (g_u * u_pos).sum(-1)[:, None] / (c * c)
    G["u_raw"] += (g_u / c - S * C["w2"]) * C["du"]
    G["W"] -= 2.0 * (S * u_pos)[:, None, :] * P["W"]

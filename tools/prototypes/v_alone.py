"""Prototype (no command uses it): how much of a LASA demo 0 can be a V-decreasing path for the
best Lyapunov function of a given roundness, V fitted alone. Figures in BENCHMARKS.md ("A
roundness chosen per shape from demo 0") and docs/architecture.md; kept so that they can be
reproduced:

    python -m tools.prototypes.v_alone [--shapes ...] [--eps 0.05 0.01 0.003] [--two-layer] [--v0 V0]

Why: the projection removes whatever part of the demo's velocity runs against V faster than
dV/dt <= -alpha V allows ("uphill" in `cascade lasa`). Joint training trades V against the
nominal flow, so its uphill share mixes the two. Here V alone minimises the demo-decrease loss
(skills/train.py `_DemoDecrease`, rate 2 alpha) on the demo's training samples, as the product
builds them, so the share left uphill at rate alpha is what V's form allows, not what training
found. The roundness is V's: eps |z|^2 <= V <= (1/2 + eps) |z|^2 for the product's V
(skills/snds.py); the two-layer input-convex V is held to the same kind of bound by dividing it
by a bound on its Hessian, so both compare at the same eps. `--v0` asks the same of a rate that
is not uniform, dV/dt <= -alpha V0 / (V0 + V) V: exponential near the goal, a fall at a rate of
about alpha V0 far from it (still globally asymptotically stable), so a demo may fall more
slowly where it starts.
"""

import argparse

import numpy as np
import torch

from skills import snds_torch
from skills.snds_torch import squareplus as _sq
from skills.config import TrainConfig
from skills.snds import Structure
from skills.train import training_set
from tools.lasa import SHAPES, load_shape

EPS = (0.05, 0.02, 0.01, 0.005, 0.003, 0.002, 0.001)


def one_layer(hidden: int, eps: float, dim: int = 2):
    """The product's V (skills/snds_torch.py), freshly initialised."""
    P = {"W": torch.randn(1, dim, hidden, dtype=torch.float64) / np.sqrt(dim),
         "b": 0.5 * torch.randn(1, hidden, dtype=torch.float64),
         "u_raw": 0.5 * torch.randn(1, hidden, dtype=torch.float64)}
    for p in P.values():
        p.requires_grad_(True)
    structure = Structure(dim, hidden, True, eps=eps)
    return list(P.values()), lambda z: snds_torch.lyapunov(P, structure, z)


def two_layer(hidden: int, eps: float, dim: int = 2):
    """I(z) = sum_k u_k sq(sum_j A_kj sq(w_j.z + b_j) + c_k) with A, u >= 0 (input-convex),
    divided by sum_k u_k ((sum_j A_kj 2|w_j|)^2 + 2 sum_j A_kj |w_j|^2) >= |Hessian of I|
    (sq' <= 2, sq'' <= 1), so that its Bregman divergence + eps |z|^2 is as round as the
    one-layer V's."""
    W = torch.randn(dim, hidden, dtype=torch.float64) / np.sqrt(dim)
    b, c, u = (0.5 * torch.randn(hidden, dtype=torch.float64) for _ in range(3))
    A = 0.5 * torch.randn(hidden, hidden, dtype=torch.float64)
    params = [W, b, A, c, u]
    for p in params:
        p.requires_grad_(True)

    def I(z):
        A_pos, u_pos = _sq(A) / hidden, _sq(u)
        w = (W * W).sum(0).sqrt()
        bound = (u_pos * ((A_pos @ (2.0 * w)) ** 2 + 2.0 * (A_pos @ (w * w)))).sum()
        return (_sq(_sq(z @ W + b) @ A_pos.T + c) * u_pos).sum(-1) / bound

    def V(z):
        zero = torch.zeros_like(z[..., :1, :]).requires_grad_(True)
        I0 = I(zero)
        slope = torch.autograd.grad(I0.sum(), zero, create_graph=True)[0]
        return I(z) - I0 - (z * slope).sum(-1) + eps * (z * z).sum(-1)

    return params, V


def uphill_share(params, V, z: np.ndarray, v: np.ndarray, alpha: float = 1.0, rate: float = 2.0,
                 steps: int = 3000, lr: float = 1e-2, v0: float | None = None) -> float:
    """Fit V to make (z, v) decrease at `rate` alpha; the share of samples left uphill at alpha.
    With v0, alpha is alpha v0 / (v0 + V) at each sample."""
    z = torch.tensor(z[None], dtype=torch.float64)
    v = torch.tensor(v[None], dtype=torch.float64)
    opt = torch.optim.Adam(params, lr=lr)

    def measure(create_graph: bool):
        zz = z.clone().requires_grad_(True)
        value = V(zz)
        grad = torch.autograd.grad(value.sum(), zz, create_graph=create_graph)[0]
        decay = alpha * value if v0 is None else alpha * v0 * value / (v0 + value)
        return grad, (grad * v).sum(-1), decay

    for _ in range(steps):
        grad, along, decay = measure(True)
        r = torch.relu(along + rate * decay)
        loss = (r * r / (grad * grad).sum(-1).clamp(min=1e-12)).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    _, along, decay = measure(False)
    return float((along + decay > 0).double().mean())


def demo_samples(name: str) -> tuple[np.ndarray, np.ndarray]:
    """Demo 0's training samples (z, dz/ds) as `cascade lasa` trains the shape, tube rows left out."""
    demo = load_shape(name).demo
    ts = training_set(demo.positions, demo.dt, TrainConfig())
    return ts.z[:ts.on_demo], ts.v[:ts.on_demo]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--shapes", nargs="+", default=list(SHAPES))
    parser.add_argument("--eps", nargs="+", type=float, default=list(EPS))
    parser.add_argument("--hidden", type=int, default=32)
    parser.add_argument("--two-layer", action="store_true")
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--v0", type=float, default=None, help="a rate alpha v0 / (v0 + V) instead of alpha")
    args = parser.parse_args(argv)
    make = two_layer if args.two_layer else one_layer
    for name in args.shapes:
        z, v = demo_samples(name)
        shares = []
        for eps in args.eps:
            torch.manual_seed(0)
            shares.append(f"eps {eps:g}: {uphill_share(*make(args.hidden, eps), z, v, steps=args.steps, v0=args.v0):.2f}")
        print(f"{name:18s} uphill  " + "  ".join(shares), flush=True)


if __name__ == "__main__":
    main()

"""Prototype (no command uses it): a star-shaped Lyapunov function for LASA, by learning the
policy in warped coordinates. Measured in docs/architecture.md ("LASA against the authors'
SNDS"); kept so that those figures can be reproduced and the idea taken further:

    python -m tools.prototypes.star_warp [--delta 0.2] [--shapes ...] [--seed 0]

Why: ours' V is convex, and a demo that swings out before it turns in (DoubleBendedLine) runs
uphill on every convex V ours trains; the projection then cuts its corner. Here the policy
is an ordinary SNDS in y = psi(z) = s(z / |z|) z, where s > 0 depends on the direction alone:
psi keeps rays, so it is a bijection (inverse y / s(y / |y|)) whose Jacobian
J = s I + z grad_s^T has determinant s^d. The flow in z is zdot = J^-1 pi(psi(z)), and
V(z) = V_y(psi(z)) is positive definite, falls at dV/dt <= -alpha V exactly as V_y does along
pi, and is star-shaped rather than convex.

The warp is fitted to demo 0 before training: h = log s is a kernel sum over the demo
samples' directions, h(u) = sum_k c_k exp(kappa (u . u_k - 1)), with the least RKHS norm
c^T K c such that log |y| falls along the demo by at least `delta` per unit of arc over
distance (slack allowed at a price), and |h| <= log(S_MAX).
"""

import argparse
from dataclasses import replace

import numpy as np
from scipy.optimize import minimize

from skills.config import TrainConfig
from skills.learn import structure_for
from skills.policy import Policy
from skills.train import TrainingSet, fit, training_set
from tools.lasa import (ETA_SHARE, RADIUS_SHARE, SHAPES, convergence_starts, field_fixed_step_distances,
                        field_metrics, load_shape)

WIDTH_DEG = 20.0       # kernel width over directions
NEAR_GOAL = 0.05       # samples nearer the goal (normalised) have no trustworthy direction
S_MAX = 10.0           # the warp's scale stays within [1 / S_MAX, S_MAX]
SLACK_PRICE = 100.0


class StarWarp:
    def __init__(self, z: np.ndarray, delta: float):
        r = np.linalg.norm(z, axis=1)
        keep = r > NEAR_GOAL
        u, r = z[keep] / r[keep, None], r[keep]
        self.kappa = 1.0 / (1.0 - np.cos(np.radians(WIDTH_DEG)))
        self.centres = u
        K = np.exp(self.kappa * (u @ u.T - 1.0))
        n, bound = len(u), np.log(S_MAX)
        arc = np.linalg.norm(np.diff(u * r[:, None], axis=0), axis=1)
        # log r[j+1] + h[j+1] <= log r[j] + h[j] - delta arc_j / r_j (+ slack_j)
        D, rhs = K[1:] - K[:-1], np.log(r[:-1]) - np.log(r[1:]) - delta * arc / r[:-1]
        zeros = np.zeros((n - 1, n))
        constraints = [
            {"type": "ineq", "fun": lambda x: rhs + x[n:] - D @ x[:n], "jac": lambda x: np.hstack([-D, np.eye(n - 1)])},
            {"type": "ineq", "fun": lambda x: bound - K @ x[:n], "jac": lambda x: np.hstack([-K, zeros.T])},
            {"type": "ineq", "fun": lambda x: bound + K @ x[:n], "jac": lambda x: np.hstack([K, zeros.T])},
            {"type": "ineq", "fun": lambda x: x[n:], "jac": lambda x: np.hstack([zeros, np.eye(n - 1)])}]
        result = minimize(lambda x: x[:n] @ K @ x[:n] + SLACK_PRICE * x[n:] @ x[n:], np.zeros(2 * n - 1),
                          jac=lambda x: np.concatenate([2 * K @ x[:n], 2 * SLACK_PRICE * x[n:]]),
                          constraints=constraints, method="SLSQP", options={"maxiter": 500})
        self.c, self.slack = result.x[:n], float(result.x[n:].max())

    def scale(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """s(z / |z|) and its gradient in z (tangential, over |z|), for z (N, d)."""
        r = np.maximum(np.linalg.norm(z, axis=1, keepdims=True), 1e-12)
        u = z / r
        k = np.exp(self.kappa * (u @ self.centres.T - 1.0))
        s = np.exp(k @ self.c)
        grad_u = self.kappa * (k * self.c) @ self.centres
        grad_z = (grad_u - u * (grad_u * u).sum(1, keepdims=True)) / r
        return s, s[:, None] * grad_z

    def psi(self, z):
        return z * self.scale(z)[0][:, None]

    def jacobian_times(self, z, v):
        s, g = self.scale(z)
        return s[:, None] * v + z * (g * v).sum(1, keepdims=True)

    def jacobian_solve(self, z, w):
        s, g = self.scale(z)                 # J^-1 = (I - z g^T / s) / s, as g . z = 0
        return (w - z * ((g * w).sum(1) / s)[:, None]) / s[:, None]


def warped_set(t: TrainingSet, warp) -> TrainingSet:
    """A training set carried into the warp's coordinates y = psi(z): positions mapped, velocities
    pushed forward by the Jacobian."""
    return replace(t, z=warp.psi(t.z), v=warp.jacobian_times(t.z, t.v),
                   rollout=warp.psi(t.rollout.reshape(-1, t.z.shape[1])).reshape(t.rollout.shape))


class WarpedField:
    """A policy learned in y as a velocity field in the data's units (any warp with psi and
    jacobian_solve)."""

    def __init__(self, policy: Policy, warp: StarWarp):
        self.policy, self.warp, self.goal = policy, warp, policy.goal

    def velocity(self, X):
        p = self.policy
        z = (np.asarray(X, dtype=np.float64) - p.goal) / p.length
        return self.warp.jacobian_solve(z, p.velocity(p.goal + p.length * self.warp.psi(z)))


def converged_at_demo_rate(field, shape, seed: int) -> float:
    """tools/lasa.py's conv. @dt: the share of its starts whose fixed-step rollout at the demo's
    dt ends within RADIUS_SHARE of the extent from the goal (field: a Policy or a WarpedField)."""
    p = getattr(field, "policy", field)
    final = field_fixed_step_distances(field, convergence_starts(shape, seed), shape.demo.dt, p.duration, p.length)
    return float(np.mean(final <= RADIUS_SHARE * shape.extent))


def run(names=SHAPES, delta: float = 0.2, cfg: TrainConfig = TrainConfig()) -> dict:
    """Per shape: DTW and conv. @dt of the warped policy (tools/lasa.py's metrics, the starts of
    shape k drawn with seed + k as there) and the warp's largest slack."""
    shapes = [load_shape(n) for n in names]
    sets = [training_set(s.positions[0], s.demo.dt, replace(cfg, eta=ETA_SHARE * s.extent)) for s in shapes]
    warps = [StarWarp(t.demo, delta) for t in sets]
    structure = structure_for(cfg, 2)
    result = fit([warped_set(t, w) for t, w in zip(sets, warps)], structure, cfg)
    out = {}
    for k, (t, w, shape) in enumerate(zip(sets, warps, shapes)):
        policy = Policy(structure, {n: a[k:k + 1] for n, a in result.params.items()}, t.goal, t.length, t.duration)
        field = WarpedField(policy, w)
        out[shape.name] = {"dtw": field_metrics(field, shape)["dtw"], "slack": w.slack,
                           "converged_at_demo_rate": converged_at_demo_rate(field, shape, cfg.seed + k)}
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--shapes", nargs="+", default=list(SHAPES))
    p.add_argument("--delta", type=float, default=0.2)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    out = run(args.shapes, args.delta, TrainConfig(seed=args.seed))
    for name, m in out.items():
        print(f"{name}: DTW {m['dtw']:.2f}, conv. @dt {m['converged_at_demo_rate']:.2f} "
              f"(largest slack {m['slack']:.2f})")
    print(f"mean DTW {np.mean([m['dtw'] for m in out.values()]):.2f}")


if __name__ == "__main__":
    main()

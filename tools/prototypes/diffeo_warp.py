"""Prototype (no command uses it): a Lyapunov function shaped by the demonstration through a
diffeomorphism, for LASA. Measured in docs/architecture.md ("LASA against the authors' SNDS");
kept so that those figures can be reproduced and the idea carried into the product:

    python -m tools.prototypes.diffeo_warp [--shapes ...] [--seed 0]

Why: ours' V is convex, so a demo that swings out, winds or hooks before it reaches its goal
runs uphill on it and the projection cuts the corner (tools/lasa.py "uphill"). Here the SNDS
(skills/snds.py, unchanged) is trained in y = phi(z) - phi(0), where phi is a diffeomorphism of
the plane fitted before training to unroll demo 0 onto a straight ray into the goal. A straight
path into the minimum of a convex function is a decreasing path of it, so in y the demo is
V-decreasing for whichever convex V training finds. The flow in z is zdot = J(z)^-1 pi(phi(z)),
V(z) = V_y(phi(z) - phi(0)) is positive definite and falls at dV/dt <= -alpha V exactly as V_y
does, because phi is a bijection of the whole plane with an invertible Jacobian everywhere.

phi is diffeomorphic matching (Perrin & Schlehuber-Caissier 2016): a composition of Gaussian
bumps x -> x + exp(-rho^2 |x - p|^2) v, each a diffeomorphism when rho |v| < sqrt(e / 2). Each
bump moves the demo sample farthest from its target a share BETA of the way there, with the
rho that fits all samples best, capped so that the bump is at least WIDTH wide (narrower bumps
fit the demo exactly and make the flow beside it stiff: conv. @dt fell to 0 on a dev shape).
The targets lie on the ray from the goal through demo 0's start, at each sample's remaining arc
length, the whole scaled down to at most LENGTH_CAP times the demo's reach (a spiral's unrolled
length is 5x its reach, more than bumps of that width can stretch it).

Both the convex V and the warped one are trained in the one batch, and per shape the one whose
rollouts from demo 0's start and from starts beside it follow demo 0 better (DTW) is kept: the
choice sees only the training demo, like the project's snapshot selection.
"""

import argparse
from dataclasses import replace

import numba
import numpy as np
from scipy.optimize import minimize_scalar

from skills.config import TrainConfig
from skills.learn import structure_for
from skills.policy import Policy
from skills.rollout import rollout
from skills.train import fit, training_set
from tools.lasa import ETA_SHARE, RADIUS_SHARE, ROLLOUT_FACTOR, SHAPES, dtw, field_metrics, load_shape, resample
from tools.prototypes.star_warp import WarpedField, converged_at_demo_rate, warped_set

BUMPS = 150
BETA = 0.5
WIDTH = 0.3            # normalised units: the least 1 / rho
MARGIN = 0.9           # rho |v| <= MARGIN sqrt(e / 2)
LENGTH_CAP = 2.0       # the target ray is at most this many times the demo's reach long
FIT_SAMPLES = 200      # demo samples the warp is fitted to
DISPLACED = 0.05       # the choice's displaced starts, as a share of the extent
INVERTIBLE = np.sqrt(np.e / 2)


class DiffeoWarp:
    def __init__(self, demo: np.ndarray, bumps: int = BUMPS, width: float = WIDTH, cap: float = LENGTH_CAP):
        X = np.array(demo, dtype=np.float64)
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(X, axis=0), axis=1))])
        reach = np.linalg.norm(X, axis=1).max()
        Y = min(1.0, cap * reach / arc[-1]) * (arc[-1] - arc)[:, None] * (X[0] / np.linalg.norm(X[0]))
        centres, moves, rhos = [], [], []
        for _ in range(bumps):
            m = int(np.argmax(np.linalg.norm(Y - X, axis=1)))
            p, v = X[m].copy(), BETA * (Y[m] - X[m])
            if not np.linalg.norm(v) > 1e-9:
                break
            def misfit(rho, p=p, v=v):
                return np.sum((Y - X - np.exp(-rho * rho * np.sum((X - p) ** 2, 1))[:, None] * v) ** 2)
            rho = minimize_scalar(misfit, bounds=(0.0, min(MARGIN * INVERTIBLE / np.linalg.norm(v), 1.0 / width)),
                                  method="bounded").x
            X = X + np.exp(-rho * rho * np.sum((X - p) ** 2, 1))[:, None] * v
            centres.append(p), moves.append(v), rhos.append(rho)
        self.p, self.v, self.rho = np.array(centres), np.array(moves), np.array(rhos)
        self.residual = float(np.linalg.norm(Y - X, axis=1).max())
        self.origin = _compose(self.p, self.v, self.rho, np.zeros((1, X.shape[1])))[0]

    def psi(self, z):
        return _compose(self.p, self.v, self.rho, np.ascontiguousarray(z, dtype=np.float64)) - self.origin

    def jacobian_times(self, z, w):
        return _tangent(self.p, self.v, self.rho, np.ascontiguousarray(z, dtype=np.float64),
                        np.ascontiguousarray(w, dtype=np.float64), False)

    def jacobian_solve(self, z, w):
        return _tangent(self.p, self.v, self.rho, np.ascontiguousarray(z, dtype=np.float64),
                        np.ascontiguousarray(w, dtype=np.float64), True)


@numba.njit(cache=True)
def _compose(P, Vb, R, Z):
    out = np.empty_like(Z)
    for i in range(Z.shape[0]):
        x = Z[i].copy()
        for k in range(len(R)):
            x += np.exp(-R[k] * R[k] * np.sum((x - P[k]) ** 2)) * Vb[k]
        out[i] = x
    return out


@numba.njit(cache=True)
def _tangent(P, Vb, R, Z, W, inverse):
    """J(z) w, or J(z)^-1 w: J is the product of the bumps' Jacobians I + v g^T, g the gradient
    of the bump's weight, each inverted by Sherman-Morrison (1 + g . v > 0 by the rho cap)."""
    n, d, K = Z.shape[0], Z.shape[1], len(R)
    out = np.empty_like(W)
    G = np.empty((K, d))
    for i in range(n):
        x = Z[i].copy()
        w = W[i].copy()
        for k in range(K):
            e = np.exp(-R[k] * R[k] * np.sum((x - P[k]) ** 2))
            G[k] = -2.0 * R[k] * R[k] * e * (x - P[k])
            if not inverse:
                w += np.dot(G[k], w) * Vb[k]
            x += e * Vb[k]
        if inverse:
            for k in range(K - 1, -1, -1):
                w -= np.dot(G[k], w) / (1.0 + np.dot(G[k], Vb[k])) * Vb[k]
        out[i] = w
    return out


def followed(field, shape) -> float:
    """How well the field follows demo 0, which is all the choice may look at: the mean DTW
    against demo 0 of rollouts from its start and from four starts DISPLACED x its extent away
    (+-x, +-y). From the start alone, a dev shape kept a warp that follows demo 0 and diverges
    a few millimetres beside it (BendedLine with 300 bumps: 112.9 against the convex 10.9)."""
    p0 = shape.positions[0]
    offsets = [np.zeros(2)] + [DISPLACED * shape.extent * np.array(o) for o in ((1, 0), (-1, 0), (0, 1), (0, -1))]
    return float(np.mean([dtw(resample(rollout(field, p0[0] + o, shape.demo.dt, ROLLOUT_FACTOR * len(p0),
                                               RADIUS_SHARE * shape.extent)), resample(p0)) for o in offsets]))


def run(names=SHAPES, cfg: TrainConfig = TrainConfig(), bumps: int = BUMPS) -> dict:
    """Per shape: DTW (tools/lasa.py's, over the 7 demos) and conv. @dt of the convex and the
    warped policy, which one the choice keeps, and the warp's residual."""
    shapes = [load_shape(n) for n in names]
    sets = [training_set(s.positions[0], s.demo.dt, replace(cfg, eta=ETA_SHARE * s.extent)) for s in shapes]
    dense = [training_set(s.positions[0], s.demo.dt,
                          replace(cfg, eta=ETA_SHARE * s.extent, method="ours-paper", samples=FIT_SAMPLES))
             for s in shapes]
    warps = [DiffeoWarp(d.demo, bumps) for d in dense]
    structure = structure_for(cfg, 2)
    result = fit(sets + [warped_set(t, w) for t, w in zip(sets, warps)], structure, cfg)
    out = {}
    for k, (t, w, shape) in enumerate(zip(sets, warps, shapes)):
        def policy(row):
            return Policy(structure, {n: a[row:row + 1] for n, a in result.params.items()}, t.goal, t.length,
                          t.duration)
        fields = {"convex": policy(k), "warped": WarpedField(policy(len(sets) + k), w)}
        row = {label: {"dtw": field_metrics(f, shape)["dtw"], "followed": followed(f, shape),
                       "converged_at_demo_rate": converged_at_demo_rate(f, shape, cfg.seed + k)}
               for label, f in fields.items()}
        out[shape.name] = row | {"chosen": min(fields, key=lambda label: row[label]["followed"]),
                                 "residual": w.residual}
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--shapes", nargs="+", default=list(SHAPES))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--alpha", type=float, default=TrainConfig.alpha)
    p.add_argument("--samples", type=int, default=TrainConfig.samples)
    p.add_argument("--bumps", type=int, default=BUMPS)
    args = p.parse_args()
    out = run(args.shapes, TrainConfig(seed=args.seed, alpha=args.alpha, samples=args.samples), args.bumps)
    for name, r in out.items():
        kept = r[r["chosen"]]
        print(f"{name}: DTW {kept['dtw']:.2f}, conv. @dt {kept['converged_at_demo_rate']:.2f} ({r['chosen']} kept; "
              f"convex {r['convex']['dtw']:.2f}, warped {r['warped']['dtw']:.2f}, "
              f"warp residual {r['residual']:.2f})")
    for label in ("convex", "warped"):
        print(f"mean DTW {label}: {np.mean([r[label]['dtw'] for r in out.values()]):.2f}")
    print(f"mean DTW kept: {np.mean([r[r['chosen']]['dtw'] for r in out.values()]):.2f}")


if __name__ == "__main__":
    main()

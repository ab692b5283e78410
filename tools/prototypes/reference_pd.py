"""Prototype (no command uses it): the authors' SNDS held to a positive definite Lyapunov
function, to measure what its LASA lead over ours rests on. Figures in docs/architecture.md
("LASA against the authors' SNDS") and BENCHMARKS.md; kept so that they can be reproduced:

    python -m tools.prototypes.reference_pd --reference CHECKOUT [--shapes ...] [--seed 0]
        [--epochs 10000] [--out FILE]
    cascade lasa --no-ablation --seed 0 --shapes ... --reference-results FILE   (ours next to it)

Why: the reference's candidate is V(x) = g(x) - g(0) + eps |x|^2 with g input-convex
(src/nns/deep_dynamics.py, `Calibrate(PosDefICNN)`). It keeps g's slope at the goal, so it is
not positive definite and is negative on up to 27 % of the certificate box, where its
dV/dt <= -alpha V lets the distance to the goal grow. Here the same model gets, in place of
that candidate, the Bregman divergence of the same g,
    V(x) = g(x) - g(0) - grad g(0) . x + eps |x|^2,
which is >= eps |x|^2 (g is convex): positive definite, as ours' V is (skills/snds.py). All
else is the reference's, trained and scored as tools/lasa_reference.py does (same data, seed,
settings, epochs, metric code). The swap is made on the loaded module (its
`joint_lpf_ds_model`), not in the checkout's files.
"""

import argparse
import json
from pathlib import Path

import torch

from tools.lasa import SHAPES
from tools.lasa_reference import REFERENCE_EPOCHS, load_reference, reference_benchmark


class Bregman(torch.nn.Module):
    """The Bregman divergence at 0 of the convex network g (dim inputs)."""

    def __init__(self, g, dim: int):
        super().__init__()
        self.g, self.dim = g, dim

    def forward(self, x):
        zero = torch.zeros(1, self.dim, requires_grad=True)
        g0 = self.g(zero)
        slope = torch.autograd.grad(g0.sum(), zero, create_graph=True)[0]
        return self.g(x) - g0 - (x * slope).sum(1, keepdim=True)


def hold_to_positive_definite(module) -> None:
    """Make every NL_DS the loaded reference builds from now on use the Bregman candidate."""
    build = getattr(module, "_built_by_reference", module.joint_lpf_ds_model)

    def joint_lpf_ds_model(*args, lsd=2, **kwargs):
        dynamics, candidate = build(*args, lsd=lsd, **kwargs)
        dynamics.V = Bregman(candidate.f, lsd)   # candidate = Calibrate(PosDefICNN): .f is g + eps|x|^2
        return dynamics, dynamics.V

    module._built_by_reference = build
    module.joint_lpf_ds_model = joint_lpf_ds_model


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--reference", type=Path, required=True, help="a checkout of stable-imitation-policy")
    p.add_argument("--shapes", nargs="+", default=list(SHAPES))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--epochs", type=int, default=REFERENCE_EPOCHS)
    p.add_argument("--out", type=Path, help="write the results as a lasa_reference.json, which "
                                            "`cascade lasa --reference-results FILE` compares ours with")
    a = p.parse_args(argv)
    hold_to_positive_definite(load_reference(a.reference))
    results = reference_benchmark(a.reference, a.shapes, a.epochs, a.seed, quiet=True)
    results["settings"] = results["settings"] | {"lyapunov": "bregman (tools/prototypes/reference_pd.py)"}
    if a.out:
        a.out.write_text(json.dumps({"reference": results}, indent=1))
    print(f"{'shape':18} {'DTW':>6} {'conv. @dt':>9} {'V < 0':>6} {'train s':>8}")
    for name, r in results["per_shape"].items():
        print(f"{name:18} {r['dtw']:6.2f} {r['converged_at_demo_rate']:9.2f} {r['lyapunov_negative']:6.3f} "
              f"{r['train_s']:8.0f}")


if __name__ == "__main__":
    main()

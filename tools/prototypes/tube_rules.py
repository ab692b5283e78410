"""Prototype (no command uses it): other rules for the tube's velocities, measured on LASA in
BENCHMARKS.md ("Every lever at a glance" and the bullets under it) and not adopted; kept so
that those figures can be reproduced:

    python -m tools.prototypes.tube_rules --rule frame [--v-along] [--seed 0] [--shapes ...]
                                          [--config train.yaml]

The product's tube (skills.train._tube) gives a point p beside the demo the velocity of its
nearest demo sample j plus a pull back onto the demo upstream of j. That pull makes every start
beside demo 0 trace demo 0, so on LASA the rollouts from the other demos' starts collapse onto
it. The rules here keep the same points (skills.train.tube_points) and change their targets:

    pull          the product's rule (for a run side by side)
    transport     v_j alone: the offset carried along, no pull
    shrink-pull   v_j + (z_j - p) / (1 - s_j), s_j the normalised time of sample j, the gain
                  capped at `tube_gain`: the offset shrinks in proportion to the time left
    frame         v_j + omega_j R90 (p - z_j) + rate_j (p - z_j): the offset rides in the
                  demo's moving frame (omega_j the turn rate of the demo's heading, rate_j the
                  rate at which the demo closes in on the goal, relative, at most 0), the copy
                  rule "frame" of tools/lasa.py `copies`; 2-D only
    frame-pull    frame, plus a pull of 1 per duration onto z_j

--v-along applies the demo-decrease term (skills.train._DemoDecrease) to the tube's points too,
with their targets, so that the paths beside the demo are V-decreasing as well and the
projection need not bend them in.

The rule is swapped in for the run and restored after it (`rule_in_training`).
"""

import argparse
import contextlib
import json
import time
from dataclasses import replace

import numpy as np

from skills import TrainConfig
from skills.config import load_config
from skills import train as train_module
from tools.lasa import SHAPES, field_metrics, load_shape, train_shapes

MAX_SHRINK = 8.0       # per duration: the product's tube_gain


def transport(z, v, radius, cfg):
    points, nearest = train_module.tube_points(z, radius, cfg)
    return points, v[nearest]


def shrink_pull(z, v, radius, cfg):
    points, nearest = train_module.tube_points(z, radius, cfg)
    s = np.linspace(0.0, 1.0, len(z))[nearest]
    gain = np.minimum(1.0 / np.maximum(1.0 - s, 1e-9), MAX_SHRINK)
    return points, v[nearest] + gain[:, None] * (z[nearest] - points)


def frame(z, v, radius, cfg, pull_gain: float = 0.0):
    if z.shape[1] != 2:
        raise ValueError("the frame rule is defined in the plane only")
    points, nearest = train_module.tube_points(z, radius, cfg)
    ds = 1.0 / (len(z) - 1)
    heading = np.unwrap(np.arctan2(v[:, 1], v[:, 0]))
    speed = np.linalg.norm(v, axis=1)
    for i in range(len(z) - 2, -1, -1):        # the subgoal's sample (velocity 0) keeps the heading before it
        if speed[i + 1] < 1e-9:
            heading[i + 1] = heading[i]
    omega = np.gradient(heading, ds)
    r = np.linalg.norm(z, axis=1)
    rate = np.clip(np.gradient(r, ds) / np.maximum(r, 0.05), -MAX_SHRINK, 0.0)
    offset = points - z[nearest]
    turned = np.stack([-offset[:, 1], offset[:, 0]], axis=1)
    return points, (v[nearest] + omega[nearest, None] * turned + rate[nearest, None] * offset
                    - pull_gain * offset)


def frame_pull(z, v, radius, cfg):
    return frame(z, v, radius, cfg, pull_gain=1.0)


RULES = {"pull": None, "transport": transport, "shrink-pull": shrink_pull, "frame": frame, "frame-pull": frame_pull}


class _DecreaseAlongTube(train_module._DemoDecrease):
    """The demo-decrease term on every training point, the tube's included."""

    def __init__(self, v, on_demo, structure, cfg):
        super().__init__(v, v.shape[1], structure, cfg)


@contextlib.contextmanager
def rule_in_training(rule: str, v_along: bool = False):
    """skills.train trains with tube rule `rule` (and the decrease term along the tube) inside."""
    saved = train_module._tube, train_module._DemoDecrease
    if RULES[rule] is not None:          # None: the product's own
        train_module._tube = RULES[rule]
    if v_along:
        train_module._DemoDecrease = _DecreaseAlongTube
    try:
        yield
    finally:
        train_module._tube, train_module._DemoDecrease = saved


def measure(shapes: list[str], rule: str, v_along: bool, cfg: TrainConfig) -> dict[str, float]:
    """Each shape's DTW (tools/lasa.py field_metrics) with `rule` in training."""
    loaded = [load_shape(name) for name in shapes]
    with rule_in_training(rule, v_along):
        cascades, _ = train_shapes(loaded, cfg)
    return {shape.name: field_metrics(c, shape)["dtw"] for c, shape in zip(cascades, loaded)}


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rule", choices=sorted(RULES), default="frame")
    p.add_argument("--v-along", action="store_true", help="the demo-decrease term on the tube's points too")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--epochs", type=int, help="training epochs (default: the config's)")
    p.add_argument("--config", help="YAML file of training settings, as for cascade train (e.g. tube_gain)")
    p.add_argument("--shapes", nargs="+", default=list(SHAPES))
    args = p.parse_args(argv)
    start = time.perf_counter()
    cfg = load_config(args.config) if args.config else TrainConfig()
    cfg = replace(cfg, seed=args.seed, epochs=args.epochs or cfg.epochs)
    dtw = measure(args.shapes, args.rule, args.v_along, cfg)
    print(json.dumps({name: round(value, 2) for name, value in dtw.items()}))
    print(f"rule {args.rule}{' + V along' if args.v_along else ''}, seed {args.seed}: mean DTW "
          f"{np.mean(list(dtw.values())):.2f} over {len(dtw)} shapes, {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()

"""cascade plot NAME --store DIR --out DIR: demo vs cascade rollouts, and per segment the
policy's streamlines with contours of V."""

from pathlib import Path

from skills.cascade import Cascade
from tools.plots import plot_rollouts, plot_segment_fields


def add_arguments(p):
    p.add_argument("name", help="skill name in the store, or NAME/VERSION")
    p.add_argument("--store", type=Path, required=True, help="skill store directory")
    p.add_argument("--out", type=Path, required=True, help="directory for the PNG files")


def run(args) -> int:
    cascade = Cascade.load(args.store / args.name)
    for path in plot_rollouts(cascade, args.out) + plot_segment_fields(cascade, args.out):
        print(path)
    return 0

"""cascade lasa [--shapes ...] [--out DIR] [--epochs N] [--no-ablation]: the LASA handwriting
benchmark, single-shot (train on demo 0, evaluate on all 7); the method is in tools/lasa.py."""

from dataclasses import replace
from pathlib import Path

from tqdm import tqdm

from skills.config import TrainConfig
from tools.lasa import SHAPES, benchmark, table


def add_arguments(p):
    p.add_argument("--shapes", nargs="+", default=list(SHAPES), metavar="SHAPE",
                   help=f"LASA shapes (default: {' '.join(SHAPES)})")
    p.add_argument("--out", type=Path, default=Path("lasa_results"),
                   help="directory for lasa.md, lasa.json and the plots (default ./lasa_results)")
    p.add_argument("--epochs", type=int, help="training epochs (default 10000)")
    p.add_argument("--seed", type=int, help="training and evaluation seed (default 0)")
    p.add_argument("--no-ablation", dest="ablation", action="store_false",
                   help="skip the gamma = 1 (velocity loss only) ablation")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args) -> int:
    overrides = {k: getattr(args, k) for k in ("epochs", "seed") if getattr(args, k) is not None}
    cfg = replace(TrainConfig(), **overrides)
    bars = {}

    def progress(label, epoch, losses):
        if label not in bars:
            bars[label] = tqdm(total=cfg.epochs, desc=f"LASA {label}", unit="epoch", disable=args.quiet)
        bars[label].update(epoch - bars[label].n)
        bars[label].set_postfix(loss=f"{losses.max():.4f}")

    results = benchmark(args.shapes, cfg, args.ablation, args.out, progress)
    for bar in bars.values():
        bar.close()
    print(table(results))
    print(f"written: {args.out / 'lasa.md'}, {args.out / 'lasa.json'}, {args.out}/lasa_<shape>.png")
    return 0

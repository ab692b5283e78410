"""cascade lasa [--shapes ...] [--out DIR] [--epochs N] [--config train.yaml] [--no-ablation]
[--reference PATH | --reference-results FILE ...]: the LASA handwriting benchmark, single-shot
(train on demo 0, evaluate on all 7); the method is in tools/lasa.py, the comparison with the
authors' SNDS (--reference trains it, ~10 min of CPU a shape; --reference-results reads the
lasa_reference.json of earlier runs) in tools/lasa_reference.py."""

from pathlib import Path

from skills.config import TrainConfig, config_from_mapping, load_config
from skills.errors import InvalidArgument
from skills.files import check_writable
from tools.cli.errors import distinct_choices
from tools.cli.progress import Progress
from tools.lasa import SHAPES, benchmark, table
from tools.lasa_reference import (REFERENCE_EPOCHS, checked_reference, compare, comparison_table,
                                  load_reference_results, reference_benchmark, write_comparison)


def add_arguments(p):
    p.add_argument("--shapes", nargs="+", default=list(SHAPES), metavar="SHAPE",
                   help=f"LASA shapes (default: {' '.join(SHAPES)})")
    p.add_argument("--out", type=Path, default=Path("lasa_results"),
                   help="directory for lasa.md, lasa.json and the plots (default ./lasa_results)")
    p.add_argument("--epochs", type=int, help="training epochs (default 10000)")
    p.add_argument("--seed", type=int, help="training and evaluation seed (default 0)")
    p.add_argument("--config", type=Path,
                   help="YAML file of training settings, as for cascade train (method ours); flags override it")
    p.add_argument("--no-ablation", dest="ablation", action="store_false",
                   help="skip the gamma = 1 (velocity loss only) ablation")
    p.add_argument("--reference", type=Path, metavar="PATH",
                   help="also train the reference SNDS from this checkout of "
                        "github.com/aminabyaneh/stable-imitation-policy and compare it shape by shape")
    p.add_argument("--reference-results", type=Path, nargs="+", metavar="FILE",
                   help="compare with the reference's figures in these lasa_reference.json files "
                        "(written by earlier --reference runs) instead of training it again")
    p.add_argument("--reference-epochs", type=int, metavar="N",
                   help=f"training epochs of the reference (default {REFERENCE_EPOCHS}, its own default)")
    p.add_argument("--force", action="store_true", help="replace an earlier run's lasa.json in --out (default: "
                                                         "refuse; its lasa_reference.json is kept either way)")
    p.add_argument("--quiet", action="store_true", help="no progress (bar or lines)")


def run(args) -> int:
    overrides = {k: getattr(args, k) for k in ("epochs", "seed") if getattr(args, k) is not None}
    cfg = config_from_mapping(overrides, load_config(args.config) if args.config else TrainConfig(), "command line")
    bars = {}

    def progress(label, epoch, losses):
        if label not in bars:
            bars[label] = Progress(cfg.epochs, f"LASA {label}", "epoch", args.quiet)
        bars[label].update_to(epoch, loss=f"{losses.max():.4f}")   # again: the next shape, or after a split

    if args.reference is not None and args.reference_results:
        raise InvalidArgument("--reference trains the reference, --reference-results reads it: give one")
    if args.reference_epochs is not None and args.reference is None:
        raise InvalidArgument("--reference-epochs is for --reference (training the reference here)")
    args.reference_epochs = REFERENCE_EPOCHS if args.reference_epochs is None else args.reference_epochs
    distinct_choices(args.shapes, None, "--shapes")     # the dataset names the unknown ones
    check_writable(args.out, folder=True)
    if (args.out / "lasa.json").exists() and not args.force:     # minutes of training a shape, replaced unasked
        raise InvalidArgument(f"--out {args.out} holds an earlier run (lasa.json); choose another --out, or pass "
                              "--force to replace it")
    if args.reference is not None:
        checked_reference(args.reference, args.reference_epochs)
    stored = load_reference_results(args.reference_results, args.shapes) if args.reference_results else None
    results = benchmark(args.shapes, cfg, args.ablation, args.out, progress)
    for bar in bars.values():
        bar.close()
    print(table(results))
    print(f"written: {args.out / 'lasa.md'}, {args.out / 'lasa.json'}, {args.out}/lasa_<shape>.png")
    if args.reference is not None or stored is not None:
        reference = stored or reference_benchmark(args.reference, args.shapes, args.reference_epochs, cfg.seed,
                                                  args.quiet)
        comparison = compare(results, reference)
        print()
        print(comparison_table(comparison))
        print("written: " + ", ".join(str(p) for p in write_comparison(reference, comparison, args.out)))
    return 0

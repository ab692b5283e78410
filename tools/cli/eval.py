"""cascade eval --tasks all --methods ours,bc-seg,bc,snds --conditions deterministic,noisy,perturbed
--seeds 3 --episodes 10 --out DIR: the paper's experiments in PyBullet (logic in tools/evaluate.py)."""

import os
import time
from pathlib import Path

from tqdm import tqdm

from skills.config import METHODS
from skills.errors import InvalidArgument
from tools.conditions import CONDITIONS
from tools.evaluate import EvalConfig, episodes_of, evaluate

TASKS = EvalConfig().tasks


def _choices(text: str, known, what: str) -> tuple:
    chosen = tuple(known) if text == "all" else tuple(t.strip() for t in text.split(",") if t.strip())
    unknown = [c for c in chosen if c not in known]
    if unknown or not chosen:
        raise InvalidArgument(f"--{what}: unknown {unknown or text!r}; choose from {', '.join(known)} or all")
    return chosen


def add_arguments(p):
    p.add_argument("--tasks", default="all", help=f"comma-separated: {','.join(TASKS)} (default all)")
    p.add_argument("--methods", default="ours,bc-seg,bc,snds")
    p.add_argument("--conditions", default="deterministic,noisy,perturbed")
    p.add_argument("--seeds", type=int, default=3, help="training seeds per method")
    p.add_argument("--episodes", type=int, default=10, help="episodes per seed and condition")
    p.add_argument("--epochs", type=int, default=10_000)
    p.add_argument("--eta", type=float, default=0.01)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="tasks evaluated in parallel processes")
    p.add_argument("--through-service", action="store_true",
                   help="deterministic condition only: run every unit in-process and again through "
                        "`cascade serve` + `cascade sim --lockstep`, and compare them episode by episode")
    p.add_argument("--full-timeouts", action="store_true",
                   help="run every timed-out subgoal out to its 1000 steps instead of stopping a stalled "
                        "one early (same scores, several times slower for the baselines)")
    p.add_argument("--quiet", action="store_true")


def run(args) -> int:
    if args.seeds < 1 or args.episodes < 1 or args.epochs < 1:
        raise InvalidArgument("--seeds, --episodes and --epochs must be positive")
    cfg = EvalConfig(_choices(args.tasks, TASKS, "tasks"), _choices(args.methods, tuple(METHODS), "methods"),
                     _choices(args.conditions, tuple(CONDITIONS), "conditions"), args.seeds, args.episodes,
                     args.epochs, args.eta, stop_stalled=not args.full_timeouts)
    if args.through_service:
        return _through_service(cfg, args.out)
    total = len(cfg.tasks) * len(cfg.methods) * cfg.seeds * sum(episodes_of(cfg, c) for c in cfg.conditions)
    start = time.perf_counter()
    with tqdm(total=total, desc="eval", unit="episode", disable=args.quiet) as bar:
        def progress(episode):
            bar.update(1)
            bar.set_postfix(task=episode.task, method=episode.method, condition=episode.condition)

        evaluate(cfg, args.out, progress, jobs=args.jobs)
    print((args.out / "table.md").read_text())
    print(f"{total} episodes in {time.perf_counter() - start:.0f} s; "
          f"written: {args.out / 'results.json'}, {args.out / 'table.md'}, {args.out / 'plots'}/")
    return 0


def _through_service(cfg, out: Path) -> int:
    from tools.eval_service import compare

    start = time.perf_counter()
    report = compare(cfg, out)
    for row in report["episodes"]:
        mark = "same" if row["same"] else "DIFFERENT"
        print(f"{row['task']:8s} {row['method']:7s} seed {row['seed']}  {mark:9s} in-process {row['in_process']}"
              + ("" if row["same"] else f"\n{'':35s}through service {row['through_service']}"))
    print(f"{len(report['episodes'])} deterministic episodes, {report['different']} different, "
          f"{time.perf_counter() - start:.0f} s; written: {out / 'service_comparison.json'}")
    return 0 if report["different"] == 0 else 1

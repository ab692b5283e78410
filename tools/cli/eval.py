"""cascade eval --tasks all --methods ours,bc-seg,bc,snds --conditions deterministic,noisy,perturbed
--seeds 3 --episodes 10 [--demo-seeds 0] --out DIR: the paper's experiments in PyBullet (logic in
tools/evaluate.py)."""

import os
import re
import time
from collections import Counter
from pathlib import Path

from robots.pybullet_panda.config import MAX_SEED
from skills.config import MAX_COUNT, METHODS, config_from_mapping, load_settings
from skills.errors import InvalidArgument
from skills.files import check_writable
from tools.cli.errors import distinct_choices
from tools.cli.progress import Progress
from tools.conditions import CONDITIONS
from tools.evaluate import EvalConfig, episodes_of, evaluate, units_of

TASKS = EvalConfig().tasks
MAX_SEEDS = 10_000          # seeds in one run: a range of billions is a typo
EPISODES = EvalConfig.episodes
CONDITION = "deterministic"  # what --through-service runs


MAX_JOBS = 64
RUN_FILES = ("results.json", "table.md", "service_comparison.json")    # what a run leaves in --out


def _choices(text: str, known, what: str) -> tuple:
    """A comma-separated --tasks, --methods or --conditions, or all of them."""
    chosen = tuple(known) if text == "all" else tuple(t.strip() for t in text.split(",") if t.strip())
    return distinct_choices(chosen, tuple(known), f"--{what} (or all)")


def parse_seeds(text: str, flag: str) -> tuple[int, ...]:
    """'3', '0-4' or a comma list of both ('3,5,10-12') -> the seeds in the order given.
    InvalidArgument naming `flag` for anything else: a reversed range, a negative or non-integer
    seed, a seed given twice (its units would collide)."""
    seeds = []
    for part in text.split(","):
        match = re.fullmatch(r"(\d+)(?:-(\d+))?", part.strip(), re.ASCII)
        if match is None:
            where = "" if part.strip() == text.strip() else f" in {text!r}"
            raise InvalidArgument(f"{flag}: {part.strip()!r}{where} is neither a seed (an integer >= 0) "
                                  "nor a range A-B; write e.g. 0-4 or 3,5,10-12")
        low, high = int(match[1]), int(match[2] or match[1])
        if low > high:
            raise InvalidArgument(f"{flag}: the range {part.strip()!r} runs backwards; write {high}-{low}")
        if high > MAX_SEED or len(seeds) + high - low + 1 > MAX_SEEDS:
            raise InvalidArgument(f"{flag}: {part.strip()!r}: seeds go up to {MAX_SEED:,}, at most {MAX_SEEDS:,} "
                                  "of them in one run")
        seeds += range(low, high + 1)
    twice = sorted(s for s, n in Counter(seeds).items() if n > 1)
    if twice:
        raise InvalidArgument(f"{flag}: seed {', '.join(map(str, twice))} given more than once in {text!r}")
    return tuple(seeds)


def add_arguments(p):
    p.add_argument("--tasks", default="all", help=f"comma-separated: {','.join(TASKS)} (default all)")
    p.add_argument("--methods", default="ours,bc-seg,bc,snds", help="comma-separated methods (default ours,bc-seg,bc,snds)")
    p.add_argument("--conditions", help="comma-separated conditions (default deterministic,noisy,perturbed; "
                                        "also strong-push, far-start)")
    p.add_argument("--seeds", type=int, default=3, help="training seeds per method")
    p.add_argument("--episodes", type=int, help=f"episodes per (training seed, demo seed) and condition "
                                                 f"(default {EPISODES})")
    p.add_argument("--demo-seeds", default="0",
                   help="scenes: each picks the objects' placement and the expert's demo, trained and "
                        "evaluated on its own; e.g. 0-4 or 3,5,10-12 (default 0, the paper's table)")
    p.add_argument("--epochs", type=int, default=10_000, help="training epochs per policy (default 10000)")
    p.add_argument("--eta", type=float, default=0.01, help="AWE waypoint tolerance in m (default 0.01)")
    p.add_argument("--config", type=Path, help="YAML file of training settings (as for `cascade train`); "
                                                "method, epochs, eta and seed come from this command's flags")
    p.add_argument("--out", type=Path, required=True, help="output folder: results.json, table.md, plots")
    p.add_argument("--jobs", type=int, help="units (task, method, demo seed) evaluated in parallel processes "
                                             f"(default: one per CPU; at most {MAX_JOBS})")
    p.add_argument("--force", action="store_true", help="replace an earlier run in --out (default: refuse)")
    p.add_argument("--through-service", action="store_true",
                   help="deterministic condition only: run every unit in-process and again through "
                        "`cascade serve` + `cascade sim --lockstep`, and compare them episode by episode")
    p.add_argument("--full-timeouts", action="store_true",
                   help="run every timed-out subgoal out to its 1000 steps instead of stopping a stalled "
                        "one early (same scores, several times slower for the baselines)")
    p.add_argument("--quiet", action="store_true", help="no progress (bar or lines)")


def _through_service_flags(args) -> None:
    """--through-service runs one deterministic episode per unit, one unit at a time: a flag that
    asks for more would be dropped without a word, so it is refused."""
    given = [flag for flag, value in (("--episodes", args.episodes), ("--jobs", args.jobs),
                                      ("--full-timeouts", args.full_timeouts or None)) if value is not None]
    if args.conditions is not None and args.conditions.strip() != CONDITION:
        given.insert(0, f"--conditions {args.conditions}")
    if given:
        raise InvalidArgument(f"--through-service runs the {CONDITION} condition alone, one episode per unit, "
                              f"every timeout out: drop {', '.join(given)}")


def run(args) -> int:
    if args.through_service:
        _through_service_flags(args)
    episodes = 1 if args.through_service else EPISODES if args.episodes is None else args.episodes
    if not (1 <= args.seeds <= MAX_SEEDS and 1 <= episodes <= MAX_COUNT and 1 <= args.epochs <= MAX_COUNT):
        raise InvalidArgument(f"--seeds (at most {MAX_SEEDS:,}), --episodes and --epochs (at most {MAX_COUNT:,}) "
                              f"must be positive, got {args.seeds}, {episodes}, {args.epochs}")
    conditions = args.conditions or (CONDITION if args.through_service else ",".join(EvalConfig.conditions))
    cfg = EvalConfig(_choices(args.tasks, TASKS, "tasks"), _choices(args.methods, tuple(METHODS), "methods"),
                     _choices(conditions, tuple(CONDITIONS), "conditions"), args.seeds, episodes,
                     args.epochs, args.eta, demo_seeds=parse_seeds(args.demo_seeds, "--demo-seeds"),
                     stop_stalled=not args.full_timeouts, train=load_settings(args.config) if args.config else {})
    for method in cfg.methods:     # the workers' training settings, refused here before any demo is written
        config_from_mapping(dict(cfg.train, method=method, epochs=cfg.epochs, eta=cfg.eta, seed=cfg.seeds - 1))
    if args.jobs is not None and not 1 <= args.jobs <= MAX_JOBS:
        raise InvalidArgument(f"--jobs must be 1 to {MAX_JOBS} (processes), got {args.jobs}")
    check_writable(args.out, folder=True)     # before minutes of training and episodes
    earlier = [name for name in RUN_FILES if (args.out / name).exists()]
    if earlier and not args.force:      # its results, its demos and its store would be mixed with this run's
        raise InvalidArgument(f"--out {args.out} holds an earlier run ({', '.join(earlier)}); choose another "
                              "--out, or pass --force to replace it")
    if args.through_service:
        return _through_service(cfg, args.out)
    total = len(units_of(cfg)) * cfg.seeds * sum(episodes_of(cfg, c) for c in cfg.conditions)
    start = time.perf_counter()
    with Progress(total, "eval", "episode", args.quiet) as bar:
        def progress(episode):
            bar.advance(task=episode.task, method=episode.method, condition=episode.condition)

        evaluate(cfg, args.out, progress, jobs=args.jobs or os.cpu_count() or 1)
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
        print(f"{row['task']:8s} {row['method']:7s} seed {row['seed']} demo seed {row['demo_seed']}  {mark:9s} "
              f"in-process {row['in_process']}"
              + ("" if row["same"] else f"\n{'':47s}through service {row['through_service']}"))
    print(f"{len(report['episodes'])} deterministic episodes, {report['different']} different, "
          f"{time.perf_counter() - start:.0f} s; written: {out / 'service_comparison.json'}")
    return 0 if report["different"] == 0 else 1

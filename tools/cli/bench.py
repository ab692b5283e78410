"""cascade bench [training|inference|...|fidelity|all]: measure and print."""

import json
import sys
from pathlib import Path

from skills.config import MAX_COUNT, load_settings
from skills.errors import InvalidArgument
from tools.bench import BENCHES, BY_NAME_ONLY, OPTIONS, SCENE_BENCHES, machine
from tools.cli.errors import check_seconds, distinct_choices

DEFAULT_SCENES = "0-9"   # fidelity's development set


def add_arguments(p):
    p.add_argument("which", nargs="*", metavar="BENCH",
                   help=f"any of {', '.join(BENCHES)} (default: all but {', '.join(BY_NAME_ONLY)})")
    p.add_argument("--json", action="store_true", help="print the raw numbers as JSON")
    p.add_argument("--demo-seeds", help="fidelity: the scenes (default 0-9, the development set)")
    p.add_argument("--config", type=Path, help="fidelity: YAML file of training settings to measure")
    p.add_argument("--inputs", type=int, help="fuzz: inputs fed in process (default 100,000)")
    p.add_argument("--robots", type=int, help="soak: mock drivers (default 2)")
    p.add_argument("--minutes", type=float, help="soak: how long (default 2)")
    p.add_argument("--trials", type=int, help="franka: goals from held-out starts on franky-sim's FR3 (default 10)")
    p.add_argument("--delay-ms", type=float, help="hops: tc netem delay on the link between the two routers")
    p.add_argument("--queries", type=int, help="query-flood: driver/mode queries sent at once (default 20,000)")


MAX_ROBOTS = 64          # soak: mock drivers, each a process
MAX_DELAY_MS = 10_000.0  # hops: a netem delay beyond 10 s measures nothing but the timeouts


def _options(args, names: list[str]) -> dict:
    """Each named benchmark's options from the flags, every one checked before the first
    benchmark runs (a bad flag must not come to light after minutes of another benchmark); a
    flag for a benchmark that was not named is refused rather than ignored."""
    takes = {k: n for n, keys in OPTIONS.items() for k in keys} | {k: n for n in SCENE_BENCHES
                                                                 for k in ("demo_seeds", "config")}
    unused = [k for k, n in takes.items() if getattr(args, k) is not None and n not in names]
    if unused:
        flag = "--" + unused[0].replace("_", "-")
        raise InvalidArgument(f"{flag} is for `cascade bench {takes[unused[0]]}`, which was not named")
    for flag, value, low, high in (("--inputs", args.inputs, 1, MAX_COUNT), ("--robots", args.robots, 1, MAX_ROBOTS),
                                   ("--trials", args.trials, 1, MAX_COUNT), ("--queries", args.queries, 1, MAX_COUNT)):
        if value is not None and not low <= value <= high:
            raise InvalidArgument(f"{flag} must be from {low} to {high:,}, got {value}")
    if args.minutes is not None:
        check_seconds(args.minutes * 60, "--minutes (in seconds)")
    if args.delay_ms is not None and not 0 <= args.delay_ms <= MAX_DELAY_MS:
        raise InvalidArgument(f"--delay-ms must be from 0 to {MAX_DELAY_MS:g} ms, got {args.delay_ms}")
    chosen = {n: {k: getattr(args, k) for k in OPTIONS.get(n, ()) if getattr(args, k) is not None} for n in names}
    for name in set(names) & set(SCENE_BENCHES):
        from tools.cli.eval import parse_seeds     # imports the evaluation (pybullet): only when needed

        chosen[name] = {"demo_seeds": parse_seeds(args.demo_seeds or DEFAULT_SCENES, "--demo-seeds"),
                        "settings": load_settings(args.config) if args.config else None}
    return chosen


def run(args) -> int:
    everyday = [n for n in BENCHES if n not in BY_NAME_ONLY]      # each takes minutes: by name only
    names = everyday if not args.which or "all" in args.which else args.which
    names = distinct_choices(names, tuple(BENCHES), "benchmark")
    options, results = _options(args, names), {}
    text = sys.stderr if args.json else sys.stdout     # --json: stdout is the JSON alone, for a program
    print(f"machine: {machine()}", file=text, flush=True)
    for name in names:
        results[name] = BENCHES[name](**options[name])
        print(f"\n## {name}", file=text)
        for key, value in results[name].items():
            print(f"{key:>34}: {value}", file=text, flush=True)
    if args.json:
        print(json.dumps({"machine": machine(), **results}, indent=2))
    return 0

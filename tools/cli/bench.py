"""cascade bench [training|inference|...|fidelity|all]: measure and print."""

import json
from pathlib import Path

from skills.config import load_settings
from skills.errors import InvalidArgument
from tools.bench import BENCHES, BY_NAME_ONLY, OPTIONS, SCENE_BENCHES, machine


def add_arguments(p):
    p.add_argument("which", nargs="*", metavar="BENCH",
                   help=f"any of {', '.join(BENCHES)} (default: all but {', '.join(BY_NAME_ONLY)})")
    p.add_argument("--json", action="store_true", help="print the raw numbers as JSON")
    p.add_argument("--demo-seeds", default="0-9", help="fidelity: the scenes (default 0-9, the development set)")
    p.add_argument("--config", type=Path, help="fidelity: YAML file of training settings to measure")
    p.add_argument("--inputs", type=int, help="fuzz: inputs fed in process (default 100,000)")
    p.add_argument("--robots", type=int, help="soak: mock drivers (default 2)")
    p.add_argument("--minutes", type=float, help="soak: how long (default 2)")
    p.add_argument("--trials", type=int, help="franka: goals from held-out starts on franky-sim's FR3 (default 10)")
    p.add_argument("--delay-ms", type=float, help="hops: tc netem delay on the link between the two routers")


def run(args) -> int:
    everyday = [n for n in BENCHES if n not in BY_NAME_ONLY]      # each takes minutes: by name only
    names = everyday if not args.which or "all" in args.which else args.which
    unknown = [n for n in names if n not in BENCHES]
    if unknown:
        raise InvalidArgument(f"unknown benchmark {unknown[0]!r}; choose from {', '.join(BENCHES)}")
    results = {}
    print(f"machine: {machine()}")
    for name in names:
        if name in SCENE_BENCHES:
            from tools.cli.eval import parse_seeds

            settings = load_settings(args.config) if args.config else None
            results[name] = BENCHES[name](parse_seeds(args.demo_seeds, "--demo-seeds"), settings)
        else:
            chosen = {k: getattr(args, k) for k in OPTIONS.get(name, ()) if getattr(args, k) is not None}
            results[name] = BENCHES[name](**chosen)
        print(f"\n## {name}")
        for key, value in results[name].items():
            print(f"{key:>34}: {value}")
    if args.json:
        print(json.dumps(results, indent=2))
    return 0

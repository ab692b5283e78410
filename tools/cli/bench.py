"""cascade bench [training|inference|...|fidelity|all]: measure and print."""

import json
from pathlib import Path

from skills.config import load_settings
from skills.errors import InvalidArgument
from tools.bench import BENCHES, SCENE_BENCHES, machine


def add_arguments(p):
    p.add_argument("which", nargs="*", metavar="BENCH",
                   help=f"any of {', '.join(BENCHES)} (default: all but {', '.join(SCENE_BENCHES)})")
    p.add_argument("--json", action="store_true", help="print the raw numbers as JSON")
    p.add_argument("--demo-seeds", default="0-9", help="fidelity: the scenes (default 0-9, the development set)")
    p.add_argument("--config", type=Path, help="fidelity: YAML file of training settings to measure")


def run(args) -> int:
    everyday = [n for n in BENCHES if n not in SCENE_BENCHES]      # a scene bench takes ~10 min: by name only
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
            results[name] = BENCHES[name]()
        print(f"\n## {name}")
        for key, value in results[name].items():
            print(f"{key:>34}: {value}")
    if args.json:
        print(json.dumps(results, indent=2))
    return 0

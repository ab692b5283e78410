"""cascade bench [training|inference|waypoints|all]: measure and print."""

import json

from skills.errors import InvalidArgument
from tools.bench import BENCHES, machine


def add_arguments(p):
    p.add_argument("which", nargs="*", metavar="BENCH", help=f"any of {', '.join(BENCHES)} (default: all)")
    p.add_argument("--json", action="store_true", help="print the raw numbers as JSON")


def run(args) -> int:
    names = list(BENCHES) if not args.which or "all" in args.which else args.which
    unknown = [n for n in names if n not in BENCHES]
    if unknown:
        raise InvalidArgument(f"unknown benchmark {unknown[0]!r}; choose from {', '.join(BENCHES)}")
    results = {}
    print(f"machine: {machine()}")
    for name in names:
        results[name] = BENCHES[name]()
        print(f"\n## {name}")
        for key, value in results[name].items():
            print(f"{key:>34}: {value}")
    if args.json:
        print(json.dumps(results, indent=2))
    return 0

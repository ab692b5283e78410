"""cascade skills list|show NAME|verify NAME --store DIR."""

import json
from pathlib import Path

import numpy as np

from skills import Cascade
from skills.certificate import passed
from skills.store import list_skills
from tools.cli.train import print_fidelity_warnings, render_summary

RECHECK_POINTS = 2000


def add_arguments(p):
    p.add_argument("action", choices=("list", "show", "verify"))
    p.add_argument("name", nargs="?", help="skill name (show, verify); NAME/VERSION picks a version")
    p.add_argument("--store", type=Path, required=True)
    p.add_argument("--json", action="store_true", help="show: print the whole manifest")


def run(args) -> int:
    if args.action == "list":
        return _list(args.store)
    if not args.name:
        print(f"error: `cascade skills {args.action}` needs a skill NAME")
        return 2
    cascade = Cascade.load(args.store / args.name)
    if args.action == "show":
        if args.json:
            print(json.dumps(cascade.manifest, indent=2))
        else:
            print(_header(cascade) + render_summary(cascade.manifest))
            print_fidelity_warnings(cascade.manifest)
        return 0
    return _verify(cascade)


def _list(store: Path) -> int:
    skills = list_skills(store)
    if not skills:
        print(f"no skills in {store}")
        return 0
    print(f"{'name':<24} {'versions':<12} {'method':<7} {'segments':>8}  created")
    for name, versions in skills.items():
        m = json.loads((store / name / str(versions[-1]) / "manifest.json").read_text())
        print(f"{name:<24} {','.join(map(str, versions)):<12} {m.get('method', '?'):<7} "
              f"{len(m.get('segments', [])):>8}  {m.get('created', '?')}")
    return 0


def _header(c: Cascade) -> str:
    return f"{c.name} v{c.version} ({c.path})\n"


def _verify(cascade: Cascade) -> int:
    """Hashes and schema were verified by load; here: the stored certificates pass and the
    weights still satisfy the decrease condition on fresh samples."""
    defects = []
    stable = cascade.manifest["structure"]["stable"]
    for k, (policy, meta) in enumerate(zip(cascade.policies, cascade.manifest["policies"])):
        if not passed(meta["certificate"], stable):
            defects.append(f"policy {k}: stored certificate does not pass")
        if stable:
            lo, hi = np.array(meta["certificate"]["box_low"]), np.array(meta["certificate"]["box_high"])
            X = np.random.default_rng(k).uniform(lo, hi, size=(RECHECK_POINTS, policy.dim))
            V, dV = policy.decrease(X)
            worst = float(np.max(dV + policy.structure.alpha * V))
            if worst > meta["certificate"]["tolerance"]:
                defects.append(f"policy {k}: dV/dt + alpha V reaches {worst:.3e} on fresh samples")
    for d in defects:
        print(f"DEFECT {d}")
    print(f"{cascade.path}: {'FAILED' if defects else 'ok'} (hashes, schema, {len(cascade.policies)} certificates)")
    return 1 if defects else 0

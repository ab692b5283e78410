"""cascade skills list|show|verify|sign NAME --store DIR; cascade skills keygen --out KEY."""

import json
import sys
from pathlib import Path

import numpy as np

from skills import Cascade
from skills.artifact import MANIFEST, read_manifest
from skills.certificate import passed
from skills.errors import ArtifactCorrupt, InvalidArgument, NotFound
from skills.signature import check, encode, generate, key_id, load_private_key, public_path, sign, trusted_keys
from skills.store import check_store, clean, numbered, resolve_version, skill_dirs
from tools.cli.train import print_fidelity_warnings, render_summary

RECHECK_POINTS = 2000


def add_arguments(p):
    p.add_argument("action", choices=("list", "show", "verify", "sign", "keygen"),
                   help="list: skills and versions; show: one version's summary; verify: re-check it; "
                        "sign: sign it with --key; keygen: make a signing key")
    p.add_argument("name", nargs="?", help="skill name (show, verify, sign); NAME/VERSION picks a version")
    p.add_argument("--store", type=Path, help="skill store directory (all but keygen)")
    p.add_argument("--json", action="store_true", help="show: print the whole manifest")
    p.add_argument("--key", type=Path, help="sign: the private key file (from keygen)")
    p.add_argument("--out", type=Path, metavar="KEY", help="keygen: write the private key here, the public key to KEY.pub")
    p.add_argument("--trusted-key", action="append", default=[], metavar="KEY",
                   help="verify: require a signature by this public key (base64, or a KEY.pub file); repeatable")


def run(args) -> int:
    if args.action == "keygen":
        return _keygen(args.out)
    if args.store is None:
        raise InvalidArgument(f"`cascade skills {args.action}` needs --store DIR")
    if args.action == "list":
        return _list(args.store)
    if not args.name:
        raise InvalidArgument(f"`cascade skills {args.action}` needs a skill NAME")
    if args.action == "sign":
        return _sign(args.store / args.name, args.key)
    trusted = trusted_keys(args.trusted_key) if args.trusted_key else None
    cascade = Cascade.load(args.store / args.name)
    try:
        return _show(cascade, args.json) if args.action == "show" else _verify(cascade, trusted)
    except (KeyError, TypeError, IndexError, ValueError) as e:   # a consistent manifest from an older or foreign writer
        raise ArtifactCorrupt(f"{cascade.path / MANIFEST}: {e!r} is missing or malformed") from None


def _show(cascade: Cascade, whole: bool) -> int:
    if whole:
        print(json.dumps(cascade.manifest, indent=2))
    else:
        print(_header(cascade) + render_summary(cascade.manifest))
        print_fidelity_warnings(cascade.manifest)
    return 0


def _list(store: Path) -> int:
    """Every skill and version; a version whose manifest cannot be read is marked `*` and
    explained below the table, and the exit status is then 4 (ArtifactCorrupt)."""
    for path in clean(check_store(store)):
        print(f"removed {path}: left by a writer that is gone", file=sys.stderr)
    skills = [(d.name, numbered(d)) for d in skill_dirs(store)]
    skills = [(name, found) for name, found in skills if found]
    if not skills:
        if not Path(store).exists():      # a mistyped --store would otherwise read as an empty one
            raise NotFound(f"no store at {store}: `cascade train ... --store {store}` makes one")
        print(f"no skills in {store}")
        return 0
    print(f"{'name':<24} {'versions':<12} {'method':<7} {'segments':>8}  created")
    broken = []
    for name, found in skills:
        readable = {}
        for v in found:
            try:
                readable[v] = read_manifest(store / name / str(v))
            except ArtifactCorrupt as e:
                broken.append((f"{name}/{v}", e))
        m = readable[max(readable)] if readable else {}
        shown = ",".join(str(v) if v in readable else f"{v}*" for v in found)
        print(f"{name:<24} {shown:<12} {m.get('method', '?'):<7} "
              f"{len(m['segments']) if m else '?':>8}  {m.get('created', '?')}")
    for who, e in broken:
        print(f"* {who}: {e}")
    if broken:
        raise ArtifactCorrupt(f"{len(broken)} stored version(s) cannot be read: "
                              f"{', '.join(who for who, _ in broken)} (marked * above)")
    return 0


def _keygen(out: Path | None) -> int:
    if out is None:
        raise InvalidArgument("`cascade skills keygen` needs --out KEY (the private key file to write)")
    public = generate(out)
    print(f"private key: {out} (keep it secret; mode 0600)")
    print(f"public key:  {public_path(out)}")
    print(f"key id:      {key_id(public)}")
    print(encode(public))
    return 0


def _sign(path: Path, key: Path | None) -> int:
    """Signs only a version that verifies, so a signature never vouches for a damaged one."""
    if key is None:
        raise InvalidArgument("`cascade skills sign` needs --key KEY (a private key from `cascade skills keygen`)")
    private = load_private_key(key)
    cascade = Cascade.load(resolve_version(path))
    sign(cascade.path, cascade.manifest, private)
    print(f"{cascade.path}: signed, {check(cascade.path, cascade.manifest).describe()}")
    return 0


def _header(c: Cascade) -> str:
    return f"{c.name} v{c.version} ({c.path})\n"


def _verify(cascade: Cascade, trusted: dict | None) -> int:
    """Hashes and schema were verified by load; here: the signature when there is one (or
    `trusted` asks for one), the stored certificates pass and the weights still satisfy the
    decrease condition on fresh samples."""
    signer = check(cascade.path, cascade.manifest, trusted)
    print(f"signature: {signer.describe() if signer else 'none'}")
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
            if not worst <= meta["certificate"]["tolerance"]:      # NaN is a defect too
                defects.append(f"policy {k}: dV/dt + alpha V reaches {worst:.3e} on fresh samples")
    for d in defects:
        print(f"DEFECT {d}")
    checked = "hashes, schema, signature" if signer else "hashes, schema"
    print(f"{cascade.path}: {'FAILED' if defects else 'ok'} ({checked}, {len(cascade.policies)} certificates)")
    return 1 if defects else 0

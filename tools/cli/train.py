"""cascade train DEMO --name NAME --store DIR [...]: learn, certify and store a cascade."""

import sys
from pathlib import Path

from tqdm import tqdm

from skills import learn
from skills.certificate import passed
from skills.config import METHODS, TrainConfig, config_from_mapping, load_config
from skills.demo_io import read_demo
from skills.errors import FidelityError
from skills.fidelity import Fidelity
from skills.signature import key_id, load_private_key

FLAGS = ("method", "eta", "epochs", "gamma", "seed", "fidelity_tolerance")


def add_arguments(p):
    p.add_argument("demo", type=Path, help="demonstration file (.hdf5 robomimic/LIBERO layout, .npz, or an .mcap "
                   "recording from `cascade record --from-robot`)")
    p.add_argument("--name", required=True, help="skill name in the store")
    p.add_argument("--store", type=Path, required=True, help="skill store directory")
    p.add_argument("--demo", dest="demo_index", type=int, default=0, help="demo index in the file (default 0)")
    p.add_argument("--config", type=Path, help="YAML file of training settings; flags override it")
    p.add_argument("--method", choices=sorted(METHODS))
    p.add_argument("--eta", type=float, help="AWE tolerance in metres (default 0.01)")
    p.add_argument("--epochs", type=int, help="training epochs (default 10000)")
    p.add_argument("--gamma", type=float, help="hybrid loss weight of the velocity term (default 0.5)")
    p.add_argument("--seed", type=int)
    p.add_argument("--fidelity-tolerance", type=float, metavar="M",
                   help="metres a segment's rollout may stray from the demo before it is flagged (default 0.02)")
    p.add_argument("--strict", action="store_true",
                   help="store nothing, and exit 8, if a segment is beyond the fidelity tolerance")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--sign", type=Path, metavar="KEY",
                   help="sign the stored version with this private key (from `cascade skills keygen`)")


def effective_config(args) -> TrainConfig:
    base = load_config(args.config) if args.config else TrainConfig()
    flags = {k: getattr(args, k) for k in FLAGS if getattr(args, k) is not None}
    return config_from_mapping(flags, base, where="command line")


def run(args) -> int:
    cfg = effective_config(args)
    signing_key = load_private_key(args.sign) if args.sign else None   # a bad key fails before training
    demo = read_demo(args.demo, args.demo_index)
    with tqdm(total=cfg.epochs, desc=f"train {cfg.method}", unit="epoch", disable=args.quiet) as bar:
        def progress(epoch, losses):
            bar.update(epoch - bar.n)
            bar.set_postfix(loss=f"{losses.max():.4f}")

        trained = learn.train(demo, cfg, progress)
    if args.strict:
        _refuse_unfaithful(learn.manifest_of(trained, args.name, None, args.demo, args.demo_index))
    cascade = learn.save(trained, args.store, args.name, args.demo, args.demo_index, signing_key)
    print(render_summary(cascade.manifest))
    print_fidelity_warnings(cascade.manifest)
    if signing_key is not None:
        print(f"signed: ed25519 key {key_id(signing_key.public_key())}")
    print(f"artifact: {cascade.path}")
    return 0


def _refuse_unfaithful(preview: dict) -> None:
    """--strict: judged on the manifest that would be stored, before the store is touched."""
    flagged = [who for who, _, _ in _unfaithful(preview)]
    if flagged:
        print(render_summary(preview))
        print_fidelity_warnings(preview)
        raise FidelityError(f"{', '.join(flagged)}: beyond the fidelity tolerance or short of the subgoal "
                            "(the WARNING lines say where); --strict: nothing was stored")


def render_summary(m: dict) -> str:
    """The per-segment table printed after training and by `cascade skills show`."""
    stable = m["structure"]["stable"]
    shown = [_fidelity_cell(p.get("fidelity")) for p in m["policies"]]
    width = max(len("fidelity"), *map(len, shown))
    lines = [m["demo"]["segmentation"],
             f"method {m['method']}, {m['config']['epochs']} epochs in {m['training']['seconds']:.1f} s",
             f"{'seg':>3} {'frames':>6} {'wayp':>4} {'grip':>5} {'policy':>6} {'loss':>9} "
             f"{'dV/dt+aV max':>13} {'min V':>9} {'conv':>5}  {'fidelity':<{width}}  certificate"]
    for k, s in enumerate(m["segments"]):
        p = m["policies"][s["policy"]]
        c = p["certificate"]
        grip = {1.0: "close", -1.0: "open"}.get(s["gripper"], "-")
        decrease = f"{c['max_decrease_violation']:13.2e}" if stable else f"{'n/a':>13}"
        minv = f"{c['min_lyapunov_away']:9.2e}" if stable else f"{'n/a':>9}"
        verdict = ("ok" if passed(c, stable) else "FAILED") if stable else "none (not a stable method)"
        lines.append(f"{k:>3} {s['frames']:>6} {s['waypoints']:>4} {grip:>5} {s['policy']:>6} "
                     f"{p['final_loss']:9.4f} {decrease} {minv} {c['converged_fraction']:5.2f}  "
                     f"{shown[s['policy']]:<{width}}  {verdict}")
    return "\n".join(lines)


def _fidelity_cell(record: dict | None) -> str:
    """e.g. "dev 1.3 cm @ 62% (0.43, -0.12, 0.20)"; "n/a" for a manifest from before fidelity."""
    if record is None:
        return "n/a"
    f = Fidelity.from_dict(record)
    cell = f"dev {100 * f.max_deviation_m:.1f} cm @ {100 * f.at_fraction:.0f}% ({_point(f.at)})"
    return cell if f.reached else f"{cell}, stops {100 * f.final_distance_m:.1f} cm short"


def _unfaithful(m: dict):
    """(who, fidelity, tolerance) of each policy beyond its stored tolerance or short of its
    subgoal; a manifest from before fidelity has none."""
    for k, p in enumerate(m["policies"]):
        record = p.get("fidelity")
        if record is None:
            continue
        f = Fidelity.from_dict(record)
        if f.within(record["tolerance_m"]):
            continue
        driven = [i for i, s in enumerate(m["segments"]) if s["policy"] == k]
        who = f"segment {driven[0]}" if len(driven) == 1 else f"policy {k} (the whole demo)"
        yield who, f, record["tolerance_m"]


def fidelity_warnings(m: dict) -> list[str]:
    """The WARNING lines of `_unfaithful`: what strays, by how much and where."""
    lines = []
    for who, f, tolerance in _unfaithful(m):
        if f.max_deviation_m > tolerance:
            lines.append(f"WARNING {who}: its rollout strays {100 * f.max_deviation_m:.1f} cm from the demo "
                         f"(tolerance {100 * tolerance:g} cm) at {100 * f.at_fraction:.0f}% of its duration, "
                         f"t = {f.at_time_s:.2f} s, near ({_point(f.at)})")
        if not f.reached:
            lines.append(f"WARNING {who}: its rollout does not reach its subgoal (stops "
                         f"{100 * f.final_distance_m:.1f} cm from it)")
    return lines


def print_fidelity_warnings(m: dict) -> None:
    for line in fidelity_warnings(m):
        print(line, file=sys.stderr)


def _point(x) -> str:
    return ", ".join(f"{c:.2f}" for c in x)

"""cascade train DEMO --name NAME --store DIR [...]: learn, certify and store a cascade.

DEMO is a demonstration file (.hdf5 robomimic / robosuite / LIBERO layout, .npz, .mcap) or a
lerobot v2.x dataset directory (skills/demo_io.py says what is read from each). `--print-config`
prints the effective training settings (the YAML, then the flags on top) and exits.
"""

import sys
from dataclasses import asdict, fields
from pathlib import Path

import numpy as np
import yaml

from skills import learn
from skills.certificate import passed
from skills.config import METHODS, TrainConfig, config_from_mapping, load_config
from skills.demo_io import GRIPPER_SIGNS, read_demo_with_origin
from skills.demo_lerobot import FieldMap, is_lerobot_dataset, load_field_map
from skills.errors import FidelityError, InvalidArgument
from skills.fidelity import Fidelity
from skills.files import check_writable
from skills.signature import key_id, load_private_key
from skills.store import check_name, check_store
from skills.train import TrainingDiverged
from tools.cli.progress import Progress

FLAGS = ("method", "eta", "epochs", "gamma", "seed", "fidelity_tolerance", "fidelity_splits")
FIELDS = tuple(f.name for f in fields(FieldMap))


def add_arguments(p):
    p.add_argument("demo", type=Path, nargs="?",
                   help="demonstration file (.hdf5 robomimic/robosuite/LIBERO layout, .npz, an .mcap recording "
                   "from `cascade record --from-robot`) or a lerobot v2.x dataset directory")
    p.add_argument("--name", help="skill name in the store (required)")
    p.add_argument("--store", type=Path, help="skill store directory (required)")
    p.add_argument("--demo", dest="demo_index", metavar="I|NAME",
                   help="the demo in the file: an index (default 0; counts the file's demos in order, or the "
                   "filter key's) or a name, e.g. demo_1")
    p.add_argument("--filter-key", metavar="KEY",
                   help="robomimic HDF5: pick among the demos listed in mask/KEY (e.g. train, valid)")
    p.add_argument("--episode", type=int, metavar="N", help="lerobot dataset: the episode index (default 0)")
    p.add_argument("--fields", type=Path, metavar="FILE.yaml",
                   help="lerobot dataset: which columns are position, orientation, fingers, action (YAML; "
                   "default: the robomimic-on-the-Hub layout, observation.state = eef_pos + eef_quat + gripper_qpos)")
    p.add_argument("--field", action="append", default=[], metavar="NAME=SPEC",
                   help=f"lerobot dataset: one field of the map, over --fields ({', '.join(FIELDS)}), "
                   "e.g. orientation=observation.state[3:6] orientation_format=axis_angle fingers=none")
    p.add_argument("--gripper-sign", choices=GRIPPER_SIGNS, default="check",
                   help="check (default): refuse a demo whose action gripper column disagrees with the finger "
                   "opening; invert: flip the action's sign (still checked); trust: take it unchecked")
    p.add_argument("--config", type=Path, help="YAML file of training settings; flags override it")
    p.add_argument("--print-config", action="store_true",
                   help="print the effective training settings (YAML + flags) and exit")
    p.add_argument("--method", choices=sorted(METHODS), help="what to train (default ours: the stable cascade)")
    p.add_argument("--eta", type=float, help="AWE tolerance in metres (default 0.01)")
    p.add_argument("--epochs", type=int, help="training epochs (default 10000)")
    p.add_argument("--gamma", type=float, help="hybrid loss weight of the velocity term (default 0.5)")
    p.add_argument("--seed", type=int, help="training seed (default 0)")
    p.add_argument("--fidelity-tolerance", type=float, metavar="M",
                   help="metres a segment's rollout may stray from the demo before it is flagged (default 0.02)")
    p.add_argument("--fidelity-splits", type=int, metavar="N",
                   help="split a segment beyond the tolerance where it strayed most and train again, at "
                        "most N times (default 2; 0: never)")
    p.add_argument("--strict", action="store_true",
                   help="store nothing, and exit 8, if a segment is beyond the fidelity tolerance")
    p.add_argument("--quiet", action="store_true", help="no progress (bar or lines)")
    p.add_argument("--sign", type=Path, metavar="KEY",
                   help="sign the stored version with this private key (from `cascade skills keygen`)")


def effective_config(args) -> TrainConfig:
    base = load_config(args.config) if args.config else TrainConfig()
    flags = {k: getattr(args, k) for k in FLAGS if getattr(args, k) is not None}
    return config_from_mapping(flags, base, where="command line")


def read_chosen_demo(args):
    """(Demo, DemoOrigin, how it was read: the manifest's demo.reading) of the demo the arguments pick."""
    if is_lerobot_dataset(args.demo):
        if args.demo_index is not None and args.episode is not None and str(args.episode) != str(args.demo_index):
            raise InvalidArgument(f"--demo {args.demo_index} and --episode {args.episode} disagree; give one")
        index = args.episode if args.episode is not None else (0 if args.demo_index is None else args.demo_index)
        overrides = dict(_field_flag(f) for f in args.field)
        mapping = load_field_map(args.fields, overrides)
    else:
        if args.episode is not None or args.fields is not None or args.field:
            raise InvalidArgument(f"{args.demo}: --episode, --fields and --field are for lerobot dataset "
                                  "directories (with meta/info.json); use --demo I or --demo NAME")
        index, mapping = 0 if args.demo_index is None else args.demo_index, None
    demo, origin = read_demo_with_origin(args.demo, index, filter_key=args.filter_key,
                                         gripper_sign=args.gripper_sign, fields=mapping)
    reading = {"gripper_sign": args.gripper_sign, "filter_key": args.filter_key,
               "fields": None if mapping is None else asdict(mapping)}
    return demo, origin, reading


def _field_flag(text: str) -> tuple[str, str]:
    name, eq, spec = text.partition("=")
    if not eq or name.strip() not in FIELDS:
        raise InvalidArgument(f"--field {text!r}: expected NAME=SPEC with NAME one of {', '.join(FIELDS)}")
    return name.strip(), spec


def run(args) -> int:
    cfg = effective_config(args)
    if args.print_config:
        sys.stdout.write(yaml.safe_dump(cfg.to_dict(), sort_keys=False))
        return 0
    missing = [flag for flag, value in (("DEMO", args.demo), ("--name", args.name), ("--store", args.store))
               if value is None]
    if missing:
        raise InvalidArgument(f"cascade train: {', '.join(missing)} required (see cascade train --help)")
    check_name(args.name)                # a name or store that cannot be published fails before training
    check_store(args.store)
    check_writable(args.store, "--store", folder=True)   # not minutes of training lost to a read-only store
    signing_key = load_private_key(args.sign) if args.sign else None
    demo, origin, reading = read_chosen_demo(args)
    print(f"demo: {demo.source}, {demo.frames} frames at {1 / demo.dt:g} Hz")
    with Progress(cfg.epochs, f"train {cfg.method}", "epoch", args.quiet) as bar:
        def progress(epoch, losses):    # epochs count again when a segment is split where its flow strayed
            bar.update_to(epoch, loss=f"{losses.max():.4f}")

        trained = learn.train(demo, cfg, progress)
    preview = learn.manifest_of(trained, args.name, None, origin.file, origin.index, reading)
    _refuse_uncertified(preview)
    if args.strict:
        _refuse_unfaithful(preview)
    cascade = learn.save(trained, args.store, args.name, origin.file, origin.index, signing_key, reading)
    print(render_summary(cascade.manifest))
    print_fidelity_warnings(cascade.manifest)
    for line in segment_warnings(trained):
        print(line, file=sys.stderr)
    if signing_key is not None:
        print(f"signed: ed25519 key {key_id(signing_key.public_key())}")
    print(f"artifact: {cascade.path}")
    return 0


def _refuse_uncertified(preview: dict) -> None:
    """A stable method's policy whose certificate fails carries no guarantee: not published
    (`skills verify` would call it a defect, and the service would run it all the same)."""
    stable = preview["structure"]["stable"]
    failed = [(k, p["certificate"]) for k, p in enumerate(preview["policies"]) if not passed(p["certificate"], stable)]
    if failed:
        k, c = failed[0]
        raise TrainingDiverged(f"the stability certificate of {len(failed)} of {len(preview['policies'])} policies "
                               f"does not pass (policy {k}: converged fraction {c['converged_fraction']:.2f}, "
                               f"dV/dt + alpha V at most {c['max_decrease_violation']:.3g}, min V away "
                               f"{c['min_lyapunov_away']:.3g}); nothing stored. A demo far from metres in scale "
                               "or extreme settings (alpha) do this")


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
             (f"{'seg':>3} {'frames':>6} {'wayp':>4} {'grip':>5} {'policy':>6} {'loss':>9} "
              f"{'dV/dt+aV max':>13} {'min V':>9} {'conv':>5}  {'fidelity':<{width}}  certificate")]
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


def segment_warnings(trained) -> list[str]:
    """A demo without a gripper event (a reach, no grasp); a segment that starts within the switch
    radius of its subgoal, which the controller switches past at once, when its demo travels
    farther than min_length there (a switch_radius as large as the demo skips every segment)."""
    cfg, positions, lines = trained.config, trained.demo.positions, []
    if all(s.gripper == 0.0 for s in trained.segments):
        lines.append("WARNING the demo has no gripper event (the hand never opens or closes in it): the skill "
                     "is a reach to its last frame, with no grasp; if the hand did move, check how the demo "
                     "records it (--field, --gripper-sign)")
    for k, s in enumerate(trained.segments):
        part = positions[s.start:s.end + 1]
        start_away = float(np.linalg.norm(part[0] - s.subgoal))
        travel = float(np.max(np.linalg.norm(part - part[0], axis=1)))
        if start_away <= cfg.switch_radius and travel > cfg.min_length:
            lines.append(f"WARNING segment {k}: it starts {100 * start_away:.1f} cm from its subgoal, within the "
                         f"switch radius ({100 * cfg.switch_radius:g} cm), so the controller switches past it at "
                         f"once; its demo travels {100 * travel:.1f} cm there (a smaller switch_radius keeps it)")
    return lines


def print_fidelity_warnings(m: dict) -> None:
    for line in fidelity_warnings(m):
        print(line, file=sys.stderr)


def _point(x) -> str:
    return ", ".join(f"{c:.2f}" for c in x)

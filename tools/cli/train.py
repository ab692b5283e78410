"""cascade train DEMO --name NAME --store DIR [...]: learn, certify and store a cascade."""

from pathlib import Path

from tqdm import tqdm

from skills import learn
from skills.certificate import passed
from skills.config import METHODS, TrainConfig, config_from_mapping, load_config
from skills.demo_io import read_demo

FLAGS = ("method", "eta", "epochs", "gamma", "seed")


def add_arguments(p):
    p.add_argument("demo", type=Path, help="demonstration file (.hdf5 robomimic/LIBERO layout, or .npz)")
    p.add_argument("--name", required=True, help="skill name in the store")
    p.add_argument("--store", type=Path, required=True, help="skill store directory")
    p.add_argument("--demo", dest="demo_index", type=int, default=0, help="demo index in the file (default 0)")
    p.add_argument("--config", type=Path, help="YAML file of training settings; flags override it")
    p.add_argument("--method", choices=sorted(METHODS))
    p.add_argument("--eta", type=float, help="AWE tolerance in metres (default 0.01)")
    p.add_argument("--epochs", type=int, help="training epochs (default 10000)")
    p.add_argument("--gamma", type=float, help="hybrid loss weight of the velocity term (default 0.5)")
    p.add_argument("--seed", type=int)
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def effective_config(args) -> TrainConfig:
    base = load_config(args.config) if args.config else TrainConfig()
    flags = {k: getattr(args, k) for k in FLAGS if getattr(args, k) is not None}
    return config_from_mapping(flags, base, where="command line")


def run(args) -> int:
    cfg = effective_config(args)
    demo = read_demo(args.demo, args.demo_index)
    with tqdm(total=cfg.epochs, desc=f"train {cfg.method}", unit="epoch", disable=args.quiet) as bar:
        def progress(epoch, losses):
            bar.update(epoch - bar.n)
            bar.set_postfix(loss=f"{losses.max():.4f}")

        trained = learn.train(demo, cfg, progress)
    cascade = learn.save(trained, args.store, args.name, args.demo, args.demo_index)
    print(render_summary(cascade.manifest))
    print(f"artifact: {cascade.path}")
    return 0


def render_summary(m: dict) -> str:
    """The per-segment table printed after training and by `cascade skills show`."""
    stable = m["structure"]["stable"]
    lines = [m["demo"]["segmentation"],
             f"method {m['method']}, {m['config']['epochs']} epochs in {m['training']['seconds']:.1f} s",
             f"{'seg':>3} {'frames':>6} {'wayp':>4} {'grip':>5} {'policy':>6} {'loss':>9} "
             f"{'dV/dt+aV max':>13} {'min V':>9} {'conv':>5}  certificate"]
    for k, s in enumerate(m["segments"]):
        p = m["policies"][s["policy"]]
        c = p["certificate"]
        grip = {1.0: "close", -1.0: "open"}.get(s["gripper"], "-")
        decrease = f"{c['max_decrease_violation']:13.2e}" if stable else f"{'n/a':>13}"
        minv = f"{c['min_lyapunov_away']:9.2e}" if stable else f"{'n/a':>9}"
        verdict = ("ok" if passed(c, stable) else "FAILED") if stable else "none (not a stable method)"
        lines.append(f"{k:>3} {s['frames']:>6} {s['waypoints']:>4} {grip:>5} {s['policy']:>6} "
                     f"{p['final_loss']:9.4f} {decrease} {minv} {c['converged_fraction']:5.2f}  {verdict}")
    return "\n".join(lines)

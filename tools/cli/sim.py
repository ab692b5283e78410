"""cascade sim --robot panda0 --task ketchup [--gui] [--realtime | --lockstep] [--noise 0.01]
[--perturb] [--seed S] [--rate HZ] [--inactive]: the PyBullet Panda as a driver process."""

from robots.pybullet_panda.config import PandaDriverConfig, SimConfig
from robots.pybullet_panda.disturbance import DisturbanceConfig
from robots.pybullet_panda.tasks import TASKS
from tools.cli.node_runner import add_node_arguments, serve


def add_arguments(p):
    p.add_argument("--task", default="ketchup", choices=list(TASKS), help="the scene (default ketchup)")
    p.add_argument("--gui", action="store_true", help="open the PyBullet window")
    p.add_argument("--noise", type=float, default=0.0, metavar="SIGMA",
                   help="Gaussian noise on the measured end-effector position, m per axis (default 0)")
    p.add_argument("--perturb", action="store_true",
                   help="shove the arm ~10 cm for 0.5 s at random times while it is commanded to move")
    p.add_argument("--shoves", type=int, default=2, help="with --perturb: at most this many per activation")
    p.add_argument("--seed", type=int, default=0, help="object placement, noise and shoves (default 0)")
    add_node_arguments(p, default_rate=SimConfig().control_rate)


def build(args):
    from robots.pybullet_panda.driver import PandaSimDriver   # imports pybullet: only when serving

    return PandaSimDriver(PandaDriverConfig(
        task=args.task, seed=args.seed, stepping=args.stepping,
        sim=SimConfig(control_rate=args.rate, gui=args.gui, seed=args.seed),
        disturbance=DisturbanceConfig(noise=args.noise, perturb=args.perturb, shoves=args.shoves)))


def run(args) -> int:
    return serve(lambda: build(args), args)

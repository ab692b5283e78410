"""cascade sim --robot panda0 --task ketchup [--gui] [--realtime | --lockstep] [--noise 0.01]
[--perturb] [--seed S] [--rate HZ] [--inactive] [--config sim.yaml] [--print-config]:
the PyBullet Panda as a driver process.

The scene and the conditions can come from one YAML file (keys: task, seed, stepping, rate,
gui, noise, perturb, shoves, first_after, next_after); flags override it, errors name the key,
`--print-config` prints the effective settings and exits.
"""

import sys

import msgspec
import yaml

from robots.driver import DriverConfigError
from robots.pybullet_panda.config import PandaDriverConfig, SimConfig
from robots.pybullet_panda.disturbance import DisturbanceConfig
from robots.pybullet_panda.tasks import TASKS
from skills.config import merge, read_mapping, struct_settings
from skills.errors import ConfigError
from tools.cli.node_runner import add_node_arguments, check_node_arguments, serve


_DRIVER, _SIM, _WORLD = PandaDriverConfig(), SimConfig(), DisturbanceConfig()     # the defaults below


class SimSettings(msgspec.Struct, forbid_unknown_fields=True):
    """The sim's settings as its YAML file and flags give them, flat; `driver_config` nests them."""

    task: str = _DRIVER.task
    seed: int = _DRIVER.seed
    stepping: str = _DRIVER.stepping
    rate: float = _SIM.control_rate
    gui: bool = _SIM.gui
    noise: float = _WORLD.noise
    perturb: bool = _WORLD.perturb
    shoves: int = _WORLD.shoves
    first_after: tuple[float, float] = _WORLD.first_after
    next_after: tuple[float, float] = _WORLD.next_after

    def driver_config(self) -> PandaDriverConfig:
        return PandaDriverConfig(
            task=self.task, seed=self.seed, stepping=self.stepping,
            sim=SimConfig(control_rate=self.rate, gui=self.gui, seed=self.seed),
            disturbance=DisturbanceConfig(noise=self.noise, perturb=self.perturb, shoves=self.shoves,
                                          first_after=self.first_after, next_after=self.next_after))


FLAGS = ("task", "seed", "stepping", "rate", "gui", "noise", "perturb", "shoves")


def add_arguments(p):
    p.add_argument("--task", choices=list(TASKS), help="the scene (default ketchup)")
    p.add_argument("--gui", action="store_true", default=None, help="open the PyBullet window")
    p.add_argument("--noise", type=float, metavar="SIGMA",
                   help="Gaussian noise on the measured end-effector position, m per axis (default 0)")
    p.add_argument("--perturb", action="store_true", default=None,
                   help="shove the arm ~10 cm for 0.5 s at random times while it is commanded to move")
    p.add_argument("--shoves", type=int, help="with --perturb: at most this many per activation (default 2)")
    p.add_argument("--seed", type=int, help="object placement, noise and shoves (default 0)")
    p.add_argument("--config", help="YAML file of these settings; flags override it")
    p.add_argument("--print-config", action="store_true", help="print the effective settings and exit")
    add_node_arguments(p, default_rate=SimConfig().control_rate)
    p.set_defaults(stepping=None, rate=None)   # not given: the file's value, else SimSettings'


def settings(args) -> SimSettings:
    values = merge(read_mapping(args.config) if args.config else {}, {k: getattr(args, k) for k in FLAGS})
    return struct_settings(SimSettings, values, args.config or "command line")


def build(args):
    from robots.pybullet_panda.driver import PandaSimDriver   # imports pybullet: only when serving

    return PandaSimDriver(settings(args).driver_config())


def run(args) -> int:
    chosen = settings(args)
    try:
        chosen.driver_config()
    except DriverConfigError as e:
        raise ConfigError(f"{args.config or 'command line'}: {e}") from None
    check_node_arguments(args)
    if args.print_config:
        sys.stdout.write(yaml.safe_dump(msgspec.to_builtins(chosen), sort_keys=False))
        return 0
    args.stepping, args.rate = chosen.stepping, chosen.rate   # the node runner reads these two
    return serve(lambda: build(args), args)

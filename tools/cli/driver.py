"""cascade driver --robot R --kind KIND [--rate HZ] [--inactive] ...: any driver kind as a node
process. Kinds are listed in KINDS, one builder each.

    --kind mock    [--realtime | --lockstep]: the kinematic mock Panda
    --kind franka  --host HOST [--relative-dynamics-factor F] [--collision-torque NM]
                   [--collision-force N] [--command-hold S] [--no-gripper] [--gripper-speed M_S]
                   [--gripper-force N] [--realtime-config enforce|ignore]: a Franka Research 3 through
                   franky (docs/hardware.md); franky-sim: `cascade franka-sim --host 127.0.0.2`
                   then `--host 127.0.0.2 --realtime-config ignore`
"""

import dataclasses

from robots.driver import DriverConfigError
from robots.franka.config import FrankaConfig
from robots.mock.config import MockConfig
from robots.mock.driver import MockDriver
from tools.cli.node_runner import add_node_arguments, serve

# flag dest -> FrankaConfig field, for the flags only the franka kind takes
FRANKA_FLAGS = {"host": "host", "relative_dynamics_factor": "relative_dynamics_factor",
                "collision_torque": "collision_torque_nm", "collision_force": "collision_force_n",
                "command_hold": "command_hold_s", "gripper_speed": "gripper_speed", "gripper_force": "gripper_force",
                "realtime_config": "realtime_config", "no_gripper": "gripper", "connect_timeout": "connect_timeout_s"}
FRANKA_RATE = next(f.default for f in dataclasses.fields(FrankaConfig) if f.name == "rate_hz")


def _given(args) -> list[str]:
    return ["--" + dest.replace("_", "-") for dest in FRANKA_FLAGS if getattr(args, dest) not in (None, False)]


def _mock(args):
    if _given(args):
        raise DriverConfigError(f"{', '.join(_given(args))}: only --kind franka takes these")
    rate = MockConfig().rate_hz if args.rate is None else args.rate
    return MockDriver(MockConfig(rate_hz=rate, stepping=args.stepping))


def _thresholds(text: str | None, flag: str):
    """'20' or '20,20,18,18,16,14,12' as FrankaConfig takes it (which checks how many)."""
    if text is None:
        return None
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise DriverConfigError(f"{flag} {text!r}: give one number, or one per axis separated by commas") from None
    return values[0] if len(values) == 1 else values


def _franka(args):
    # Imported here: only this kind needs franky (and libfranka's shared libraries).
    from robots.franka.driver import FrankaDriver

    if args.host is None:
        raise DriverConfigError("--kind franka needs --host: the arm's FCI address (franky-sim: the host "
                                "`cascade franka-sim` printed)")
    if args.stepping == "lockstep":
        raise DriverConfigError("--lockstep: a real arm moves by itself; --kind franka steps as hardware")
    hand_flags = [f for f, v in (("--gripper-speed", args.gripper_speed), ("--gripper-force", args.gripper_force))
                  if v is not None]
    if args.no_gripper and hand_flags:
        raise DriverConfigError(f"{', '.join(hand_flags)} set the Franka Hand, and --no-gripper says there is none")
    given = {dest: CONVERT.get(dest, lambda v: v)(getattr(args, dest)) for dest in FRANKA_FLAGS}
    settings = {FRANKA_FLAGS[dest]: value for dest, value in given.items() if value is not None}
    if args.rate is not None:
        settings["rate_hz"] = args.rate
    return FrankaDriver(FrankaConfig(**settings))


# How a flag's value becomes its FrankaConfig field's (None: not given, the config's default).
CONVERT = {"collision_torque": lambda text: _thresholds(text, "--collision-torque"),
           "collision_force": lambda text: _thresholds(text, "--collision-force"),
           "no_gripper": lambda none: False if none else None}


KINDS = {
    "mock": (_mock, "kinematic mock Panda: integrates the commanded joint velocities, no physics"),
    "franka": (_franka, "a Franka Research 3 through franky-control (or franky-sim), joint-velocity streaming"),
}


def add_arguments(p):
    p.add_argument("--kind", required=True, choices=sorted(KINDS),
                   help="; ".join(f"{name}: {text}" for name, (_, text) in KINDS.items()))
    add_node_arguments(p, default_rate=None,
                       rate_help=f"control rate, Hz (default: mock {MockConfig().rate_hz:g}, franka {FRANKA_RATE:g})")
    franka = p.add_argument_group("franka (--kind franka only)")
    franka.add_argument("--host", help="the arm's FCI address, e.g. 172.16.0.2 (franky-sim: its loopback host)")
    franka.add_argument("--relative-dynamics-factor", type=float, metavar="F",
                        help="(0, 1]: scales franky's velocity, acceleration and jerk limits (default 0.2)")
    franka.add_argument("--collision-torque", metavar="NM",
                        help="reflex torque threshold, one value or 7 comma-separated, N m (default 20)")
    franka.add_argument("--collision-force", metavar="N",
                        help="reflex force threshold, one value or 6 comma-separated, N (default 30)")
    franka.add_argument("--command-hold", type=float, metavar="S",
                        help="how long each command holds before franky ramps it to zero (default 0.1 s)")
    franka.add_argument("--no-gripper", action="store_true", help="the arm has no Franka Hand")
    franka.add_argument("--gripper-speed", type=float, metavar="M_S", help="opening/closing speed (default 0.05 m/s)")
    franka.add_argument("--gripper-force", type=float, metavar="N", help="grasping force (default 20 N)")
    franka.add_argument("--connect-timeout", type=float, metavar="S",
                        help="how long connecting to the arm (at start, on recover) may take (default 10 s)")
    franka.add_argument("--realtime-config", choices=("enforce", "ignore"),
                        help="enforce (default: a real arm needs a real-time kernel) or ignore (franky-sim only)")


def run(args) -> int:
    build, _ = KINDS[args.kind]
    return serve(lambda: build(args), args)

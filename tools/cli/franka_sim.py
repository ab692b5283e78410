"""cascade franka-sim [--host 127.0.0.2]: franky-sim's MuJoCo FR3, headless, speaking libfranka's
network protocol on a loopback host, until SIGINT or SIGTERM.

A stand-in for a real arm's FCI address: `cascade driver --kind franka --host 127.0.0.2
--realtime-config ignore` then drives it exactly as it would drive an FR3 (docs/hardware.md
says what only a real arm can show). Each simulated arm takes a host of its own (libfranka's
ports are fixed), so two of them run on two hosts: 127.0.0.2, 127.0.0.3, ...
"""

import ipaddress

from skills.errors import InvalidArgument
from tools.cli.errors import Unavailable
from tools.cli.lifecycle import stop_on_signals

DEFAULT_HOST = "127.0.0.2"


def add_arguments(p):
    p.add_argument("--host", default=DEFAULT_HOST,
                   help=f"the loopback address to serve on, 127.x.y.z (default {DEFAULT_HOST}); the simulator has no "
                        "access control, so it never listens beyond this host")


def run(args) -> int:
    try:
        loopback = ipaddress.ip_address(args.host).is_loopback
    except ValueError:
        loopback = False
    if not loopback:
        raise InvalidArgument(f"--host {args.host!r} is not a loopback address (127.x.y.z): the simulator "
                              "answers anyone who reaches it")
    stop = stop_on_signals()
    # Imported here: MuJoCo and franky-sim take a second to load, and no other verb needs them.
    from franky_sim import SimulationServer
    from franky_sim.mujoco_simulator import MujocoSimulator

    with MujocoSimulator(enable_visualization=False) as sim:
        robot = sim.add_robot()
        server = SimulationServer(sim, hostname_candidates=[args.host])
        try:
            server.init()
        except OSError as e:
            raise Unavailable(f"cannot serve franky-sim on {args.host}: {e} (is another franka-sim or "
                              f"arm there? --host picks another loopback address)") from None
        try:
            server.run_async()
            print(f"franka-sim ready: a MuJoCo FR3 with a Franka Hand at {robot.hostname} (libfranka protocol); "
                  f"drive it with `cascade driver --kind franka --host {robot.hostname} --realtime-config ignore`",
                  flush=True)
            while not stop.wait(0.5):
                pass
        finally:
            server.cleanup()
    return 0

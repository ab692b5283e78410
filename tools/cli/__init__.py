"""`cascade <verb>`: one module per verb, listed explicitly in VERBS.

Each verb module has `add_arguments(parser)` and `run(args) -> int`. A SkillError from any verb
becomes `error [<code>]: <message>` on stderr and the exit status in EXIT_CODES.
"""

import argparse
import os
import sys

from robots.errors import ProtocolError
from skills.errors import SkillError
from tools.cli import (bench, cancel, demo, driver, driver_check, franka_sim, invoke, lasa, log, mode, plot, record,
                       replay, router, security, serve, sim, skills_verb, status, train)
from tools.cli import eval as eval_verb

VERBS = {
    "demo": (demo, "the whole job on embedded defaults: sim driver, service, train, execute, log"),
    "train": (train, "train a skill cascade from one demonstration"),
    "skills": (skills_verb, "list, show, verify or sign stored skills; make a signing key"),
    "plot": (plot, "plot a stored cascade: demo vs rollouts, policy streamlines and V"),
    "lasa": (lasa, "the LASA handwriting benchmark, single-shot"),
    "bench": (bench, "benchmarks: training, inference, waypoints, ik, executor, sim, round-trip, robots; by name: fidelity, faults, fuzz, soak, franka"),
    "record": (record, "record a demonstration: a scripted expert in PyBullet, or a robot over Zenoh (MCAP)"),
    "eval": (eval_verb, "the paper's evaluation in PyBullet: tasks x methods x conditions"),
    "serve": (serve, "the long-running service: skills over Zenoh, every session logged to MCAP"),
    "invoke": (invoke, "run a stored skill on a robot through the service"),
    "cancel": (cancel, "cancel a running goal"),
    "status": (status, "what the service's robots are doing"),
    "router": (router, "a Zenoh router, for deployments across hosts"),
    "security": (security, "Zenoh security profiles: passwords, access control per role, TLS certificates"),
    "sim": (sim, "the PyBullet Panda as a driver process over Zenoh (realtime or lockstep)"),
    "driver": (driver, "run a driver (kind: mock, franka) as a node process over Zenoh"),
    "franka-sim": (franka_sim, "franky-sim's MuJoCo FR3, headless, on a loopback host: a Franka to drive without one"),
    "mode": (mode, "a driver's lifecycle mode, or a transition: configure, activate, deactivate, recover"),
    "driver-check": (driver_check, "check a running driver against the contract the service relies on"),
    "log": (log, "session logs (MCAP): info, export a topic as CSV, recover a killed recording"),
    "replay": (replay, "replay a session log: republish it under cascade/v1/replay/..., or rerun its executor"),
}

EXIT_CODES = {"InvalidArgument": 2, "InvalidDemo": 2, "InvalidConfig": 2, "NotFound": 3,
              "ArtifactCorrupt": 4, "LogCorrupt": 4, "TrainingDiverged": 5, "FidelityExceeded": 8}


def parser() -> argparse.ArgumentParser:
    root = argparse.ArgumentParser(prog="cascade", description=__doc__.splitlines()[0])
    verbs = root.add_subparsers(dest="verb", required=True, metavar="VERB")
    for name, (module, help_text) in VERBS.items():
        sub = verbs.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(sub)
        sub.set_defaults(run=module.run)
    return root


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    try:
        return args.run(args)
    except SkillError as e:
        print(f"error [{e.code}]: {e}", file=sys.stderr)
        return EXIT_CODES.get(e.code, 1)
    except ProtocolError as e:
        print(f"error [{e.code}]: {e}", file=sys.stderr)
        return 2
    except BrokenPipeError:   # `cascade log export ... | head`: the reader has what it wanted
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except OSError as e:
        print(f"error [IOError]: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())

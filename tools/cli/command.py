"""`cascade <verb>`: one module per verb, listed explicitly in VERBS, imported when the command
line is parsed (inside main's error handling, so that even an early Ctrl-C ends in one line).

Each verb module has `add_arguments(parser)` and `run(args) -> int`. Any typed error (one with a
string `code`: SkillError, ProtocolError, ServiceError, the drivers' errors) becomes
`error [<code>]: <message>` on stderr and the exit status tools/cli/errors.py gives the code;
Ctrl-C becomes `interrupted` and 130.
"""

import argparse
import importlib
import os
import signal
import sys

from tools.cli.errors import (BROKEN_PIPE, EXIT_CODES, INTERRUPTED, exit_status, install_interrupt,
                             interrupt_caught, render_statuses, restore_interrupt)

__all__ = ["EXIT_CODES", "VERBS", "main", "parser", "version"]

DESCRIPTION = """\
Teach a robot arm a long-horizon pick-and-place task from one demonstration: record or read the
demonstration, train a cascade of stable skills on it, serve them to robots (the PyBullet Panda,
a Franka) over Zenoh, and debug a run from its session log.

Start with `cascade demo`: the whole job on embedded defaults, in a folder of its own.
`cascade VERB --help` describes each command."""

# verb -> (module in tools/cli, one line for `cascade --help`)
VERBS = {
    "demo": ("demo", "the whole job on embedded defaults: sim driver, service, train, execute, log"),
    "train": ("train", "train a skill cascade from one demonstration"),
    "skills": ("skills_verb", "list, show, verify or sign stored skills; make a signing key"),
    "plot": ("plot", "plot a stored cascade (demo vs rollouts, streamlines, V) or one goal of a session log"),
    "lasa": ("lasa", "the LASA handwriting benchmark, single-shot"),
    "bench": ("bench", "benchmarks: training, inference, waypoints, ik, executor, sim, round-trip, robots, log-stall; "
              "by name: fidelity, faults, fuzz, soak, franka, hops, query-flood"),
    "record": ("record", "record a demonstration: a scripted expert in PyBullet, or a robot over Zenoh (MCAP)"),
    "eval": ("eval", "the paper's evaluation in PyBullet: tasks x methods x conditions"),
    "serve": ("serve", "the long-running service: skills over Zenoh, every session logged to MCAP"),
    "invoke": ("invoke", "run a stored skill on a robot through the service"),
    "cancel": ("cancel", "cancel a running goal"),
    "status": ("status", "what the service's robots are doing"),
    "router": ("router", "a Zenoh router, for deployments across hosts"),
    "security": ("security", "Zenoh security profiles: passwords, access control per role, TLS certificates"),
    "sim": ("sim", "the PyBullet Panda as a driver process over Zenoh (realtime or lockstep)"),
    "driver": ("driver", "run a driver (kind: mock, franka) as a node process over Zenoh"),
    "franka-sim": ("franka_sim", "franky-sim's MuJoCo FR3, headless, on a loopback host: a Franka to drive without one"),
    "mode": ("mode", "a driver's lifecycle mode, or a transition: configure, activate, deactivate, recover"),
    "driver-check": ("driver_check", "check a running driver against the contract the service relies on"),
    "log": ("log", "session logs (MCAP): info, export a topic as CSV or JSON lines, recover a killed recording"),
    "protocol": ("protocol", "the wire protocol's JSON Schemas, for clients in other languages (docs/protocol.md)"),
    "replay": ("replay", "replay a session log: republish it under cascade/v1/replay/..., or rerun its executor"),
}


def version() -> str:
    """The installed package's version (pyproject.toml's, via the package metadata)."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as installed

    try:
        return installed("skill-cascade")
    except PackageNotFoundError:
        return "unknown (not installed: pip install -e .)"


def parser(verbs=None) -> argparse.ArgumentParser:
    """The whole command line; with `verbs`, only those verbs' modules are imported and their
    arguments added (the others are listed, for `cascade --help`, and take no arguments)."""
    root = argparse.ArgumentParser(prog="cascade", description=DESCRIPTION,
                                   epilog="exit status:\n" + render_statuses(),
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
    root.add_argument("--version", action="version", version=f"cascade {version()}",
                      help="print the installed version and exit")
    sub_parsers = root.add_subparsers(title="commands", dest="verb", required=True, metavar="VERB",
                                      help="`cascade VERB --help` for its arguments")
    for name, (module_name, help_text) in VERBS.items():
        sub = sub_parsers.add_parser(name, help=help_text, description=help_text)
        if verbs is None or name in verbs:
            module = importlib.import_module(f"tools.cli.{module_name}")
            module.add_arguments(sub)
            sub.set_defaults(run=module.run)
    return root


def _verb_in(argv: list[str]) -> str | None:
    """The verb of a command line: the first word that is not an option (the root has only
    --help and --version, which take no value)."""
    return next((a for a in argv if not a.startswith("-")), None)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else [str(a) for a in argv]
    previous = install_interrupt()
    try:
        args = parser([_verb_in(argv)]).parse_args(argv)
        return args.run(args)
    except KeyboardInterrupt:
        interrupt_caught()
        previous = (signal.SIG_IGN, previous[1])       # a second Ctrl-C while exiting: no traceback
        print("interrupted", file=sys.stderr)
        return INTERRUPTED
    except BrokenPipeError:   # `cascade invoke --wait | head -1`: the reader left before the outcome
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return BROKEN_PIPE
    except Exception as e:
        code = _code_of(e)
        if code is None:
            raise                  # not a typed error: a bug, whose traceback is the report
        one_line = " ".join(str(e).split())      # a library's message (Zenoh's JSON5 errors) may span lines
        print(f"error [{code}]: {one_line}", file=sys.stderr)
        return exit_status(code)
    finally:
        restore_interrupt(previous)


def _code_of(e: Exception) -> str | None:
    """A typed error's code; TimeoutError and other OSErrors (which carry none) are named here."""
    code = getattr(e, "code", None)
    if isinstance(code, str):
        return code
    if isinstance(e, TimeoutError):
        return "Timeout"
    if isinstance(e, OSError):
        return "IOError"
    return None


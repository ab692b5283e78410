"""cascade mode --robot R [TRANSITION]: a driver's lifecycle mode, or a transition of it
(configure, activate, deactivate, recover), through its `driver/mode` queryable.

Prints the driver's status after the request: mode, whether the request was granted, its
message and any hardware fault. Exit status 0 if granted, 1 if refused; no driver answering is
Unavailable (9), an error reply exits with the status of its code (tools/cli/errors.py).
`recover` is how an operator clears a hardware fault (a reflex, a lost connection) after
looking at the arm; `activate` follows it.
"""

import argparse
from dataclasses import replace

from robots.protocol import keys
from robots.protocol import messages as m
from robots.protocol.session import CONNECTOR, add_arguments as add_zenoh_arguments, open_session, settings_from_args
from service.client import CLI_CONNECT_TIMEOUT_S, ServiceError
from tools.cli.errors import Unavailable, check_seconds

TRANSITIONS = ("configure", "activate", "deactivate", "recover")


def _transition(text: str) -> str:
    if text and text not in TRANSITIONS:      # "" (the default): only ask
        raise argparse.ArgumentTypeError(f"{text!r}: choose one of {', '.join(TRANSITIONS)}, or none to ask")
    return text


def add_arguments(p):
    p.add_argument("--robot", required=True, help="robot id: the <robot> in cascade/v1/<robot>/...")
    p.add_argument("transition", nargs="?", default="", type=_transition, metavar="TRANSITION",
                   help=f"one of {', '.join(TRANSITIONS)}; none: only report the mode")
    p.add_argument("--timeout", type=float, default=10.0, metavar="S",
                   help="how long to wait for the driver's answer (default 10 s; a Franka's recover may "
                        "reconnect to the arm)")
    add_zenoh_arguments(p)


def run(args) -> int:
    key = keys.robot_key(keys.check_robot(args.robot), keys.DRIVER_MODE)
    check_seconds(args.timeout, "--timeout")
    settings = settings_from_args(args, CONNECTOR)
    with open_session(replace(settings, wait_s=CLI_CONNECT_TIMEOUT_S)) as session:
        replies = list(session.get(key, payload=m.encode(m.ModeRequest(transition=args.transition)),
                                   timeout=args.timeout))
    if not replies:
        raise Unavailable(f"no driver answered on {key} within {args.timeout:g} s: is `cascade driver --robot "
                          f"{args.robot}` running and connected to the same router?")
    reply = replies[0]
    if reply.ok is None:
        error = ServiceError.of_reply(reply, key)
        raise ServiceError(error.code, f"{args.robot}: {error.message}")
    status = m.decode(reply.ok.payload.to_bytes(), m.DriverStatus)
    verdict = "ok" if status.ok else "refused"
    print(f"{status.robot}: mode {status.mode}, {verdict}" + (f": {status.message}" if status.message else ""))
    if status.fault:
        print(f"{status.robot}: hardware fault: {status.fault}")
    return 0 if status.ok else 1

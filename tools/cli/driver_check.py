"""cascade driver-check --robot R [--connect ENDPOINT] [--duration S] [--wait S] [--json]: check a
running driver against the contract the service relies on (tools/driver_check.py), one line
per check, PASS / FAIL / SKIP / WARN. Exit 0 when no check fails, 1 when one does.

The kit moves the arm a little and cycles its lifecycle: run it on a free arm, with no service
goal running. Without --connect or --listen it listens on tcp/127.0.0.1:7447 as the service
would, so a driver started with its defaults finds it; beside a running service or router,
give --connect tcp/127.0.0.1:7447.
"""

import dataclasses

from robots.protocol import keys
from robots.protocol.session import CONNECTOR, LISTENER, add_arguments as add_zenoh_arguments, open_session, \
    settings_from_args
from tools.cli.errors import check_seconds
from tools.driver_check import DEFAULT_DURATION_S, DEFAULT_WAIT_S, check_driver


def add_arguments(p):
    p.add_argument("--robot", required=True, help="robot id: the <robot> in cascade/v1/<robot>/...")
    p.add_argument("--duration", type=float, default=DEFAULT_DURATION_S, metavar="S",
                   help=f"seconds of states to judge the rate and the states by (default {DEFAULT_DURATION_S:g})")
    p.add_argument("--wait", type=float, default=DEFAULT_WAIT_S, metavar="S",
                   help=f"how long to wait for the driver (and the router) to answer (default {DEFAULT_WAIT_S:g})")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    add_zenoh_arguments(p)


def run(args) -> int:
    keys.check_robot(args.robot)
    check_seconds(args.duration, "--duration")
    check_seconds(args.wait, "--wait")
    role = CONNECTOR if (args.connect or args.zenoh_config) and not args.listen else LISTENER
    settings = dataclasses.replace(settings_from_args(args, role), wait_s=args.wait if role == CONNECTOR else None)
    with open_session(settings) as session:
        report = check_driver(session, args.robot, duration=args.duration, wait_s=args.wait)
    print(report.json() if args.json else report.text())
    return 0 if report.passed else 1

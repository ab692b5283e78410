"""cascade cancel GOAL: stop a running goal (the robot that runs it answers)."""

from robots.protocol.session import CONNECTOR, add_arguments as add_zenoh_arguments, settings_from_args
from service.client import CLI_CONNECT_TIMEOUT_S, Client, ServiceError


def add_arguments(p):
    p.add_argument("goal", help="goal id, as `cascade invoke` printed it")
    add_zenoh_arguments(p)


def run(args) -> int:
    with Client(settings_from_args(args, CONNECTOR), connect_timeout=CLI_CONNECT_TIMEOUT_S) as client:
        try:
            client.cancel(args.goal)
        except ServiceError as e:
            print(f"error [{e.code}]: {e}")
            return 3 if e.code == "NOT_FOUND" else 2
    print(f"canceled {args.goal}")
    return 0

"""cascade cancel GOAL [--by WHO]: stop a running goal (the robot that runs it answers); its end
says who asked. No such goal is NOT_FOUND (exit 3); other refusals map to their exit status as
well (tools/cli/errors.py)."""

from robots.protocol import keys
from robots.protocol.session import CONNECTOR, add_arguments as add_zenoh_arguments, settings_from_args
from service.client import CLI_CONNECT_TIMEOUT_S, Client


def add_arguments(p):
    p.add_argument("goal", help="goal id, as `cascade invoke` printed it")
    p.add_argument("--by", metavar="WHO", help="who asks, as the goal's end and its log will say it "
                                               "(default: user@host pid N; cut to 128 characters)")
    add_zenoh_arguments(p)


def run(args) -> int:
    keys.check_id(args.goal, "goal id")           # before connecting: a bad id is exit 2, not "no service"
    with Client(settings_from_args(args, CONNECTOR), connect_timeout=CLI_CONNECT_TIMEOUT_S) as client:
        client.cancel(args.goal, by=args.by)
    print(f"canceled {args.goal}")
    return 0

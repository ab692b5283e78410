"""cascade invoke NAME --robot panda0 [--version N] [--wait]: start a skill; with --wait, follow
it to the end (exit 0 only when it succeeded)."""

from robots.protocol.session import CONNECTOR, add_arguments as add_zenoh_arguments, settings_from_args
from service.client import CLI_CONNECT_TIMEOUT_S, Client, ServiceError

EXIT = {"succeeded": 0, "aborted": 6, "canceled": 7}


def add_arguments(p):
    p.add_argument("name", help="skill name")
    p.add_argument("--robot", required=True, help="robot id")
    p.add_argument("--version", type=int, default=0, help="skill version (default: the newest)")
    p.add_argument("--wait", action="store_true", help="print progress until the goal ends")
    p.add_argument("--timeout", type=float, default=600.0, help="with --wait: give up after this many s")
    add_zenoh_arguments(p)


def describe(status) -> str:
    where = f"segment {status.segment + 1}/{status.segments}" if status.segments else ""
    text = f"{status.state:9s} {where} {status.phase} {100 * status.progress:5.1f}%"
    return f"{text}  {status.reason}" if status.reason else text


def run(args) -> int:
    with Client(settings_from_args(args, CONNECTOR), connect_timeout=CLI_CONNECT_TIMEOUT_S) as client:
        try:
            goal = client.invoke(args.name, args.robot, args.version)
        except ServiceError as e:
            print(f"error [{e.code}]: {e}")
            return 3 if e.code == "NOT_FOUND" else 2
        print(f"goal {goal.goal_id}: {goal.skill} v{goal.version} on {goal.robot}", flush=True)
        if not args.wait:
            return 0
        try:
            final = client.wait(goal, args.timeout, on_status=lambda s: print(describe(s), flush=True))
        except ServiceError as e:
            print(f"error [{e.code}]: {e}")
            return 8
        return EXIT[final.state]

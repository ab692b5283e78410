"""cascade invoke NAME --robot panda0 [--version N] [--wait]: start a skill; with --wait, follow
it to the end (exit 0 only when it succeeded, 6 when it aborted, 7 when it was canceled).

A refusal is the service's typed error, printed and mapped to its exit status by `cascade`
(tools/cli/errors.py). Ctrl-C while waiting cancels the goal: the arm stops with the command."""

import sys

from robots.protocol import keys
from robots.protocol import messages as m
from robots.protocol.session import CONNECTOR, add_arguments as add_zenoh_arguments, settings_from_args
from service.client import CLI_CONNECT_TIMEOUT_S, Client, ServiceError
from skills.errors import InvalidArgument
from tools.cli.errors import INTERRUPTED, check_seconds, exit_status, interrupt_caught

EXIT = {"succeeded": 0, "aborted": exit_status("GoalAborted"), "canceled": exit_status("GoalCanceled")}
WAIT_S = 600.0      # how long --wait waits without --timeout


def add_arguments(p):
    p.add_argument("name", help="skill name, as `cascade skills list` shows it")
    p.add_argument("--robot", required=True, help="robot id")
    p.add_argument("--version", type=int, default=0, help="skill version (default 0: the newest)")
    p.add_argument("--wait", action="store_true",
                   help="print progress until the goal ends; Ctrl-C cancels the goal")
    p.add_argument("--timeout", type=float, metavar="S",
                   help=f"with --wait: stop waiting after this many s (default {WAIT_S:g}; exit 12, the goal runs on)")
    add_zenoh_arguments(p)


def describe(status) -> str:
    """A goal's progress line: "running   segment 1 of 0-2 moving    45.0%"."""
    where = m.segment_of(status.segment, status.segments) if status.segments else ""
    text = f"{status.state:9s} {where} {status.phase:8s} {100 * status.progress:5.1f}%"
    return f"{text}  {status.reason}" if status.reason else text


def run(args) -> int:
    keys.check_robot(args.robot)                  # before connecting: a bad id is exit 2, not "no service"
    keys.check_id(args.name, "skill name")
    if args.timeout is not None and not args.wait:   # it was accepted and meant nothing
        raise InvalidArgument("--timeout: only with --wait (without it invoke returns once the goal is accepted)")
    timeout = WAIT_S if args.timeout is None else check_seconds(args.timeout, "--timeout")
    if args.version < 0:
        raise InvalidArgument(f"--version {args.version}: a version is a number from 1 (0: the newest)")
    with Client(settings_from_args(args, CONNECTOR), connect_timeout=CLI_CONNECT_TIMEOUT_S) as client:
        goal = client.invoke(args.name, args.robot, args.version)
        print(f"goal {goal.goal_id}: {goal.skill} v{goal.version} on {goal.robot}", flush=True)
        if not args.wait:
            return 0
        try:
            final = client.wait(goal, timeout, on_status=lambda s: print(describe(s), flush=True))
        except KeyboardInterrupt:
            interrupt_caught()
            return _cancel_on_interrupt(client, goal)
        except ServiceError as e:
            if e.code == "TIMEOUT":
                raise ServiceError(e.code, f"{e}; it is still running (`cascade cancel {goal.goal_id}` "
                                           "stops it)") from None
            raise
        return EXIT[final.state]


def _cancel_on_interrupt(client: Client, goal) -> int:
    try:
        client.cancel(goal)
        outcome = f"goal {goal.goal_id} canceled"
    except ServiceError as e:      # it ended meanwhile (NOT_FOUND), or the service is gone
        outcome = f"goal {goal.goal_id} not canceled: {e}"
    print(f"interrupted: {outcome}", file=sys.stderr)
    return INTERRUPTED

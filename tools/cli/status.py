"""cascade status: every robot the reachable services run, its driver, and its goal."""

from robots.protocol.session import CONNECTOR, add_arguments as add_zenoh_arguments, settings_from_args
from service.client import CLI_CONNECT_TIMEOUT_S, Client


def add_arguments(p):
    add_zenoh_arguments(p)


def run(args) -> int:
    with Client(settings_from_args(args, CONNECTOR), connect_timeout=CLI_CONNECT_TIMEOUT_S) as client:
        found = client.status()
    if not found:
        print("no service answered")
        return 1
    for s in found:
        driver = f"driver {s.driver_mode}" if s.driver_alive else "no driver"
        goal = f"goal {s.goal_id} ({s.skill}) {s.state}" if s.goal_id else "idle"
        print(f"{s.robot:12s} {driver:18s} {goal}")
    return 0

"""cascade status: every robot the reachable services run, its driver, and its goal; no service
answering is Unavailable (exit 9)."""

from robots.protocol.session import CONNECTOR, add_arguments as add_zenoh_arguments, settings_from_args
from service.client import CLI_CONNECT_TIMEOUT_S, Client
from tools.cli.errors import Unavailable


def add_arguments(p):
    add_zenoh_arguments(p)


def run(args) -> int:
    settings = settings_from_args(args, CONNECTOR)
    with Client(settings, connect_timeout=CLI_CONNECT_TIMEOUT_S) as client:
        found = client.status()
    if not found:
        where = ", ".join(settings.connect) or settings.config_file or "the default endpoint"
        raise Unavailable(f"no service answered through {where}: is `cascade serve` running and "
                          "connected there? (--connect chooses another endpoint)")
    for s in found:
        driver = f"{s.driver or 'driver'} {s.driver_mode}" if s.driver_alive else "no driver"
        goal = f"goal {s.goal_id} ({s.skill}) {s.state}" if s.goal_id else "idle"
        print(f"{s.robot:12s} {driver:18s} {goal}")
        for line in _health(s):
            print(f"{'':12s} {line}")
    return 0


def _health(s) -> list[str]:
    """What the service refused, clipped or failed to log, only where there is something."""
    lines = [f"arm: {s.arm}"] if s.arm else []
    if s.driver_refused:
        lines.append(f"DRIVER REFUSED: {s.driver_refused}")
    elif s.driver_alive and not s.driver:
        lines.append("the driver's description has not arrived yet: goals are refused until it does")
    if s.rejected:
        reasons = ", ".join(f"{code} {n}" for code, n in sorted(s.rejected_reasons.items()))
        lines.append(f"rejected states: {s.rejected} ({reasons})")
    if s.dropped:
        lines.append(f"states superseded before handling: {s.dropped}")
    if s.clipped:
        lines.append("commands clipped: " + ", ".join(f"{name} {n}" for name, n in sorted(s.clipped.items())))
    if s.log_alarm or s.log_dropped:
        lines.append(f"LOG ALARM: {s.log_alarm or 'records dropped'} ({s.log_dropped} records dropped)")
    return lines

"""cascade router [--listen tcp/0.0.0.0:7447]: a Zenoh router joining hosts.

For a driver on the robot PC and the service elsewhere: run the router on one host, listening
where the others can reach it, and start `cascade serve` and `cascade sim`/`driver` with
`--connect tcp/<router-host>:7447`. By default it listens on loopback only.
"""

from robots.protocol.session import LISTENER, add_arguments as add_zenoh_arguments, open_session, settings_from_args
from tools.cli.lifecycle import stop_on_signals


def add_arguments(p):
    add_zenoh_arguments(p)


def run(args) -> int:
    settings = settings_from_args(args, LISTENER)
    stop = stop_on_signals()
    with open_session(settings):
        print(f"router listening on {', '.join(settings.listen) or settings.config_file}", flush=True)
        stop.wait()
    return 0

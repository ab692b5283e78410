"""What `cascade sim` and `cascade driver` share: the node flags, and running a driver as a
DriverNode over Zenoh until SIGINT or SIGTERM. Not a verb itself."""

import signal

from robots.admission import COMMAND_WINDOW_S
from robots.driver import DriverError
from robots.node import LOCKSTEP_TIMEOUT, DriverNode
from robots.protocol import keys
from robots.protocol.session import CONNECTOR, add_arguments, build_config, claim, open_session, settings_from_args
from tools.cli.errors import check_seconds
from tools.cli.lifecycle import tune_for_latency


def add_node_arguments(p, default_rate: float | None, rate_help: str = "") -> None:
    """The flags every driver node takes; `default_rate` None with `rate_help` when the rate's
    default depends on something else (the driver kind)."""
    p.add_argument("--robot", required=True, help="robot id: the <robot> in cascade/v1/<robot>/...")
    stepping = p.add_mutually_exclusive_group()
    stepping.add_argument("--realtime", dest="stepping", action="store_const", const="realtime",
                          help="step at wall-clock rate, like hardware (default)")
    stepping.add_argument("--lockstep", dest="stepping", action="store_const", const="lockstep",
                          help="advance one control period per command (state_seq), as fast as the "
                               "controller answers; reproducible")
    p.set_defaults(stepping="realtime")
    p.add_argument("--rate", type=float, default=default_rate,
                   help=rate_help or f"control rate, Hz (default {default_rate:g})")
    p.add_argument("--lockstep-timeout", type=float, default=LOCKSTEP_TIMEOUT, metavar="S",
                   help=f"lockstep: wall-clock wait for a command before a zero-velocity step "
                        f"(default {LOCKSTEP_TIMEOUT} s)")
    p.add_argument("--command-window", type=float, default=COMMAND_WINDOW_S, metavar="S",
                   help=f"refuse commands stamped more than S s behind or ahead of this host's clock "
                        f"(default {COMMAND_WINDOW_S} s; across hosts it must cover their clocks' offset)")
    p.add_argument("--inactive", action="store_true",
                   help="configure but do not activate (commands are then ignored until a "
                        "driver/mode activate request)")
    add_arguments(p)


def check_node_arguments(args):
    """The Zenoh settings of the node flags, once every node flag has been checked (typed errors)."""
    settings = settings_from_args(args, CONNECTOR)
    build_config(settings)
    keys.check_robot(args.robot)
    check_seconds(args.command_window, "--command-window")
    check_seconds(args.lockstep_timeout, "--lockstep-timeout")
    return settings


def serve(build_driver, args) -> int:
    """Build the driver with `build_driver()`, configure (and activate) it, serve until a signal."""
    # A bad setting or an arm that does not answer (FrankaUnavailable) reaches `cascade`'s
    # main(), which prints it with its code and exits with its status (tools/cli/errors.py).
    settings = check_node_arguments(args)
    driver = build_driver()
    try:
        session = open_session(settings)
    except Exception:
        driver.close()
        raise
    with session:
        try:     # two drivers of one robot id would both take the service's commands
            claim(session, keys.robot_key(args.robot, keys.DRIVER_ALIVE), "driver")
        except Exception:
            driver.close()
            raise
        node = DriverNode(driver, args.robot, session, lockstep_timeout=args.lockstep_timeout,
                          command_window_s=args.command_window)
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: node.stop())
        with node:
            tune_for_latency()
            for transition in ("configure",) if args.inactive else ("configure", "activate"):
                result = node.change_mode(transition)
                if not result.ok:    # InvalidState, exit 10: the driver would not take the mode
                    raise DriverError(f"{args.robot}: {result.message}")
            d = driver.description
            print(f"{d.driver} driver {args.robot} ready: {d.stepping} at {d.rate_hz:g} Hz, {driver.mode}, "
                  f"state on {keys.robot_key(args.robot, keys.STATE)}, zenoh {_where(settings)}", flush=True)
            node.run()
    return 0


def _where(settings) -> str:
    """Where the session listens and connects, as the flags (or the --zenoh-config file) say."""
    flags = f"listen={list(settings.listen)} connect={list(settings.connect)}"
    if settings.config_file and not (settings.listen or settings.connect):
        return f"as {settings.config_file} says"
    return f"{flags} (over {settings.config_file})" if settings.config_file else flags

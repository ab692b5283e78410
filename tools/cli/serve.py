"""cascade serve --robot panda0 [--robot panda1 ...] --store DIR --log-dir DIR [--config service.yaml] [--foxglove [PORT]]

The long-running service. Flags override the YAML file; `--print-config` prints the effective
configuration and exits.
"""

import sys
from pathlib import Path

from robots.protocol.session import add_arguments as add_zenoh_arguments
from service.config import from_mapping, load
from skills.config import merge
from service.server import Service
from tools.cli.lifecycle import stop_on_signals, tune_for_latency

FOXGLOVE_PORT = 8765          # the Foxglove app's default for a WebSocket connection


def add_arguments(p):
    p.add_argument("--config", help="service YAML file (robots, store, log, limits, zenoh, control)")
    p.add_argument("--robot", action="append", dest="robots", metavar="ID", help="robot id (repeatable)")
    p.add_argument("--store", help="skill store directory (default store)")
    p.add_argument("--log-dir", help="directory of the MCAP session logs (default logs)")
    p.add_argument("--log-per", choices=("goal", "run"), help="one log file per goal (default) or per run")
    p.add_argument("--max-speed", type=float, help="Cartesian speed cap in m/s (default 0.25)")
    p.add_argument("--state-timeout", type=float, metavar="S",
                   help="abort a goal after this long without a state (default: 2 driver periods)")
    p.add_argument("--busy-poll", action="store_true", default=None,
                   help="while a goal runs, poll for states instead of sleeping (one core at 100 %%)")
    p.add_argument("--cpu", type=int, help="pin the control thread to this CPU (with --busy-poll)")
    p.add_argument("--foxglove", nargs="?", type=int, const=FOXGLOVE_PORT, metavar="PORT",
                   help=f"stream live views to the Foxglove app over WebSocket on 127.0.0.1:PORT "
                        f"(default {FOXGLOVE_PORT}; log.foxglove_host to bind elsewhere)")
    p.add_argument("--print-config", action="store_true", help="print the effective configuration and exit")
    add_zenoh_arguments(p)


def effective_config(args):
    values = load(args.config) if args.config else {}
    overrides = {"robots": args.robots, "store": args.store, "log.dir": args.log_dir, "log.per": args.log_per,
                 "log.foxglove_port": args.foxglove,
                 "limits.max_speed": args.max_speed, "limits.state_timeout_s": args.state_timeout,
                 "control.busy_poll": args.busy_poll, "control.cpu": args.cpu, "zenoh.config_file": args.zenoh_config,
                 "zenoh.listen": args.listen or None, "zenoh.connect": args.connect or None}
    if (args.zenoh_config or args.connect) and not args.listen:
        # Listen only where asked: the file's endpoints, or (connecting to a router) nowhere.
        overrides["zenoh.listen"] = []
    return from_mapping(merge(values, overrides), where=args.config or "command line")


def run(args) -> int:
    config = effective_config(args)
    if args.print_config:
        sys.stdout.write(config.to_yaml())
        return 0
    stop = stop_on_signals()
    with Service(config) as service:
        tune_for_latency()
        where = ', '.join(config.zenoh.listen) or config.zenoh.config_file or \
            f"no listener, connected to {', '.join(config.zenoh.connect)}"
        live = service.journal.live_url() if config.log.foxglove_port is not None else ""
        print(f"serving {', '.join(config.robots)} from {config.store} on {where}; logs in {config.log.dir}"
              + (f"; Foxglove live view on {live}" if live else ""), flush=True)
        if not Path(config.store).exists():      # a typo in --store showed only at the first invoke
            print(f"note: the store {config.store} does not exist (yet): every invoke is NOT_FOUND until "
                  f"`cascade train ... --store {config.store}` publishes a skill there", file=sys.stderr, flush=True)
        service.run(stop)
    return 0

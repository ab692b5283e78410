"""cascade replay FILE --republish [--speed X | --as-fast-as-possible] | --rerun [--store DIR] [--tolerance R].

--republish publishes the log's messages again under cascade/v1/replay/... (never under a
robot's live keys). By default it connects to the service's endpoint (tcp/127.0.0.1:7447);
the Zenoh flags choose another.
--rerun feeds a goal's recorded states through the stored skill's executor, offline, and
prints the first decision that differs from the logged one (exit 1), if any; `--tolerance`
accepts joint velocities within R rad/s (for logs of another release; default: bit for bit).
A log where the service dropped records (its writer behind) is compared up to the first gap,
then refused as LogCorrupt (exit 4) if nothing differed before it.
"""

import time
from dataclasses import replace
from pathlib import Path

from robots.protocol.session import CONNECTOR, open_session, settings_from_args
from robots.protocol.session import add_arguments as add_zenoh_arguments
from service import logfile
from service.replay import check_speed, republish
from service.rerun import describe, rerun
from tools.cli.errors import Unavailable

PEER_TIMEOUT_S = 5.0
# Once a peer is connected its subscriptions reach us within a few ms (measured ~2 ms on
# loopback); messages put before they arrive would go nowhere.
SETTLE_S = 0.1


def add_arguments(p):
    p.add_argument("file", type=Path, help="a session log (.mcap), finished or not")
    mode = p.add_mutually_exclusive_group(required=True)
    mode.add_argument("--republish", dest="mode", action="store_const", const="republish",
                      help="publish the log again under cascade/v1/replay/...")
    mode.add_argument("--rerun", dest="mode", action="store_const", const="rerun",
                      help="feed the recorded observations through the stored skill's executor and "
                           "compare its commands with the logged ones")
    p.add_argument("--speed", type=float, default=1.0,
                   help="--republish: factor on the recorded pace (default 1; 0 as fast as possible)")
    p.add_argument("--as-fast-as-possible", action="store_true", help="--republish: no pacing")
    p.add_argument("--store", type=Path, default=Path("store"),
                   help="--rerun: the skill store the service ran from (default store)")
    p.add_argument("--goal", help="--rerun: which goal of a per-run log (default: the first)")
    p.add_argument("--tolerance", type=float, default=0.0, metavar="RAD_S",
                   help="--rerun: accept joint velocities that differ by at most this (default 0: exactly)")
    add_zenoh_arguments(p)


def run(args) -> int:
    return MODES[args.mode](args)


def _republish(args) -> int:
    speed = 0.0 if args.as_fast_as_possible else check_speed(args.speed)
    logfile.is_complete(args.file)      # a missing or non-MCAP file fails before any networking
    settings = replace(settings_from_args(args, CONNECTOR), wait_s=PEER_TIMEOUT_S)
    with open_session(settings) as session:
        _wait_for_peer(session, settings)
        result = republish(args.file, session, speed)
    pace = "as fast as possible" if speed == 0 else f"at {speed:g}x"
    print(f"republished {result.published} messages {pace} in {result.duration_s:.3f} s under "
          f"cascade/v1/replay/...; skipped {result.skipped} not under a live robot key (the Foxglove channels, "
          "non-JSON records, traffic replayed before)")
    return 0


def _wait_for_peer(session, settings) -> None:
    deadline = time.monotonic() + PEER_TIMEOUT_S
    while not (session.info.peers_zid() or session.info.routers_zid()):
        if time.monotonic() > deadline:
            where = ", ".join(settings.listen + settings.connect) or settings.config_file
            raise Unavailable(f"no Zenoh peer or router reached at {where} within {PEER_TIMEOUT_S:g} s: "
                           "start the service or a router there, or pass --connect / --listen")
        time.sleep(0.02)
    time.sleep(SETTLE_S)


def _rerun(args) -> int:
    report = rerun(args.file, args.store, args.goal, args.tolerance)
    print(describe(report))
    if report.matches and report.cut_at_gap:      # a match up to a gap is no verdict on the goal
        why = f"the service dropped {report.dropped} records" if report.dropped else "records are missing"
        raise logfile.LogCorrupt(f"{args.file}: {why} during goal {report.goal_id}: only its first "
                                 f"{report.steps} decisions could be rerun")
    return 0 if report.matches else 1


MODES = {"republish": _republish, "rerun": _rerun}

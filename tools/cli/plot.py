"""cascade plot NAME --store DIR --out DIR: demo vs cascade rollouts, and per segment the
policy's streamlines with contours of V. cascade plot LOG.mcap --out DIR [--store DIR] [--goal ID]:
one goal of a session log, its path and its signals against robot time (tools/plot_run.py)."""

import sys
from pathlib import Path

from skills.cascade import Cascade
from skills.errors import InvalidArgument
from skills.files import check_writable
from tools.plots import plot_rollouts, plot_segment_fields


def add_arguments(p):
    p.add_argument("name", help="skill name in the store (or NAME/VERSION), or a session log LOG.mcap")
    p.add_argument("--store", type=Path, help="skill store directory (a skill: required; a log: adds the "
                                                "demo and the subgoals of the skill it ran)")
    p.add_argument("--out", type=Path, required=True, help="directory for the PNG files")
    p.add_argument("--goal", help="a log: the goal to plot (default: the first one that ran)")


def run(args) -> int:
    check_writable(args.out, folder=True)      # before the plots are drawn, not after
    if args.name.endswith(".mcap"):
        from service.logfile import reading_note
        from tools.plot_run import plot_run

        files, other = plot_run(Path(args.name), args.out, args.store, args.goal)
        for note in (reading_note(Path(args.name)), other):
            if note:
                print(note, file=sys.stderr)
    else:
        if args.store is None:
            raise InvalidArgument(f"plotting the skill {args.name!r} needs --store (or give a LOG.mcap)")
        cascade = Cascade.load(args.store / args.name)
        files = plot_rollouts(cascade, args.out) + plot_segment_fields(cascade, args.out)
    for path in files:
        print(path)
    return 0

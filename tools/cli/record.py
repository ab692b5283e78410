"""cascade record --task T --out F.hdf5 [--seed S]: one scripted expert demonstration in PyBullet."""

import sys
from pathlib import Path

from robots.pybullet_panda.tasks import TASKS
from skills.demo_io import HDF5_SUFFIXES
from skills.errors import InvalidArgument
from skills.segment import segment

FAULTS = {"drop": {"drop_midway": True}, "misplace": {"place_shift": (0.0, -0.15, 0.0)}}


def add_arguments(p):
    p.add_argument("--task", required=True, choices=list(TASKS), help="which pick-and-place task")
    p.add_argument("--out", type=Path, required=True, help="output file (.hdf5, robomimic layout)")
    p.add_argument("--seed", type=int, default=0, help="object placement and motion style (default 0)")
    p.add_argument("--fault", choices=sorted(FAULTS),
                   help="make the expert fail on purpose (drop the object midway, or release it off "
                        "target), to see the success check refuse the demonstration")


def run(args) -> int:
    out = args.out
    if out.suffix.lower() not in HDF5_SUFFIXES:
        raise InvalidArgument(f"{out}: the output must end in {' or '.join(HDF5_SUFFIXES)}")
    if not out.parent.is_dir():
        raise InvalidArgument(f"{out}: directory {out.parent} does not exist")
    from robots.pybullet_panda.expert import record_demo   # pybullet prints a banner on import: only here

    result = record_demo(args.task, args.seed, **FAULTS.get(args.fault, {}))
    demo = result.demo
    if not result.success:
        print(f"error [ExpertFailed]: task {args.task} seed {args.seed}: the expert's demonstration "
              f"did not satisfy the task's success predicate; nothing written to {out}", file=sys.stderr)
        return 1
    result.save(out)
    segs = segment(demo)
    print(f"task {args.task}, seed {args.seed}: {demo.frames} frames at {1 / demo.dt:.0f} Hz "
          f"({demo.frames * demo.dt:.2f} s), {len(segs)} segments, subgoals at frames {[s.end for s in segs]}, "
          f"success")
    print(f"demo: {out}")
    return 0

"""cascade record --task T --out F.hdf5 [--seed S] [--force]: one scripted expert demonstration in
PyBullet (its folder created; an existing file kept unless --force).

cascade record --from-robot R --out F.mcap [--duration S] [--rate HZ] [--script teach.yaml]
[--force]: robot R's driver over Zenoh (any kind: `cascade sim`, `cascade driver`, a Franka),
recorded into an MCAP file while a person guides the arm, or while a scripted teacher moves it
(tools/teach.py), until the script ends, --duration, or Ctrl-C / SIGTERM (tools/robot_record.py).
`cascade train F.mcap` learns from it.
"""

from dataclasses import replace
from pathlib import Path

from robots.protocol import keys
from robots.protocol.session import CONNECTOR, add_arguments as add_zenoh_arguments, open_session, settings_from_args
from robots.pybullet_panda.config import MAX_SEED
from robots.pybullet_panda.tasks import TASKS
from service.client import CLI_CONNECT_TIMEOUT_S
from skills.demo_io import HDF5_SUFFIXES, MCAP_SUFFIXES
from skills.errors import InvalidArgument
from skills.files import check_new_file, whole
from skills.segment import segment
from tools.cli.errors import ExpertFailed
from tools.cli.lifecycle import stop_on_signals

FAULTS = {"drop": {"drop_midway": True}, "misplace": {"place_shift": (0.0, -0.15, 0.0)}}
ROBOT_FLAGS = ("duration", "rate", "script", "wait", "listen", "connect", "zenoh_config")
DEFAULT_WAIT_S = 10.0


def add_arguments(p):
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--task", choices=list(TASKS), help="a scripted expert in the PyBullet world, "
                        "checked for success (writes .hdf5)")
    source.add_argument("--from-robot", metavar="R", dest="robot",
                        help="record robot R's driver over Zenoh into an MCAP file while a person guides the "
                             "arm (or --script moves it)")
    p.add_argument("--out", type=Path, required=True,
                   help="output file: .hdf5 (robomimic layout) with --task, .mcap with --from-robot")
    expert = p.add_argument_group("--task")
    expert.add_argument("--seed", type=int, help="object placement and motion style (default 0)")
    expert.add_argument("--fault", choices=sorted(FAULTS),
                        help="make the expert fail on purpose (drop the object midway, or release it off "
                             "target), to see the success check refuse the demonstration")
    p.add_argument("--force", action="store_true", help="overwrite --out if it exists (default: refuse)")
    robot = p.add_argument_group("--from-robot")
    robot.add_argument("--duration", type=float, metavar="S",
                       help="stop after S s of wall time (default: when the script ends, or Ctrl-C / SIGTERM)")
    robot.add_argument("--rate", type=float, metavar="HZ",
                       help="keep at most HZ states per second of robot time (default: every state; "
                            "commands are always kept)")
    robot.add_argument("--script", type=Path, metavar="TEACH_YAML",
                       help="move the arm through the file's Cartesian waypoints and gripper actions "
                            "(waypoints: [{position: [x, y, z], gripper: open|close, hold_s: 0.5}, ...], "
                            "speed, tolerance, timeout_s): a teacher for a simulated arm")
    robot.add_argument("--wait", type=float, metavar="S",
                       help=f"how long to wait for the driver's description (default {DEFAULT_WAIT_S:g} s)")
    add_zenoh_arguments(p)


def run(args) -> int:
    if args.robot is not None:
        return _from_robot(args)
    given = [f"--{name.replace('_', '-')}" for name in ROBOT_FLAGS
             if (value := getattr(args, name)) is not None and value is not False and value != []]
    if given:
        raise InvalidArgument(f"{', '.join(given)}: only with --from-robot (--task records in-process)")
    return _expert(args)


def _expert(args) -> int:
    out, seed = args.out, 0 if args.seed is None else args.seed
    if not 0 <= seed <= MAX_SEED:
        raise InvalidArgument(f"--seed {seed}: use an integer from 0 to {MAX_SEED}")
    if out.suffix.lower() not in HDF5_SUFFIXES:
        raise InvalidArgument(f"{out}: the output must end in {' or '.join(HDF5_SUFFIXES)}")
    check_new_file(out, args.force)
    from robots.pybullet_panda.expert import record_demo   # pybullet prints a banner on import: only here

    result = record_demo(args.task, seed, **FAULTS.get(args.fault, {}))
    demo = result.demo
    if not result.success:
        raise ExpertFailed(f"task {args.task} seed {seed}: the expert's demonstration did not satisfy the task's "
                           f"success predicate; nothing written to {out}")
    out.parent.mkdir(parents=True, exist_ok=True)
    with whole(out) as partial:
        result.save(partial)
    segs = segment(demo)
    print(f"task {args.task}, seed {seed}: {demo.frames} frames at {1 / demo.dt:.0f} Hz "
          f"({demo.frames * demo.dt:.2f} s), {len(segs)} segments, subgoals at frames {[s.end for s in segs]}, "
          f"success")
    print(f"demo: {out}")
    return 0


def robot_settings(args):
    """The recording's settings from the flags, checked before anything connects."""
    from tools.robot_record import RecordSettings
    from tools.teach import load_script

    keys.check_robot(args.robot)
    given = [flag for flag, value in (("--seed", args.seed), ("--fault", args.fault)) if value is not None]
    if given:
        raise InvalidArgument(f"{', '.join(given)}: only with --task (the expert in PyBullet)")
    out = args.out
    if out.suffix.lower() not in MCAP_SUFFIXES:
        raise InvalidArgument(f"{out}: a recording from a robot is an MCAP file; the output must end in "
                              f"{' or '.join(MCAP_SUFFIXES)}")
    check_new_file(out, args.force)
    for flag, value in (("--duration", args.duration), ("--rate", args.rate), ("--wait", args.wait)):
        if value is not None and not (value > 0 and value < float("inf")):
            raise InvalidArgument(f"{flag} must be a positive number, got {value}")
    script = load_script(args.script) if args.script else None
    return RecordSettings(args.robot, out, args.duration, args.rate, script, str(args.script or ""), args.force,
                          DEFAULT_WAIT_S if args.wait is None else args.wait)


def _from_robot(args) -> int:
    from tools.robot_record import record, render

    settings = robot_settings(args)
    stop = stop_on_signals()
    zenoh_settings = replace(settings_from_args(args, CONNECTOR), wait_s=CLI_CONNECT_TIMEOUT_S)
    with open_session(zenoh_settings) as session:
        print(f"recording {settings.robot} into {settings.out}"
              f"{f' with the script {settings.script_path}' if settings.script else ''}; Ctrl-C ends it",
              flush=True)
        summary = record(session, settings, stop)
    print(render(summary))
    print(f"recording: {summary.path}")
    print(f"train on it: cascade train {summary.path} --name NAME --store DIR")
    return 0

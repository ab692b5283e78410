"""cascade demo [--out DIR] [--task T] [--noise SIGMA] [--driver pybullet|franka-sim]: record (or
teach), train, serve and execute a one-shot skill, across processes, printing each step."""

from pathlib import Path

from robots.pybullet_panda.tasks import TASKS
from skills.errors import InvalidArgument
from tools.demo import DemoSettings, run_demo

DRIVERS = ("pybullet", "franka-sim")


def add_arguments(p):
    p.add_argument("--out", type=Path, default=DemoSettings.out, help="working directory (default cascade-demo)")
    p.add_argument("--driver", choices=DRIVERS, default="pybullet",
                   help="pybullet: the PyBullet Panda in a task scene (default); franka-sim: the same service with "
                        "the Franka driver on franky-sim's FR3, a demo taught on the arm")
    p.add_argument("--task", help=f"PyBullet task: {', '.join(TASKS)} (default {DemoSettings.task})")
    p.add_argument("--noise", type=float, metavar="SIGMA",
                   help=f"sigma of the end-effector position noise in m (default {DemoSettings.noise:g}; "
                        "PyBullet only)")
    p.add_argument("--epochs", type=int, default=DemoSettings.epochs, help="training epochs (default 10000)")


def run(args) -> int:
    if args.driver == "franka-sim":
        given = [flag for flag in ("task", "noise") if getattr(args, flag) is not None]
        if given:
            raise InvalidArgument(f"{', '.join('--' + g for g in given)}: only with --driver pybullet "
                                  "(the franka-sim demo teaches its own pick and place, without noise)")
        return _franka(args)
    task = DemoSettings.task if args.task is None else args.task
    noise = DemoSettings.noise if args.noise is None else args.noise
    result = run_demo(DemoSettings(args.out, task, noise, args.epochs))
    marks = " ".join(f"sg{k + 1} {'ok' if ok else 'MISSED'}" for k, ok in enumerate(result.subgoals))
    print(f"subgoals    {marks}")
    print(f"task        {'SUCCESS' if result.task_success else 'FAILED'} (goal {result.outcome}"
          f"{': ' + result.reason if result.reason else ''})")
    print(f"log         {result.log}  (cascade log info {result.log})")
    print(f"plot        {result.plot}")
    print(f"took        {result.seconds:.0f} s")
    return 0 if result.task_success else 1


def _franka(args) -> int:
    from tools.demo_franka import run_franka_demo     # franky and MuJoCo load only for this driver

    result = run_franka_demo(args.out, args.epochs)
    marks = " ".join(f"sg{k + 1} {'MISSED' if d is None or d > eps else 'ok'} ({'-' if d is None else f'{1e3 * d:.1f}'} mm)"
                     for k, (d, eps) in enumerate(zip(result.subgoals, result.epsilons)))
    print(f"subgoals    {marks}")
    print(f"gripper     {'closed and opened at the taught subgoals' if result.gripper_ok else 'NOT as taught'}")
    print(f"rerun       {'every command reproduced from the log' if result.rerun_ok else 'DIVERGED from the log'}")
    print(f"skill       {'SUCCESS' if result.success else 'FAILED'} (goal {result.outcome}"
          f"{': ' + result.reason if result.reason else ''})")
    print(f"log         {result.log}  (cascade log info {result.log})")
    print(f"plot        {result.plot}")
    print(f"took        {result.seconds:.0f} s")
    return 0 if result.success else 1

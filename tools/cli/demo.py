"""cascade demo [--out DIR]: record, train, serve and execute a one-shot skill, across processes."""

from pathlib import Path

from tools.demo import DemoSettings, run_demo


def add_arguments(p):
    p.add_argument("--out", type=Path, default=DemoSettings.out, help="working directory (default cascade-demo)")
    p.add_argument("--task", default=DemoSettings.task, help="PyBullet task (default ketchup)")
    p.add_argument("--noise", type=float, default=DemoSettings.noise,
                   help="sigma of the end-effector position noise in m (default 0.01)")
    p.add_argument("--epochs", type=int, default=DemoSettings.epochs, help="training epochs (default 10000)")


def run(args) -> int:
    result = run_demo(DemoSettings(args.out, args.task, args.noise, args.epochs))
    marks = " ".join(f"sg{k + 1} {'ok' if ok else 'MISSED'}" for k, ok in enumerate(result.subgoals))
    print(f"subgoals    {marks}")
    print(f"task        {'SUCCESS' if result.task_success else 'FAILED'} (goal {result.outcome}"
          f"{': ' + result.reason if result.reason else ''})")
    print(f"log         {result.log}  (cascade log info {result.log})")
    print(f"plot        {result.plot}")
    print(f"took        {result.seconds:.0f} s")
    return 0 if result.task_success else 1

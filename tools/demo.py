"""`cascade demo`: the whole product on embedded defaults, across real processes on loopback.

1. a scripted demonstration of the task in PyBullet (recorded once, then reused);
2. `ours` trained on it and published to the demo's store;
3. `cascade serve` and `cascade sim --lockstep --noise 0.01` started as child processes on a
   free loopback port (so a service already running on 7447 is not disturbed);
4. the skill invoked through the Python client, progress printed from its goal status;
5. per-subgoal and task success (the sim's `sim/task` predicate on the physics state), the
   MCAP session log and a plot of the executed path against the demo; children stopped.

The settings are checked before anything is created. Every file appears whole or not at all
(written under a temporary name, then renamed); a run that fails or is interrupted before its
demonstration is recorded removes the folder it created.
"""

import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robots.protocol import keys
from robots.protocol import messages as m
from robots.protocol.session import ZenohSettings
from robots.pybullet_panda.disturbance import MAX_NOISE
from robots.pybullet_panda.tasks import TASKS
from service.client import Client
from skills import Cascade, TrainConfig, learn, read_demo
from skills.errors import InvalidArgument
from skills.files import check_writable, whole
from tools.cli.errors import ExpertFailed, Unavailable
from tools.cli.invoke import describe
from tools.plot_run import read_goal
from tools.plots import plot_paths
from tools.processes import free_endpoint, spawn, wait_for

ROBOT = "panda0"
READY_S = 60.0
GOAL_TIMEOUT_S = 300.0
SETTLE_S = 1.0        # robot time the arm holds still before the task is judged, as in `cascade eval`


@dataclass(frozen=True)
class DemoSettings:
    out: Path = Path("cascade-demo")
    task: str = "ketchup"
    noise: float = 0.01
    epochs: int = 10_000
    seed: int = 0

    def train_config(self) -> TrainConfig:
        return TrainConfig(epochs=self.epochs, seed=self.seed)     # ConfigError names a bad value

    def check(self) -> None:
        """InvalidArgument / ConfigError for a setting the run would fail on later."""
        if self.task not in TASKS:
            raise InvalidArgument(f"--task {self.task}: no such task; one of {', '.join(TASKS)}")
        if not 0 <= self.noise <= MAX_NOISE:      # the sim's own bound: it would refuse it after training
            raise InvalidArgument(f"--noise {self.noise}: must be from 0 to {MAX_NOISE:g} m")
        check_writable(self.out, folder=True)
        self.train_config()


@dataclass(frozen=True)
class DemoResult:
    outcome: str                 # succeeded | aborted | canceled
    reason: str
    subgoals: list               # per subgoal: reached (bool)
    task_success: bool
    log: Path | None
    plot: Path | None
    seconds: float


def record_if_missing(settings: DemoSettings, say) -> Path:
    path = settings.out / "demos" / f"{settings.task}.hdf5"
    if path.is_file():
        say(f"demo        {path} (reused)")
        return path
    from robots.pybullet_panda.expert import record_demo   # pybullet prints a banner on import

    result = record_demo(settings.task, settings.seed)
    if not result.success:
        raise ExpertFailed(f"task {settings.task} seed {settings.seed}: the scripted expert's demonstration "
                           "did not satisfy the task's success predicate; nothing written")
    path.parent.mkdir(parents=True, exist_ok=True)
    with whole(path) as partial:
        result.save(partial)
    say(f"demo        {path} recorded ({len(result.demo.positions)} frames)")
    return path


def train(settings: DemoSettings, demo_file: Path, say) -> Path:
    store, cfg = settings.out / "store", settings.train_config()
    say(f"training    {cfg.method}, {cfg.epochs} epochs")
    shown = set()

    def progress(epoch: int, losses) -> None:
        tenth = 10 * epoch // cfg.epochs
        if tenth not in shown and tenth > 0:
            shown.add(tenth)
            say(f"training    {10 * tenth:3d}%  epoch {epoch}/{cfg.epochs}  loss {float(losses.max()):.4f}")

    trained = learn.train(read_demo(demo_file), cfg, progress)
    cascade = learn.save(trained, store, settings.task, demo_file=demo_file)
    say(f"trained     {cfg.method}, {len(cascade.segments)} segments in {trained.seconds:.1f} s -> {cascade.path}")
    return store


class RobotClock:
    """The newest robot time `t` the driver reported (a subscriber on its state)."""

    def __init__(self, session):
        self.t = 0.0
        self._subscriber = session.declare_subscriber(keys.robot_key(ROBOT, keys.STATE), self._on_state)

    def _on_state(self, sample) -> None:
        self.t = max(self.t, m.decode(sample.payload.to_bytes(), m.RobotState).t)

    def close(self) -> None:
        self._subscriber.undeclare()


def task_report(client: Client, clock: RobotClock) -> m.TaskReport:
    """The sim's task predicate once the arm has held still for SETTLE_S of robot time."""
    settled_at = clock.t + SETTLE_S
    wait_for(lambda: clock.t >= settled_at, 60, 0.05, "the scene to settle")
    return client.query(keys.robot_key(ROBOT, keys.SIM_TASK), m.TaskReport)


def run_demo(settings: DemoSettings, say=print) -> DemoResult:
    started = time.monotonic()
    settings.check()
    out = settings.out
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    try:
        demo_file = record_if_missing(settings, say)
    except BaseException:                   # Ctrl-C included: no empty or half-made folder stays
        if created:
            shutil.rmtree(out, ignore_errors=True)
        raise
    store = train(settings, demo_file, say)
    endpoint, logs = free_endpoint(), out / "logs"
    serve = ("serve", "--robot", ROBOT, "--store", str(store), "--log-dir", str(logs), "--listen", endpoint)
    sim = ("sim", "--robot", ROBOT, "--task", settings.task, "--lockstep", "--noise", str(settings.noise),
           "--seed", str(settings.seed), "--connect", endpoint)
    with spawn(*serve, log=out / "serve.log"), spawn(*sim, log=out / "sim.log"), \
            Client(ZenohSettings(connect=(endpoint,))) as client:
        try:
            wait_for(lambda: client.ready(ROBOT), READY_S, 0.2, "the service and the sim driver")
        except TimeoutError:
            raise Unavailable(f"the service and the sim driver did not come up within {READY_S:g} s; "
                              f"their output is in {out / 'serve.log'} and {out / 'sim.log'}") from None
        clock = RobotClock(client.session)
        say(f"running     service + sim driver ({ROBOT}, {settings.task}, noise {settings.noise} m) on {endpoint}")
        goal = client.invoke(settings.task, ROBOT)
        reached = [False] * next(s.segments for s in client.skills(ROBOT) if s.name == settings.task)

        def progress(status: m.GoalStatus) -> None:
            for k in range(min(status.segment, len(reached))):
                reached[k] = True
            say(f"goal        {describe(status)}")

        final = client.wait(goal, GOAL_TIMEOUT_S, on_status=progress)
        if final.state == "succeeded":
            reached = [True] * len(reached)
        report = task_report(client, clock)
        clock.close()
    log = next(iter(sorted(logs.glob(f"*{goal.goal_id}*.mcap"))), None)
    plot = None
    if log is not None:
        demo, run = read_demo(demo_file), read_goal(log, goal.goal_id)
        subgoals = np.array([s.subgoal for s in Cascade.load(store / settings.task).segments])
        plot = out / "executed.png"
        with whole(plot) as partial:
            plot_paths(demo.positions, [np.array(run.estimate)], subgoals, f"{settings.task}: demo vs executed",
                       partial, label="executed (filtered estimate)", faint=np.array(run.measured))
    return DemoResult(final.state, final.reason, reached, report.success, log, plot,
                      time.monotonic() - started)


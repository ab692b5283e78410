"""`cascade demo`: the whole product on embedded defaults, across real processes on loopback.

1. a scripted demonstration of the task in PyBullet (recorded once, then reused);
2. `ours` trained on it and published to the demo's store;
3. `cascade serve` and `cascade sim --lockstep --noise 0.01` started as child processes on a
   free loopback port (so a service already running on 7447 is not disturbed);
4. the skill invoked through the Python client, progress printed from its goal status;
5. per-subgoal and task success (the sim's `sim/task` predicate on the physics state), the
   MCAP session log and a plot of the executed path against the demo; children stopped.
"""

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robots.protocol import keys
from robots.protocol import messages as m
from robots.protocol.session import ZenohSettings
from service.client import Client
from service.logfile import read_messages
from skills import Cascade, TrainConfig, learn, read_demo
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
        raise RuntimeError(f"the scripted expert failed on {settings.task}")
    path.parent.mkdir(parents=True, exist_ok=True)
    result.save(path)
    say(f"demo        {path} recorded ({len(result.demo.positions)} frames)")
    return path


def train(settings: DemoSettings, demo_file: Path, say) -> Path:
    store = settings.out / "store"
    trained = learn.train(read_demo(demo_file), TrainConfig(epochs=settings.epochs, seed=settings.seed))
    cascade = learn.save(trained, store, settings.task, demo_file=demo_file)
    say(f"trained     ours, {len(cascade.segments)} segments in {trained.seconds:.1f} s -> {cascade.path}")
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


def executed_path(log: Path) -> np.ndarray:
    """The measured end-effector positions the driver reported during the goal."""
    points = []
    for record in read_messages(log):
        if record.topic == keys.robot_key(ROBOT, keys.STATE):
            p = m.decode(record.data, m.RobotState).ee_pose.pose.position
            points.append((p.x, p.y, p.z))
    return np.array(points)


def run_demo(settings: DemoSettings, say=print) -> DemoResult:
    started = time.monotonic()
    out = settings.out
    out.mkdir(parents=True, exist_ok=True)
    demo_file = record_if_missing(settings, say)
    store = train(settings, demo_file, say)
    endpoint, logs = free_endpoint(), out / "logs"
    serve = ("serve", "--robot", ROBOT, "--store", str(store), "--log-dir", str(logs), "--listen", endpoint)
    sim = ("sim", "--robot", ROBOT, "--task", settings.task, "--lockstep", "--noise", str(settings.noise),
           "--seed", str(settings.seed), "--connect", endpoint)
    with spawn(*serve, log=out / "serve.log"), spawn(*sim, log=out / "sim.log"), \
            Client(ZenohSettings(connect=(endpoint,))) as client:
        wait_for(lambda: any(s.driver_alive and s.driver_mode == "active" for s in client.status()),
                 READY_S, 0.2, "the service and the sim driver")
        clock = RobotClock(client.session)
        say(f"running     service + sim driver ({ROBOT}, {settings.task}, noise {settings.noise} m) on {endpoint}")
        goal = client.invoke(settings.task, ROBOT)
        reached = [False] * next(s.segments for s in client.skills(ROBOT) if s.name == settings.task)

        def progress(status: m.GoalStatus) -> None:
            for k in range(min(status.segment, len(reached))):
                reached[k] = True
            say(f"goal        {status.state:9s} segment {status.segment + 1}/{status.segments} "
                f"{status.phase:8s} {100 * status.progress:5.1f}%")

        final = client.wait(goal, GOAL_TIMEOUT_S, on_status=progress)
        if final.state == "succeeded":
            reached = [True] * len(reached)
        report = task_report(client, clock)
        clock.close()
    log = next(iter(sorted(logs.glob(f"*{goal.goal_id}*.mcap"))), None)
    plot = None
    if log is not None:
        demo = read_demo(demo_file)
        path = executed_path(log)
        if len(path):
            subgoals = np.array([s.subgoal for s in Cascade.load(store / settings.task).segments])
            plot = plot_paths(demo.positions, [path], subgoals, f"{settings.task}: demo vs executed (measured)",
                              out / "executed.png")
    return DemoResult(final.state, final.reason, reached, report.success, log, plot,
                      time.monotonic() - started)


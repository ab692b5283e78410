"""`cascade demo --driver franka-sim`: the hardware swap in one command.

The same `cascade serve` as the PyBullet demo, with the Franka driver (robots/franka/, franky)
in place of the simulator driver, against franky-sim's FR3 on a loopback host:

1. `cascade franka-sim` (MuJoCo FR3, libfranka's network protocol), `cascade driver --kind
   franka` on it and `cascade serve`, as child processes on a free loopback port;
2. a demonstration taught on the arm: `cascade record --from-robot` with a scripted teacher
   (TEACH below) moves it through a pick and a place while recording its own states to MCAP;
3. `ours` trained on that MCAP and published to the demo's store;
4. the skill invoked through the Python client from where the teaching left the arm;
5. judged from the session log: every subgoal reached within the switching radius, the
   gripper closed at the pick's subgoal and opened at the place's, the log complete, and
   `replay --rerun` reproducing every command; children stopped.
"""

import contextlib
import ipaddress
import socket
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from robots.protocol import keys
from robots.protocol import messages as m
from robots.protocol.session import ZenohSettings
from service.client import Client
from service.logfile import info, read_messages
from service.rerun import rerun
from skills import Cascade, TrainConfig, learn, read_demo
from skills.errors import SkillError
from skills.files import check_writable, write_whole
from tools.cli.errors import Unavailable
from tools.cli.invoke import describe
from tools.plot_run import read_goal
from tools.plots import plot_paths
from tools.processes import free_endpoint, spawn, wait_for
from tools.teach import TeachFailed

ROBOT = "fr3"
SKILL = "fr3-pick"
READY_S = 90.0
GOAL_TIMEOUT_S = 300.0
LIBFRANKA_PORT = 1337        # franky-sim binds libfranka's fixed command port on its host
# A pick at (0.45, -0.15), a place at (0.50, 0.15), and back up: the gripper pointing down as the
# FR3 holds it at its home posture (franky-sim starts there).
TEACH = {"speed": 0.12, "waypoints": [
    {"position": [0.45, -0.15, 0.30]},
    {"position": [0.45, -0.15, 0.13], "gripper": "close", "hold_s": 0.8},
    {"position": [0.47, 0.00, 0.26]},
    {"position": [0.50, 0.15, 0.16], "gripper": "open", "hold_s": 0.8},
    {"position": [0.42, 0.05, 0.33]},
]}


@dataclass(frozen=True)
class FrankaDemoResult:
    outcome: str                 # succeeded | aborted | canceled
    reason: str
    subgoals: list               # per subgoal: the measured ee's closest approach (m) during its segment, or None
    gripper_ok: bool             # closed at the pick's subgoal, opened at the place's, as the demo did
    rerun_ok: bool
    log: Path | None
    plot: Path | None
    seconds: float

    epsilons: list = ()          # per subgoal: its switching radius (m)

    @property
    def success(self) -> bool:
        return (self.outcome == "succeeded" and self.gripper_ok and self.rerun_ok and self.log is not None
                and all(d is not None and d <= eps for d, eps in zip(self.subgoals, self.epsilons)))


def free_loopback_host() -> str:
    """A 127.0.0.x whose libfranka port is free (franky-sim's ports are fixed, so each arm takes a host)."""
    for last in range(2, 255):
        host = f"127.0.0.{last}"
        with socket.socket() as s:
            try:
                s.bind((host, LIBFRANKA_PORT))
            except OSError:
                continue
        return str(ipaddress.ip_address(host))
    raise Unavailable(f"no loopback host with port {LIBFRANKA_PORT} free for franky-sim")


def teach(out: Path, endpoint: str, say) -> Path:
    """The taught demo: reused when a whole one is there (a run stopped after teaching), else
    taught now (`record --force` replaces a broken one only once the new one is whole)."""
    script, demo = out / "teach.yaml", out / "demos" / "fr3.mcap"
    if demo.is_file() and _whole(demo):
        say(f"taught      {demo} (reused)")
        return demo
    write_whole(script, yaml.safe_dump(TEACH, sort_keys=False))
    with spawn("record", "--from-robot", ROBOT, "--script", str(script), "--out", str(demo), "--force",
               "--connect", endpoint, log=out / "record.log") as proc:
        code = proc.wait(180)
    if code != 0:
        raise TeachFailed(f"teaching on the FR3 failed (exit {code}); see {out / 'record.log'}")
    say(f"taught      {demo} ({len(TEACH['waypoints'])} waypoints, a close and an open, on the arm)")
    return demo


def _whole(recording: Path) -> bool:
    try:
        return info(recording).complete
    except SkillError:      # unreadable: taught again
        return False


def judge(log: Path, cascade: Cascade, goal_id: str) -> tuple[list, bool]:
    """Per subgoal the measured ee's closest approach to it while its segment ran (the executor
    switches on its filtered estimate, a millimetre or so behind the measurement), and whether
    each gripper command went out in the segment whose subgoal the demo acted at."""
    states, closest, grips, segment = {}, {}, [], 0
    for record in read_messages(log):
        if record.topic == keys.robot_key(ROBOT, keys.STATE):
            state = m.decode(record.data, m.RobotState)
            states[state.seq] = state.ee_pose.pose.position
        elif record.topic == keys.robot_key(ROBOT, keys.EXECUTOR_TRACE):
            trace = m.decode(record.data, m.ExecutorTrace)
            if trace.goal_id == goal_id and trace.state_seq in states:
                segment, p = trace.segment, states[trace.state_seq]
                d = float(np.linalg.norm(np.array([p.x, p.y, p.z]) - cascade.segments[segment].subgoal))
                closest[segment] = min(d, closest.get(segment, d))
        elif record.topic == keys.robot_key(ROBOT, keys.CMD_GRIPPER):
            grips.append((segment, float(np.sign(m.decode(record.data, m.GripperCommand).command))))
    distances = [closest.get(k) for k in range(len(cascade.segments))]
    # The first command only states the gripper the goal starts with; each later one is an action.
    wanted = [(k, float(np.sign(seg.gripper))) for k, seg in enumerate(cascade.segments) if seg.gripper != 0.0]
    return distances, grips[1:] == wanted


@contextlib.contextmanager
def franka_rig(out: Path, say=print):
    """franky-sim, `cascade serve` and the Franka driver as child processes; yields (client,
    endpoint, store, logs) once the driver is active. Everything stops on exit."""
    endpoint, logs, store, host = free_endpoint(), out / "logs", out / "store", free_loopback_host()
    sim_log = out / "franka-sim.log"
    serve = ("serve", "--robot", ROBOT, "--store", str(store), "--log-dir", str(logs), "--listen", endpoint)
    driver = ("driver", "--kind", "franka", "--host", host, "--realtime-config", "ignore", "--robot", ROBOT,
              "--connect", endpoint)
    with spawn("franka-sim", "--host", host, log=sim_log), spawn(*serve, log=out / "serve.log"), \
            Client(ZenohSettings(connect=(endpoint,))) as client:
        wait_for(lambda: "ready" in sim_log.read_text(), READY_S, 0.1, f"franky-sim on {host}")
        with spawn(*driver, log=out / "driver.log"):
            wait_for(lambda: client.ready(ROBOT), READY_S, 0.2, "the Franka driver")
            say(f"running     service + Franka driver ({ROBOT}) on franky-sim's FR3 at {host}, zenoh {endpoint}")
            yield client, endpoint, store, logs


def teach_and_train(client, endpoint: str, out: Path, store: Path, epochs: int, say=print) -> tuple[Cascade, Path]:
    demo_file = teach(out, endpoint, say)
    trained = learn.train(read_demo(demo_file), TrainConfig(epochs=epochs))
    cascade = learn.save(trained, store, SKILL, demo_file=demo_file)
    say(f"trained     ours, {len(cascade.segments)} segments in {trained.seconds:.1f} s -> {cascade.path}")
    wait_for(lambda: any(s.name == SKILL for s in client.skills(ROBOT)), 30, 0.2, "the new skill")
    return cascade, demo_file


def goal_log(logs: Path, goal_id: str) -> Path | None:
    log = next(iter(sorted(logs.glob(f"*{goal_id}*.mcap"))), None)
    if log is not None:
        wait_for(lambda: info(log).complete, 10, 0.1, "the goal's log to close")
    return log


def run_franka_demo(out: Path, epochs: int, say=print) -> FrankaDemoResult:
    started = time.monotonic()
    check_writable(out, "--out", folder=True)     # both before franky-sim, the service and a teach start
    TrainConfig(epochs=epochs)
    out.mkdir(parents=True, exist_ok=True)
    with franka_rig(out, say) as (client, endpoint, store, logs):
        cascade, demo_file = teach_and_train(client, endpoint, out, store, epochs, say)
        goal = client.invoke(SKILL, ROBOT)

        def progress(status: m.GoalStatus) -> None:
            say(f"goal        {describe(status)}")

        final = client.wait(goal, GOAL_TIMEOUT_S, on_status=progress)
        log = goal_log(logs, goal.goal_id)
    epsilons = [s.epsilon for s in cascade.segments]
    if log is None:
        return FrankaDemoResult(final.state, final.reason, [None] * len(epsilons), False, False, None, None,
                                time.monotonic() - started, epsilons)
    distances, gripper_ok = judge(log, cascade, goal.goal_id)
    run = read_goal(log, goal.goal_id)
    plot = plot_paths(read_demo(demo_file).positions, [np.array(run.estimate)],
                      np.array([s.subgoal for s in cascade.segments]), "FR3 (franky-sim): taught demo vs executed",
                      out / "executed.png", label="executed (filtered estimate)", faint=np.array(run.measured))
    return FrankaDemoResult(final.state, final.reason, distances, gripper_ok, rerun(log, store, goal.goal_id).matches,
                            log, plot, time.monotonic() - started, epsilons)

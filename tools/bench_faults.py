"""Faults and a soak with real processes on loopback (issue 11): how fast each watchdog acts.

This process is the Zenoh router (the hub, as `cascade router` would be); `cascade serve` and
realtime `cascade driver --kind mock` processes connect to it, so that either side can be
killed and restarted while this process keeps watching the other (the driver's states after
the service is gone, the goal's status after the driver is).

faults  per case, `repeats` times, median and range (ms), the driver at `rate_hz` (20 Hz; at
        1 kHz the state timeout is its 20 ms floor):
        driver_kill9   kill -9 of the driver mid-goal -> the goal's `aborted` status at the client
                       (the service sees the liveliness token go)
        driver_sigstop SIGSTOP of the driver mid-goal -> `aborted` at the client (the state
                       timeout: 2 driver periods, checked every 20 ms)
        service_kill9  kill -9 of the service mid-goal, the arm moving -> the first state whose
                       joint velocities are all 0 (the command's 0.2 s TTL, then the driver's ramp)
        service_sigterm SIGTERM of the service mid-goal -> the arm at rest (the service stops it
                       on its way out), its exit, and whether the goal's log file is complete
soak    goals back to back on every robot, half of them canceled after a few seconds; every
        `kill_every_s` a driver killed (kill -9) mid-goal and restarted, the last robot's spared;
        every goal's outcome and reason code, the service's memory and open files after a warm-up
        goal and at the end, log files vs goals.
"""

import collections
import contextlib
import os
import random
import re
import signal
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import yaml

from robots.errors import ProtocolError
from robots.protocol import keys
from robots.protocol import messages as m
from robots.protocol.session import ZenohSettings, open_session
from service.client import Client, ServiceError
from service.logfile import info
from skills import TrainConfig, learn, read_demo
from skills.demo_io import example_demo_path
from tools.processes import free_endpoint, spawn, wait_for

SKILL = "pick"
READY_S = 60.0          # a process start on a busy 2-core machine: imports, Zenoh, first state


def summary(seconds: list[float]) -> dict:
    """n, median, min and max in ms of one case's measurements (None when there are none)."""
    ms = np.asarray(seconds, dtype=float) * 1e3
    if not len(ms):
        return {"n": 0, "median_ms": None, "min_ms": None, "max_ms": None}
    return {"n": len(ms), "median_ms": round(float(np.median(ms)), 1), "min_ms": round(float(ms.min()), 1),
            "max_ms": round(float(ms.max()), 1)}


def reason_code(status: m.GoalStatus) -> str:
    """`succeeded`, `canceled`, `aborted:<CODE>` (the reason's leading code), or `aborted:(no reason)`."""
    if status.state != "aborted":
        return status.state
    code = status.reason.partition(":")[0].strip()
    return f"aborted:{code if code.isupper() else status.reason[:40] or '(no reason)'}"


class Rig:
    """The hub, a trained store, the service and drivers (started and killed at will), a client,
    and every state each driver publishes with its arrival time."""

    def __init__(self, stack: contextlib.ExitStack, robots: list[str], rate_hz: float = 20.0):
        self.stack, self.robots, self.rate_hz = stack, robots, rate_hz
        self.tmp = Path(stack.enter_context(tempfile.TemporaryDirectory()))
        learn.save(learn.train(read_demo(example_demo_path()), TrainConfig(epochs=300)), self.tmp / "store", SKILL)
        self.logs = self.tmp / "logs"
        self.config = self.tmp / "service.yaml"
        self.config.write_text(yaml.safe_dump({"robots": robots, "store": str(self.tmp / "store"),
                                               "log": {"dir": str(self.logs)}}))
        self.hub = free_endpoint()
        self.router = stack.enter_context(open_session(ZenohSettings("router", listen=(self.hub,))))
        self.client = stack.enter_context(Client(ZenohSettings(connect=(self.hub,))))
        self._lock = threading.Lock()
        self.states = {r: collections.deque(maxlen=2000) for r in robots}   # (perf_counter s, RobotState)
        for r in robots:
            stack.callback(self.router.declare_subscriber(keys.robot_key(r, keys.STATE), self._on_state(r)).undeclare)
        self.outputs: list[Path] = []
        self.serve = None

    def _on_state(self, robot: str):
        def handler(sample):
            arrived = time.perf_counter()
            try:
                state = m.decode(sample.payload.to_bytes(), m.RobotState)
            except ProtocolError:       # not the driver's (bench fuzz publishes such states)
                return
            with self._lock:
                self.states[robot].append((arrived, state))
        return handler

    def _spawn(self, name: str, *args: str):
        output = self.tmp / f"{name}-{len(self.outputs)}.log"
        self.outputs.append(output)
        return self.stack.enter_context(spawn(*args, log=output))

    def start_service(self):
        self.serve = self._spawn("serve", "serve", "--config", str(self.config), "--connect", self.hub)
        return self.serve

    def start_driver(self, robot: str):
        return self._spawn(f"driver-{robot}", "driver", "--kind", "mock", "--robot", robot, "--realtime",
                           "--rate", f"{self.rate_hz:g}", "--connect", self.hub)

    def status(self, robot: str) -> m.ServiceStatus | None:
        try:
            return next((s for s in self.client.status() if s.robot == robot), None)
        except ServiceError:
            return None

    def driver_status(self, robot: str) -> m.DriverStatus:
        def ask():
            try:
                return self.client.query(keys.robot_key(robot, keys.DRIVER_MODE), m.DriverStatus)
            except ServiceError:
                return None      # not up yet
        return wait_for(ask, READY_S, 0.1, f"the driver of {robot} to answer")

    def last_state(self, robot: str):
        with self._lock:
            return self.states[robot][-1] if self.states[robot] else (0.0, None)

    def states_since(self, robot: str, since: float) -> list:
        with self._lock:
            return [(t, s) for t, s in self.states[robot] if t > since]

    def wait_ready(self, robot: str, since: float) -> None:
        """The service sees the driver ready (alive, described, active), and the driver has
        published since `since` (a status from before a restart still says `ready`)."""
        def ready():
            s = self.status(robot)
            return s is not None and s.ready and s.state == "idle" \
                and self.last_state(robot)[0] > since
        wait_for(ready, READY_S, 0.05, f"the service and the driver of {robot}")

    def invoke_running(self, robot: str, delay_s: float):
        """Invoke the skill, wait until it runs, then `delay_s` more; the goal handle."""
        goal = self.client.invoke(SKILL, robot)
        wait_for(lambda: getattr(self.status(robot), "state", "") == "running", 20, 0.02, "the goal to run")
        time.sleep(delay_s)
        return goal

    def moving(self, robot: str) -> bool:
        state = self.last_state(robot)[1]
        return state is not None and max(abs(v) for v in state.joints.velocity) > 1e-3

    def at_rest_after(self, robot: str, since: float, timeout: float = 10.0) -> float:
        """Seconds from `since` to the arrival of the first state with every joint velocity 0."""
        def rest():
            return next((t for t, s in self.states_since(robot, since) if not any(s.joints.velocity)), None)
        return wait_for(rest, timeout, 0.005, f"{robot}'s arm at rest") - since

    def tracebacks(self) -> dict[str, int]:
        """The exception that ended each traceback in the processes' output, and how often."""
        found = collections.Counter()
        for path in self.outputs:
            lines = path.read_text(errors="replace").splitlines() if path.exists() else []
            for i, line in enumerate(lines):
                if line.startswith("Traceback"):
                    last = next((x for x in lines[i + 1:] if x and not x.startswith(" ")), "?")
                    found[f"{path.name.rsplit('-', 1)[0]}: {last[:150]}"] += 1
        return dict(found)


def _driver_fault(rig: Rig, robot: str, sig: int, rng: random.Random) -> tuple[float, str]:
    started = time.perf_counter()
    driver = rig.start_driver(robot)
    rig.wait_ready(robot, started)
    goal = rig.invoke_running(robot, rng.uniform(0.2, 1.0))
    hit = time.perf_counter()
    os.kill(driver.pid, sig)
    try:
        final = rig.client.wait(goal, 30)
        took = time.perf_counter() - hit
    finally:
        os.kill(driver.pid, signal.SIGKILL)     # a stopped process dies of it too
        driver.wait()
    return took, reason_code(final)


def _service_fault(rig: Rig, robot: str, sig: int, rng: random.Random) -> dict:
    started = time.perf_counter()
    serve = rig.start_service()
    rig.wait_ready(robot, started)
    goal = rig.invoke_running(robot, rng.uniform(0.2, 1.0))
    wait_for(lambda: rig.moving(robot), 20, 0.01, "the arm to move")
    exited = []
    waiter = threading.Thread(target=lambda: exited.append((serve.wait(), time.perf_counter())), daemon=True)
    hit = time.perf_counter()
    serve.send_signal(sig)
    waiter.start()
    rest = rig.at_rest_after(robot, hit)
    waiter.join(30)
    if not exited:      # a finding, not a crash of the benchmark: the service outlived the signal
        serve.kill()
        serve.wait()
        return {"rest": rest, "exit": None, "code": f"still running 30 s after signal {sig}; killed",
                "complete": False}
    code, exit_time = exited[0]
    logs = list(rig.logs.glob(f"*_{goal.goal_id}.mcap"))
    complete = bool(logs) and info(logs[0]).complete
    return {"rest": rest, "exit": exit_time - hit, "code": code, "complete": complete}


def bench_faults(repeats: int = 10, rate_hz: float = 20.0, robot: str = "panda0", seed: int = 0) -> dict:
    rng = random.Random(seed)
    result = {"repeats": repeats, "driver_rate_hz": rate_hz}
    with contextlib.ExitStack() as stack:
        rig = Rig(stack, [robot], rate_hz)
        rig.start_service()
        for case, sig in (("driver_kill9", signal.SIGKILL), ("driver_sigstop", signal.SIGSTOP)):
            runs = [_driver_fault(rig, robot, sig, rng) for _ in range(repeats)]
            result[f"{case}_outcomes"] = dict(collections.Counter(code for _, code in runs))
            result[f"{case}_to_aborted"] = summary([t for t, code in runs if code == "aborted:DRIVER_UNAVAILABLE"])
        # The driver stays; the service is killed and started again for each run.
        rig.serve.kill()
        rig.serve.wait()
        rig.start_driver(robot)
        for case, sig in (("service_kill9", signal.SIGKILL), ("service_sigterm", signal.SIGTERM)):
            refused = collections.Counter(rig.driver_status(robot).refused)
            runs = [_service_fault(rig, robot, sig, rng) for _ in range(repeats)]
            # A stop command the driver refused leaves the arm on the last command until its TTL.
            result[f"{case}_commands_refused_by_driver"] = dict(collections.Counter(
                rig.driver_status(robot).refused) - refused)
            result[f"{case}_to_arm_at_rest"] = summary([r["rest"] for r in runs])
            result[f"{case}_to_exit"] = summary([r["exit"] for r in runs if r["exit"] is not None])
            result[f"{case}_exit_codes"] = dict(collections.Counter(r["code"] for r in runs))
            result[f"{case}_goal_logs_complete"] = f"{sum(r['complete'] for r in runs)} of {repeats}"
        result["tracebacks_in_process_output"] = rig.tracebacks()
    return result


# -- soak ---------------------------------------------------------------------------------------

def _process_usage(pid: int) -> tuple[int, int]:
    """(VmRSS in KiB, open file descriptors) of a live process, from /proc."""
    rss = next(int(line.split()[1]) for line in Path(f"/proc/{pid}/status").read_text().splitlines()
               if line.startswith("VmRSS:"))
    return rss, len(os.listdir(f"/proc/{pid}/fd"))


class _GoalLoop(threading.Thread):
    """Goals back to back on one robot until `stop`, a share of them canceled after a few seconds
    (a goal of the example skill takes ~1 min at 20 Hz); every outcome counted by reason code."""

    def __init__(self, rig: Rig, robot: str, stop: threading.Event, cancel_share: float, seed: int):
        super().__init__(name=f"goals-{robot}", daemon=True)
        self.rig, self.robot, self.stop, self.cancel_share = rig, robot, stop, cancel_share
        self.rng = random.Random(seed)
        self.outcomes: collections.Counter = collections.Counter()
        self.reasons: collections.Counter = collections.Counter()    # abort reasons, numbers masked
        self.refusals: collections.Counter = collections.Counter()   # invokes refused (a driver restarting)
        self.goals: list[str] = []
        self.current = None                  # the goal running now, if any
        self.running = threading.Event()     # ... and it has started to run

    def cancel(self, goal) -> None:
        try:
            self.rig.client.cancel(goal)
        except ServiceError:
            pass                             # it had ended already

    def run(self) -> None:
        while not self.stop.is_set():
            try:
                goal = self.rig.client.invoke(SKILL, self.robot)
            except ServiceError as e:
                self.refusals[e.code] += 1
                time.sleep(0.1)
                continue
            self.goals.append(goal.goal_id)
            self.current = goal
            if self.rng.random() < self.cancel_share:
                threading.Timer(self.rng.uniform(1.0, 8.0), self.cancel, (goal,)).start()
            try:
                final = self.rig.client.wait(goal, 300, on_status=lambda s: s.state == "running" and self.running.set())
                self.outcomes[reason_code(final)] += 1
                if final.state == "aborted":
                    self.reasons[re.sub(r"\d+(\.\d+)?", "N", final.reason)[:100]] += 1
            except ServiceError as e:     # no end state: the outcome the soak must never see
                self.outcomes[f"undefined:{e.code}"] += 1
            self.current = None
            self.running.clear()


def _warm_up(rig: Rig, robots: list[str]) -> None:
    """A few seconds of a goal on every robot, canceled: what a goal sets up is set up once."""
    goals = [rig.client.invoke(SKILL, r) for r in robots]
    time.sleep(3.0)
    for goal in goals:
        rig.client.cancel(goal)
        rig.client.wait(goal, 30)


def bench_soak(robots: int = 2, minutes: float = 2.0, kill_every_s: float = 20.0, cancel_share: float = 0.5,
               seed: int = 0) -> dict:
    rng = random.Random(seed)
    ids = [f"soak{i}" for i in range(robots)]
    with contextlib.ExitStack() as stack:
        rig = Rig(stack, ids)
        started = time.perf_counter()
        serve = rig.start_service()
        drivers = {r: rig.start_driver(r) for r in ids}
        for r in ids:
            rig.wait_ready(r, started)
        _warm_up(rig, ids)
        time.sleep(1.0)     # the per-goal files close after a grace period
        rss0, fds0 = _process_usage(serve.pid)
        files0 = len(list(rig.logs.glob("*.mcap")))
        stop = threading.Event()
        loops = {r: _GoalLoop(rig, r, stop, cancel_share, seed + i) for i, r in enumerate(ids)}
        for loop in loops.values():
            loop.start()
        # The last robot's driver is left alone (with more than one robot): its goals run to their
        # end beside the restarts (a goal takes ~1 min, a driver is killed every ~20 s).
        victims, kills, end = ids[:-1] or ids, 0, time.monotonic() + minutes * 60
        while time.monotonic() + kill_every_s < end:
            time.sleep(kill_every_s * rng.uniform(0.75, 1.25))
            robot = victims[kills % len(victims)]
            if not loops[robot].running.wait(30):
                continue
            time.sleep(rng.uniform(0.0, 1.0))
            os.kill(drivers[robot].pid, signal.SIGKILL)
            drivers[robot].wait()
            drivers[robot] = rig.start_driver(robot)
            kills += 1
        time.sleep(max(0.0, end - time.monotonic()))
        stop.set()
        for loop in loops.values():
            if loop.current is not None:
                loop.cancel(loop.current)
            loop.join(60)
        time.sleep(1.0)
        rss1, fds1 = _process_usage(serve.pid)
        logs = list(rig.logs.glob("*.mcap"))
        total = lambda name: sum((getattr(loop, name) for loop in loops.values()), collections.Counter())  # noqa: E731
        outcomes, goals = total("outcomes"), sum(len(loop.goals) for loop in loops.values())
        return {"robots": robots, "minutes": minutes, "driver_kills": kills, "goals": goals,
                "outcomes": dict(sorted(outcomes.items())), "abort_reasons": dict(total("reasons")),
                "undefined_outcomes": sum(n for k, n in outcomes.items() if k.startswith("undefined")),
                "invokes_refused": dict(total("refusals")),
                "service_rss_kib_after_warm_up_and_end": (rss0, rss1),
                "service_fds_after_warm_up_and_end": (fds0, fds1),
                "log_files_new_vs_goals": (len(logs) - files0, goals),
                "log_files_incomplete": sum(not info(p).complete for p in logs),
                "service_alive": serve.poll() is None, "tracebacks_in_process_output": rig.tracebacks()}

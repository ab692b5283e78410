"""`cascade bench franka`: the service with the Franka driver on franky-sim's FR3, measured.

The rig of `cascade demo --driver franka-sim` (franky-sim, `cascade serve`, `cascade driver
--kind franka` at 50 Hz, real processes on loopback). A demonstration is taught on the arm and
trained once; then each trial moves the arm to a start drawn uniformly in a 20 cm box around the
first taught waypoint (seeded by TRIAL_SEED, drawn for this benchmark and never used while the
demo or the controller were developed) and invokes the skill:

- success: the goal succeeded, every subgoal's closest measured approach within its switching
  radius, the gripper closed and opened at the taught subgoals (tools/demo_franka.judge);
- round trip: a third session on the same host hears each state and the command answering it
  (`state_seq`); the time between them is the service's whole turn (two Zenoh hops, the state
  checks, the executor step, the publish), at the driver's rate;
- the state rate the driver kept while the service ran goals (states per wall second);
- the driver's own calls, in this process against a franky-sim of their own: how long
  connecting takes, and a `write` (franky's asynchronous `move`) and a `read` at 50 Hz, and the
  hand's width read on its thread. The integration tests check only that a write never waits
  out its motion's hold; the figures are here.
"""

import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import yaml

from robots.driver import OPEN
from robots.franka.config import FrankaConfig
from robots.franka.driver import FrankaDriver
from robots.protocol import keys
from robots.protocol import messages as m
from service.client import ServiceError
from tools.demo_franka import (READY_S, ROBOT, SKILL, TEACH, franka_rig, free_loopback_host, goal_log, judge,
                               teach_and_train)
from tools.processes import spawn, wait_for

TRIAL_SEED = 20261218
DRIVER_CALL_PERIODS = 250   # 5 s at 50 Hz
GOAL_WAIT_S = 120.0         # wall clock; franky-sim's robot time runs slower than it on a loaded host
START_BOX_M = 0.10          # half-width of the start box around the first taught waypoint


class RoundTrips:
    """State arrival -> answering command arrival, per state seq, heard by a third session."""

    def __init__(self, session):
        self._lock = threading.Lock()
        self.recording = False          # only during goals: the teacher moving the arm answers states too
        self.states: dict[int, int] = {}
        self.answers: dict[int, int] = {}
        self._subs = [session.declare_subscriber(keys.robot_key(ROBOT, keys.STATE), self._on_state),
                      session.declare_subscriber(keys.robot_key(ROBOT, keys.CMD_JOINT_VELOCITY), self._on_command)]

    def _on_state(self, sample) -> None:
        now = time.perf_counter_ns()
        seq = m.decode(sample.payload.to_bytes(), m.RobotState).seq
        with self._lock:
            if self.recording:
                self.states[seq] = now

    def _on_command(self, sample) -> None:
        now = time.perf_counter_ns()
        command = m.decode(sample.payload.to_bytes(), m.JointVelocityCommand)
        with self._lock:
            if self.recording:
                self.answers.setdefault(command.state_seq, now)

    def microseconds(self) -> np.ndarray:
        with self._lock:
            return np.array([(self.answers[s] - t) / 1e3 for s, t in self.states.items() if s in self.answers])

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()


def move_to(start, out: Path, endpoint: str, n: int) -> None:
    """The arm to `start` through the scripted teacher (a recording thrown away)."""
    script = out / f"start-{n}.yaml"
    script.write_text(yaml.safe_dump({"speed": 0.15, "waypoints": [{"position": [float(v) for v in start]}]}))
    with spawn("record", "--from-robot", ROBOT, "--script", str(script), "--out", str(out / f"start-{n}.mcap"),
               "--force", "--connect", endpoint, log=out / f"start-{n}.log") as proc:
        if proc.wait(120) != 0:
            raise RuntimeError(f"moving the arm to the start {start} failed; see {out / f'start-{n}.log'}")


def _p50_p99_us(seconds: list[float]) -> str:
    p50, p99 = (round(1e6 * float(v)) for v in np.percentile(seconds, [50, 99]))
    return f"{p50} / {p99}"


def driver_calls(out: Path, host: str | None = None) -> dict:
    """The Franka driver's calls in this process, against a franky-sim process of their own."""
    host, sim_log = host or free_loopback_host(), out / "driver-calls-sim.log"
    with spawn("franka-sim", "--host", host, log=sim_log):
        wait_for(lambda: "ready" in sim_log.read_text(), READY_S, 0.1, f"franky-sim on {host}")
        driver = FrankaDriver(FrankaConfig(host=host, realtime_config="ignore"))
        writes, reads = [], []
        try:
            if not (driver.configure().ok and driver.activate().ok):
                raise RuntimeError(f"the Franka driver on franky-sim at {host} did not activate: {driver.fault}")
            period = 1.0 / driver.description.rate_hz
            qdot = np.zeros(driver.description.n_joints)
            for k in range(DRIVER_CALL_PERIODS):
                qdot[-1] = 0.3 * np.sin(2 * np.pi * k / 100)          # joint 7, ±0.1 rad about its start
                t0 = time.perf_counter()
                driver.write(qdot, OPEN)
                t1 = time.perf_counter()
                driver.read()
                writes.append(t1 - t0)
                reads.append(time.perf_counter() - t1)
                time.sleep(max(0.0, period - (time.perf_counter() - t0)))
            hand = driver.hand_read_s()
            driver.deactivate()
        finally:
            driver.close()
    return {"driver connect s": round(driver.connect_s, 2),
            "driver write us p50 / p99": _p50_p99_us(writes),
            "driver read us p50 / p99": _p50_p99_us(reads),
            "hand width read ms p50 (its thread)": round(1e3 * float(np.median(hand)), 2) if hand else "no hand",
            "driver calls measured": len(writes)}


def bench_franka(trials: int = 10, epochs: int = 10_000) -> dict:
    rng = np.random.default_rng(TRIAL_SEED)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        calls = driver_calls(out)
        with franka_rig(out, say=lambda _: None) as (client, endpoint, store, logs):
            cascade, _ = teach_and_train(client, endpoint, out, store, epochs, say=lambda _: None)
            demo_start = np.array(TEACH["waypoints"][0]["position"])
            trips, results, seconds, states, failures = RoundTrips(client.session), [], [], 0, []
            try:
                for n in range(trials):
                    start = demo_start + rng.uniform(-START_BOX_M, START_BOX_M, 3)
                    move_to(start, out, endpoint, n)
                    before, began = len(trips.states), time.monotonic()
                    trips.recording = True
                    goal = client.invoke(SKILL, ROBOT)
                    try:
                        final = client.wait(goal, GOAL_WAIT_S)
                    except ServiceError as e:    # a goal still running: cancel it, count it failed
                        if e.code != "TIMEOUT":
                            raise
                        client.cancel(goal.goal_id)
                        final = client.wait(goal, 30)
                        final.reason = f"still running after {GOAL_WAIT_S} s wall clock: canceled"
                    trips.recording = False
                    seconds.append(time.monotonic() - began)
                    states += len(trips.states) - before
                    log = goal_log(logs, goal.goal_id)
                    distances, gripper_ok = judge(log, cascade, goal.goal_id) if log else ([None], False)
                    ok = (final.state == "succeeded" and gripper_ok
                          and all(d is not None and d <= s.epsilon for d, s in zip(distances, cascade.segments)))
                    results.append(ok)
                    if not ok:
                        closest = ", ".join("-" if d is None else f"{1e3 * d:.1f}" for d in distances)
                        failures.append(f"trial {n} from {np.round(start, 3).tolist()}: goal {final.state} "
                                        f"{final.reason!r}, closest approach {closest} mm, gripper "
                                        f"{'as taught' if gripper_ok else 'NOT as taught'}")
                round_trip = trips.microseconds()
            finally:
                trips.close()
    return {"trials (held-out starts, seed %d)" % TRIAL_SEED: trials,
            "success": f"{sum(results)}/{trials} ({100 * sum(results) / trials:.0f} %)",
            "goal duration s (median)": round(float(np.median(seconds)), 1),
            "driver rate during goals (states/s)": round(states / sum(seconds), 1),
            "round trip state->command us p50": round(float(np.percentile(round_trip, 50))),
            "round trip state->command us p99": round(float(np.percentile(round_trip, 99))),
            "round trips measured": len(round_trip),
            **calls,
            "failures": "; ".join(failures) or "none"}

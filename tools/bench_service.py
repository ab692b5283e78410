"""Service benchmarks across real processes: `cascade serve` as a child, this process as the drivers.

round trip  one robot, states at 1 kHz for 60 s: time from publishing state seq n to receiving
            the service's JointVelocityCommand answering n (executor step, publish, logging and
            two Zenoh hops included). Goal: p99 <= 1 ms. Measured twice in one run: with the
            service's default control thread (sleeps between states) and busy-polling, pinned
            to the last CPU (`control: {busy_poll: true, cpu: N}`).
robots      8 robots on one service, 100 Hz each, their ticks spread over the period as
            independent machines' are: the same round trip per robot, and the service's own tick
            (one state's handling, from service/status). Goal: p99 tick <= 2 ms.
Both also report how many states the service dropped because a newer one had arrived.
log stall   in-process: the control path's logging call (Journal.record_many of one step's
            state, command and trace) at 1 kHz, with a healthy disk and with every flush of the
            log file stalling 0.5 s; and, for comparison, the same records written straight into
            a Recorder whose flusher stalls, which is what the control path did before the
            journal's writer thread (issue 11, item 12: a 499 ms stall).

The emulated drivers hold the arm still at the rest posture, so the goal runs for the whole
measurement (segment timeout raised in the service's config); every state still goes through the
full executor step and per-goal MCAP logging.
"""

import io
import os
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import yaml

from robots.driver import Reading
from robots.kinematics import ArmModel
from robots.mock.config import MockConfig
from robots.mock.driver import MockDriver
from robots.protocol.description import declare_info, robot_state
from robots.protocol import keys
from robots.protocol import messages as m
from robots.protocol.session import ZenohSettings, open_session, put
from service.client import Client
from service.config import LogPolicy
from service.journal import Journal
from service.recorder import Recorder, create_new
from skills import TrainConfig, learn, read_demo
from skills.demo_io import example_demo_path
from tools.cli.lifecycle import tune_for_latency
from tools.processes import free_endpoint, spawn, wait_for


def resting_state(model: ArmModel, seq: int, t: float) -> m.RobotState:
    """What a driver at rest in `model`'s rest pose, gripper open, publishes: a fake robot's state."""
    position, quaternion = model.fk(model.q_rest)
    reading = Reading(t, model.q_rest, np.zeros(model.nq), position, quaternion, MockConfig.gripper_open)
    return robot_state(reading, model.joint_names, seq, "active")


def round_trips(robots: int, rate_hz: float, seconds: float, warmup_s: float = 2.0,
                control: dict | None = None) -> dict:
    """Per-state round trip (µs) of `robots` emulated drivers at `rate_hz` each; `control`: the
    service config's control section."""
    ids = [f"bench{i}" for i in range(robots)]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        learn.save(learn.train(read_demo(example_demo_path()), TrainConfig(epochs=300)), tmp / "store", "bench")
        config = {"robots": ids, "store": str(tmp / "store"), "log": {"dir": str(tmp / "logs")},
                  "limits": {"segment_timeout_min_s": 1e9, "state_timeout_s": 5.0}, "control": control or {}}
        (tmp / "service.yaml").write_text(yaml.safe_dump(config))
        endpoint = free_endpoint()
        with spawn("serve", "--config", str(tmp / "service.yaml"), "--listen", endpoint, log=tmp / "serve.log"), \
                open_session(ZenohSettings(connect=(endpoint,))) as session, \
                Client(ZenohSettings(connect=(endpoint,))) as client:
            return _measure(session, client, ids, rate_hz, seconds, warmup_s)


def _measure(session, client, ids, rate_hz, seconds, warmup_s) -> dict:
    tune_for_latency()   # this process plays the drivers: tuned as `cascade sim` / `driver` are
    model = ArmModel.panda()
    sent = {r: {} for r in ids}
    received = {r: {} for r in ids}
    lock = threading.Lock()

    def on_command(robot):
        def handler(sample):
            now = time.perf_counter_ns()
            command = m.decode(sample.payload.to_bytes(), m.JointVelocityCommand)
            with lock:
                received[robot][command.state_seq] = now
        return handler

    description = MockDriver().description
    entities = [declare_info(session, r, description) for r in ids]
    entities += [session.liveliness().declare_token(keys.robot_key(r, keys.DRIVER_ALIVE)) for r in ids]
    entities += [session.declare_subscriber(keys.robot_key(r, keys.CMD_JOINT_VELOCITY), on_command(r)) for r in ids]
    publishers = {r: session.declare_publisher(keys.robot_key(r, keys.STATE), express=True) for r in ids}
    states = {r: resting_state(model, 0, 0.0) for r in ids}

    def publish(r: str, seq: int, t: float) -> None:
        state = states[r]
        state.seq, state.t = seq, t
        with lock:
            sent[r][seq] = time.perf_counter_ns()
        put(publishers[r], state)

    def publish_all(seq: int, t: float) -> None:
        for r in ids:
            publish(r, seq, t)

    def ready() -> bool:
        publish_all(0, 0.0)        # the service learns the drivers' mode from their states
        return sum(s.ready for s in client.status()) == len(ids)

    wait_for(ready, 60, 0.1, "the service to see the emulated drivers")
    for r in ids:
        client.invoke("bench", r)
    # Robots are independent machines: their ticks are spread over the period, not in lockstep.
    period = 1.0 / rate_hz
    slot = period / len(ids)
    total = int((seconds + warmup_s) * rate_hz)
    first_measured = int(warmup_s * rate_hz)
    start = time.perf_counter()
    for n in range(1, total + 1):
        for i, r in enumerate(ids):
            delay = start + n * period + i * slot - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            publish(r, n, n * period)
    time.sleep(0.2)
    service_side = client.status()
    for entity in entities:
        entity.undeclare()
    latencies = [(received[r][n] - sent[r][n]) / 1e3 for r in ids for n in range(first_measured, total + 1)
                 if n in received[r]]
    expected = len(ids) * (total - first_measured + 1)
    a = np.array(latencies)
    return {"robots": len(ids), "rate_hz": rate_hz, "seconds": seconds, "states": expected,
            "answered": len(a), "round_trip_p50_us": float(np.percentile(a, 50)),
            "round_trip_p99_us": float(np.percentile(a, 99)), "round_trip_max_us": float(a.max()),
            "service_tick_p50_us": max(s.tick_us_p50 for s in service_side),
            "service_tick_p99_us": max(s.tick_us_p99 for s in service_side),
            "dropped": sum(s.dropped for s in service_side)}


def bench_round_trip(seconds: float = 60.0) -> dict:
    cpu = max(os.sched_getaffinity(0))
    result = {"rate_hz": 1000.0, "seconds": seconds}
    for mode, control in (("sleep", None), (f"busy_poll_cpu{cpu}", {"busy_poll": True, "cpu": cpu})):
        measured = round_trips(1, 1000.0, seconds, control=control)
        result.update({f"{mode}_{k}": v for k, v in measured.items() if k not in ("robots", "rate_hz", "seconds")})
    return result


def bench_robots(seconds: float = 30.0) -> dict:
    return round_trips(8, 100.0, seconds)


class _StallingFile(io.BufferedWriter):
    """A log file on a disk that hangs for `stall_s` on every flush."""

    def __init__(self, path, stall_s: float):
        super().__init__(io.FileIO(path, "xb"))
        self.stall_s = stall_s

    def flush(self):
        time.sleep(self.stall_s)
        super().flush()


def _step_records(model: ArmModel, n: int) -> list:
    """One control step's records, with the service's payloads: the state, the command, the trace."""
    robot = "bench0"
    command = m.JointVelocityCommand(timestamp=m.now(), seq=n, velocity=[0.01] * model.nq, ttl_s=0.2, state_seq=n)
    trace = m.ExecutorTrace(timestamp=m.now(), seq=n, goal_id="bench", state_seq=n, t=n * 1e-3, segment=0,
                            phase="approach", estimate=[0.4, 0.0, 0.3], ee_velocity=[0.0] * 3, qdot=[0.01] * model.nq,
                            gripper=-1.0)
    now = time.time_ns()
    return [(keys.robot_key(robot, topic), m.schema_name(type(msg)), m.encode(msg), now)
            for topic, msg in ((keys.STATE, resting_state(model, n, n * 1e-3)), (keys.CMD_JOINT_VELOCITY, command),
                               (keys.EXECUTOR_TRACE, trace))]


def _paced(call, steps: int, rate_hz: float) -> np.ndarray:
    """µs that `call(n)` took, for n in range(steps), started every 1/rate_hz s (late ones at once)."""
    took = np.empty(steps)
    start = time.perf_counter()
    for n in range(steps):
        delay = start + n / rate_hz - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        began = time.perf_counter_ns()
        call(n)
        took[n] = (time.perf_counter_ns() - began) / 1e3
    return took


def _summary(name: str, took: np.ndarray) -> dict:
    """Median, p99, max, and the calls over 1 ms (a stall hits few calls, each for long)."""
    return {f"{name}_p50_us": float(np.percentile(took, 50)), f"{name}_p99_us": float(np.percentile(took, 99)),
            f"{name}_max_us": float(took.max()), f"{name}_over_1ms": int((took > 1000).sum())}


def bench_log_stall(steps: int = 3000, rate_hz: float = 1000.0, stall_s: float = 0.5) -> dict:
    model = ArmModel.panda()
    records = [_step_records(model, n) for n in range(steps)]
    result = {"steps": steps, "rate_hz": rate_hz, "stall_s": stall_s, "records_per_step": len(records[0])}
    with tempfile.TemporaryDirectory() as tmp, open_session(ZenohSettings("peer")) as session:
        for name, stall, queue in (("healthy", 0.0, None), ("stalled", stall_s, None),
                                   ("stalled_queue_1000", stall_s, 1000)):
            policy = LogPolicy(dir=str(Path(tmp) / name), per="run", **({"queue": queue} if queue else {}))
            opener = (lambda path, s=stall: _StallingFile(path, s)) if stall else create_new
            journal = Journal(session, ["bench0"], policy, opener=opener)
            try:
                took = _paced(lambda n: journal.record_many("bench0", records[n]), steps, rate_hz)
                result |= _summary(f"journal_{name}", took)
                result[f"journal_{name}_dropped_records"] = journal.health("bench0")[1]
            finally:
                journal.close()
        for name, stall in (("healthy", 0.0), ("stalled", stall_s)):
            opener = (lambda path, s=stall: _StallingFile(path, s)) if stall else create_new
            recorder = Recorder(Path(tmp) / f"direct_{name}.mcap", opener=opener)

            def write_step(n, recorder=recorder):
                for key, schema_name, payload, log_time_ns in records[n]:
                    recorder.write(key, schema_name, payload, log_time_ns)
            try:
                result |= _summary(f"direct_recorder_{name}", _paced(write_step, steps, rate_hz))
            finally:
                recorder.close()
    return result

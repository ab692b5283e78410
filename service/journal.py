"""Where a service's traffic is recorded: one MCAP file per goal, or one per service run.

Everything on `cascade/v1/<robot>/**` is recorded: what others publish as it arrives (a
subscriber, the schema named by the sample's encoding), what the service publishes as it goes
out (`record`, `record_many`), plus the executor's decisions (ExecutorTrace), which are logged
but never published. States are the exception to the subscriber: the robot loop, which sees
every one, records them once it has answered them (service/robot.py), so that a state's
~25 µs of logging is not spent on Zenoh's thread before the loop gets it. A per-goal file
stays open for a short grace period after the goal ends, so that the last messages of others
in flight are in it.
"""

import threading
import time
from datetime import datetime
from pathlib import Path

import zenoh

from robots.protocol import keys
from robots.protocol.session import schema_of
from service.config import LogPolicy
from service.recorder import Recorder, service_run_path, session_path

GRACE_S = 0.3


class Journal:
    def __init__(self, session, robots: list[str], policy: LogPolicy, service_name: str = "service"):
        self.policy, self.dir = policy, Path(policy.dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._current: dict[str, Recorder] = {}
        self._closing: list[tuple[float, Recorder]] = []
        self._run = None
        self.paths: dict[str, Path] = {}          # goal id -> its log file
        if policy.per == "run":
            self._run = Recorder(service_run_path(self.dir, service_name, datetime.now()),
                                 metadata={"service": service_name, "robots": ",".join(robots)})
        # Remote traffic only: the service's own publications are recorded by `record`.
        self._state_keys = frozenset(keys.robot_key(r, keys.STATE) for r in robots)
        self._subscribers = [session.declare_subscriber(keys.robot_tree(r), self._on_sample,
                                                        allowed_origin=zenoh.Locality.REMOTE) for r in robots]

    def _recorder(self, robot: str) -> Recorder | None:
        return self._run if self._run is not None else self._current.get(robot)

    def _on_sample(self, sample) -> None:
        key = str(sample.key_expr)
        if key in self._state_keys:
            return                    # recorded by the robot's loop
        self.record(key.split("/", 3)[2], key, schema_of(sample), sample.payload.to_bytes())

    def record(self, robot: str, key: str, schema_name: str, payload: bytes, log_time_ns: int | None = None) -> None:
        """One message on `key`, as it went out or came in (log time: now unless given)."""
        self.record_many(robot, [(key, schema_name, payload, time.time_ns() if log_time_ns is None else log_time_ns)])

    def record_many(self, robot: str, records) -> None:
        """(key, schema_name, payload, log_time_ns) tuples, in order."""
        with self._lock:
            recorder = self._recorder(robot)
            if recorder is not None:
                for key, schema_name, payload, log_time_ns in records:
                    recorder.write(key, schema_name, payload, log_time_ns)

    def goal_started(self, robot: str, goal, config) -> None:
        """Open the goal's file (per-goal policy) and record what it runs with (`config`)."""
        with self._lock:
            if self._run is None:
                path = session_path(self.dir, robot, goal.skill, goal.id, datetime.now())
                self._current[robot] = Recorder(path, metadata={"robot": robot, "skill": goal.skill,
                                                                "version": str(goal.version), "goal_id": goal.id})
            recorder = self._recorder(robot)
            self.paths[goal.id] = recorder.path
            recorder.write_message(keys.robot_key(robot, keys.EXECUTOR_CONFIG), config, time.time_ns())

    def goal_ended(self, robot: str, goal) -> None:
        with self._lock:
            recorder = self._current.get(robot)
            if self._run is None and recorder is not None:
                self._closing.append((time.monotonic() + GRACE_S, recorder))

    def tick(self, now: float) -> None:
        """Close the per-goal files whose grace period is over."""
        with self._lock:
            due = [r for at, r in self._closing if at <= now]
            self._closing = [(at, r) for at, r in self._closing if at > now]
            for robot, recorder in list(self._current.items()):
                if recorder in due:
                    del self._current[robot]
        for recorder in due:
            recorder.close()

    def close(self) -> None:
        for subscriber in self._subscribers:
            subscriber.undeclare()
        with self._lock:
            open_now = {id(r): r for r in [*self._current.values(), *(r for _, r in self._closing)]}
            if self._run is not None:
                open_now[id(self._run)] = self._run
            self._current, self._closing = {}, []
        for recorder in open_now.values():
            recorder.close()

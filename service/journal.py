"""Where a service's traffic is recorded: one MCAP file per goal, or one per service run.

Everything on `cascade/v1/<robot>/**` is recorded: what others publish as it arrives (a
subscriber, the schema named by the sample's encoding), what the service publishes as it goes
out (`record`, `record_many`), plus the executor's decisions (ExecutorTrace), which are logged
but never published. States are the exception to the subscriber: the robot loop, which sees
every one, records them once it has answered them (service/robot.py). A per-goal file stays
open for a short grace period after the goal ends, so that the last messages of others in
flight are in it.

The control path never waits on a disk. Recording only appends to a bounded queue (one short
lock, no I/O); a writer thread (service/log_writer.py) owns the files and does every open,
write, flush and close. When the queue is full (the writer is stalled or behind) new records
are dropped and counted rather than waited for. The writer hands the files' buffers to the OS every FLUSH_S, so a
kill -9 loses about that much (service/recorder.py); `close` waits for it at most
CLOSE_TIMEOUT_S, so that a hung disk cannot keep the service from ending.

A log that cannot be written (read-only directory, disk full) degrades instead of failing:
goals go on unlogged, the robot's status says why (`health`), and `tick` publishes one alarm on
the robot's log topic when that begins and one notice when it ends. The writer tries again
when the next goal starts. An invoke that must be logged (`log.required`) asks `probe` first.

Files are chunked and indexed (service/recorder.py). Besides the protocol topics the writer
records Foxglove-native channels derived from them (service/foxglove_view.py) and, for a
lockstep driver, logs at the robot's clock (service/log_views.py); with `log.foxglove_port` it
streams the same channels live to the Foxglove app (service/foxglove_live.py).
"""

import collections
import math
import sys
import threading
import time
from datetime import datetime
from pathlib import Path

import zenoh

from robots.protocol import keys
from robots.protocol import messages as m
from robots.protocol.session import json_encoding, schema_of
from service.config import LogPolicy
from service.foxglove_live import LiveView
from service.log_writer import GRACE_S, Answer, LogWriter
from service.logfile import gap_note
from service.recorder import create_new

PROBE_TIMEOUT_S = 1.0     # `probe` waits this long for the writer to answer
CLOSE_TIMEOUT_S = 3.0     # `close` waits this long for the writer to finish the files
OVERFLOW_QUIET_S = 1.0    # an overflow alarm ends this long after the last dropped record
LOG_NAME = "service/log"  # the `name` of its messages on a robot's log topic (the key names the robot)


class Journal:
    def __init__(self, session, robots: list[str], policy: LogPolicy, service_name: str = "service",
                 opener=create_new):
        """`opener(path)` creates each log file (service/recorder.py); tests pass one that stalls."""
        self.policy, self.dir, self.robots = policy, Path(policy.dir), tuple(robots)
        self.paths: dict[str, Path] = {}          # goal id -> its log file, once it is open
        self._session = session
        self._cond = threading.Condition()
        self._ops: collections.deque = collections.deque()   # for the writer, in call order
        self._queued = 0                          # records in _ops
        self._closing = False
        self._until: dict[str, float] = {}        # per goal: robot -> monotonic time its logging stops
        self._dropped: collections.Counter = collections.Counter()
        self._unnoted: collections.Counter = collections.Counter()   # dropped since the last gap note
        self._last_drop: dict[str, float] = {}
        self._errors: dict[str, str] = {}         # robot -> why its log is not written (the writer's)
        self._announced = dict.fromkeys(self.robots, "")   # the alarm `tick` last published
        self.live = None if policy.foxglove_port is None else \
            LiveView(policy.foxglove_host, policy.foxglove_port, service_name)
        self._writer = LogWriter(self, opener, service_name)
        self._writer.start()
        # Remote traffic only: the service's own publications are recorded by `record`.
        self._state_keys = frozenset(keys.robot_key(r, keys.STATE) for r in robots)
        self._subscribers = [session.declare_subscriber(keys.robot_tree(r), self._on_sample,
                                                        allowed_origin=zenoh.Locality.REMOTE) for r in robots]

    def _on_sample(self, sample) -> None:
        key = str(sample.key_expr)
        if key in self._state_keys:
            return                    # recorded by the robot's loop
        self.record(key.split("/", 3)[2], key, schema_of(sample), sample.payload.to_bytes())

    # -- the control path: nothing here waits on the writer --------------------------------

    def record(self, robot: str, key: str, schema_name: str, payload: bytes, log_time_ns: int | None = None) -> None:
        """One message on `key`, as it went out or came in (log time: now unless given)."""
        self.record_many(robot, [(key, schema_name, payload, time.time_ns() if log_time_ns is None else log_time_ns)])

    def record_many(self, robot: str, records: list) -> None:
        """(key, schema_name, payload, log_time_ns) tuples, in order; all of them are queued
        for the writer, or, when its queue has no room for them, all are dropped and counted."""
        with self._cond:
            if self._closing or not records or not self._logging(robot):
                return
            if self._queued + len(records) > self.policy.queue:
                self._dropped[robot] += len(records)
                self._unnoted[robot] += len(records)
                self._last_drop[robot] = time.monotonic()
                return
            self._note_gap(robot)
            self._ops.append(("records", robot, records))
            self._queued += len(records)
            self._cond.notify()

    def _note_gap(self, robot: str) -> None:
        """Where records were dropped, a note in their place (past the queue's limit, as a goal's
        start is): a rerun then knows its states stop there, and `log info` counts them."""
        if self._unnoted[robot]:
            key = keys.robot_key(robot, keys.LOG)
            note = (key, m.schema_name(m.Log), m.encode(gap_note(self._unnoted[robot])), time.time_ns())
            self._ops.append(("records", robot, [note]))
            self._unnoted[robot] = 0

    def _logging(self, robot: str) -> bool:
        return self._writer.per_run or time.monotonic() < self._until.get(robot, -math.inf)

    def goal_started(self, robot: str, goal, config: m.GoalConfig) -> None:
        """Start the goal's file (per-goal policy) and record what it runs with (`config`)."""
        with self._cond:
            self._note_gap(robot)     # records dropped in the last goal's grace: its file's, not this one's
            self._until[robot] = math.inf
            self._push(("start", robot, goal, config, datetime.now(), time.time_ns()))

    def goal_ended(self, robot: str, goal) -> None:
        with self._cond:
            self._note_gap(robot)
            if not self._writer.per_run:
                deadline = time.monotonic() + GRACE_S
                self._until[robot] = deadline
                self._push(("end", robot, deadline))

    def _push(self, op: tuple) -> None:
        """A command for the writer (not a record: never dropped); the caller holds _cond."""
        if not self._closing:
            self._ops.append(op)
            self._cond.notify()

    # -- health --------------------------------------------------------------------------

    def health(self, robot: str) -> tuple[str, int]:
        """(why the robot's log is not being written, "" while it is; records dropped so far)."""
        return self.alarm(robot, time.monotonic()), self._dropped[robot]

    def alarm(self, robot: str, now: float) -> str:
        with self._cond:
            error = self._errors.get(robot, "")
            last_drop = self._last_drop.get(robot, -math.inf)
        if error:
            return error[:m.MAX_TEXT]
        if now - last_drop < OVERFLOW_QUIET_S:
            return (f"the session log writer is behind: records are being dropped (its queue of "
                    f"{self.policy.queue} records is full; is the disk under {self.dir} slow?)")
        return ""

    def probe(self, robot: str, timeout_s: float = PROBE_TIMEOUT_S) -> str:
        """Why a log for `robot` cannot be written now ("" when it can): the writer writes a small
        file next to the logs (and reopens a failed per-run file). A failure raises the alarm."""
        answer = Answer()
        with self._cond:
            self._push(("probe", robot, answer))
        if not answer.done.wait(timeout_s):
            return f"the session log writer has not answered for {timeout_s} s (is the disk under {self.dir} stalled?)"
        return answer.text

    def tick(self, now: float) -> None:
        """From the service's housekeeping: publish each change of a robot's alarm on its log
        topic (an error when one begins, a notice when it ends) and say it on stderr, once."""
        for robot in self.robots:
            alarm = self.alarm(robot, now)
            if alarm == self._announced[robot]:
                continue
            self._announced[robot] = alarm
            text = alarm or "the session log is being written again"
            message = m.Log(timestamp=m.now(), level=m.LOG_ERROR if alarm else m.LOG_INFO, message=text, name=LOG_NAME)
            key, payload = keys.robot_key(robot, keys.LOG), m.encode(message)
            self._session.put(key, payload, encoding=json_encoding(m.Log))
            self.record(robot, key, m.schema_name(m.Log), payload)
            print(f"{robot}: {text}", file=sys.stderr, flush=True)

    def live_url(self) -> str:
        """Where the Foxglove app connects for the live view ("" without one)."""
        return self.live.url() if self.live is not None else ""

    def close(self) -> None:
        """Let the writer write what is queued and close every file; a writer stuck on a stalled
        disk is left behind after CLOSE_TIMEOUT_S so that the service still ends."""
        for subscriber in self._subscribers:
            subscriber.undeclare()
        with self._cond:
            for robot in self.robots:
                self._note_gap(robot)
            self._push(("stop",))
            self._closing = True
        self._writer.join(CLOSE_TIMEOUT_S)
        if self._writer.is_alive():
            print(f"the session log writer is still blocked after {CLOSE_TIMEOUT_S} s (is the disk under "
                  f"{self.dir} stalled?); `cascade log recover` rebuilds logs left unfinished",
                  file=sys.stderr, flush=True)
        if self.live is not None:
            self.live.close()

    # -- for the writer ------------------------------------------------------------------

    def take(self, timeout: float) -> list:
        """Every op queued so far, waiting up to `timeout` for one."""
        with self._cond:
            if not self._ops:
                self._cond.wait(timeout)
            ops, self._ops, self._queued = list(self._ops), collections.deque(), 0
        return ops

    def set_error(self, robots, text: str) -> None:
        with self._cond:
            for robot in robots:
                if text:
                    self._errors[robot] = text
                else:
                    self._errors.pop(robot, None)

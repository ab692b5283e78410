"""The session log's writer thread: the only code that opens, writes, flushes and closes log files.

It takes the ops that `Journal` (service/journal.py) queues, in order, and owns every file.
A file that fails is closed and its robots' alarm raised through the journal; an op that fails
for another reason (a bug, a record no file can hold) is left out and said on stderr once.
"""

import collections
import os
import sys
import threading
import time
import traceback
from datetime import datetime

from robots.protocol import keys
from robots.protocol import messages as m
from service.log_views import LogViews, clock_name
from service.recorder import LogUnwritable, Recorder, make_dir, service_run_path, session_path

GRACE_S = 0.3             # a per-goal file stays open this long after its goal, for messages in flight
FLUSH_S = 0.05            # how often the writer hands the files' buffers to the OS: what a kill -9 loses
PROBE_BYTES = 4096        # what a probe writes: a disk too full for it is too full for a log
RUN = ""                  # the slot of the per-run file (per-goal slots are robot ids)


class Answer:
    def __init__(self):
        self.done, self.text = threading.Event(), ""


class LogWriter(threading.Thread):
    """The only thread that touches the log files: opens, writes, flushes, closes them."""

    def __init__(self, journal, opener, service_name: str):
        super().__init__(name="log writer", daemon=True)
        self.journal, self.opener, self.service_name = journal, opener, service_name
        self.per_run = journal.policy.per == "run"
        policy = journal.policy
        self.views = LogViews(self.per_run, policy.foxglove, policy.foxglove_hz, journal.live)
        self.files: dict[str, Recorder] = {}            # slot -> its open file
        self.grace: list[tuple[float, str, Recorder]] = []   # per-goal files that close at a time
        self.handlers = {"records": self._records, "start": self._start, "end": self._end, "probe": self._probe}
        self.lost: collections.Counter = collections.Counter()   # (op, error type) -> ops left out

    def run(self) -> None:
        # At once, so that a log directory that cannot be written shows before the first goal.
        if self.per_run:
            self._open_run()
        else:
            self._probe_dir(RUN)
        next_flush = time.monotonic() + FLUSH_S
        while True:
            for op in self.journal.take(max(0.0, next_flush - time.monotonic())):
                if op[0] == "stop":
                    self._close_all()
                    return
                try:
                    self.handlers[op[0]](*op[1:])
                except Exception as e:     # a bug, or a record no file can hold: the writer outlives it
                    self._lost(op[0], e)
            now = time.monotonic()
            for due in [g for g in self.grace if g[0] <= now]:
                self.grace.remove(due)
                failed = self._close(due[2])
                if failed:
                    self._alarm_on(due[1], failed)
            if now >= next_flush:
                for slot, recorder in list(self.files.items()):
                    self._guarded(slot, recorder.flush)
                next_flush = now + FLUSH_S

    def _lost(self, what: str, error: Exception) -> None:
        """Say on stderr what could not be logged, the first time of each kind with its traceback."""
        kind = (what, type(error).__name__)
        self.lost[kind] += 1
        if self.lost[kind] == 1:
            print(f"session log: a {what!r} failed and is left out ({kind[1]}: {error}); further ones are counted",
                  file=sys.stderr, flush=True)
            traceback.print_exception(error, file=sys.stderr)

    def _robots(self, slot: str) -> tuple:
        return self.journal.robots if slot == RUN else (slot,)

    def _slot(self, robot: str) -> str:
        return RUN if self.per_run else robot

    def _alarm_on(self, slot: str, reason: str) -> str:
        then = "invokes are refused" if self.journal.policy.required else "goals run unlogged"
        text = f"cannot write session logs in {self.journal.dir}: {reason}; {then} until it can"
        self.journal.set_error(self._robots(slot), text)
        return text

    def _guarded(self, slot: str, action, *args) -> bool:
        """Run a file action; a failure ends that file and raises its robots' alarm."""
        try:
            action(*args)
            return True
        except LogUnwritable as e:
            recorder = self.files.pop(slot, None)
            if recorder is not None:
                self.grace = [g for g in self.grace if g[2] is not recorder]
                self._close(recorder)
            self._alarm_on(slot, e.reason)
            return False

    def _open(self, slot: str, path_of, metadata: dict) -> Recorder | None:
        try:
            recorder = Recorder(path_of(), flush_interval_s=None, metadata=metadata, opener=self.opener,
                                compression=self.journal.policy.compression)
        except OSError as e:       # choosing a free name looks into the directory
            self._alarm_on(slot, e.strerror or str(e))
            return None
        except LogUnwritable as e:
            self._alarm_on(slot, e.reason)
            return None
        self.files[slot] = recorder
        self.journal.set_error(self._robots(slot), "")
        return recorder

    def _open_run(self) -> Recorder | None:
        metadata = {"service": self.service_name, "robots": ",".join(self.journal.robots)}
        return self._open(RUN, lambda: service_run_path(self.journal.dir, self.service_name, datetime.now()),
                          metadata)

    def _records(self, robot: str, records: list) -> None:
        slot = self._slot(robot)
        recorder = self.files.get(slot)
        if recorder is not None or self.views.live is not None:
            self._calls(slot, recorder, self.views.process(robot, records))

    def _calls(self, slot: str, recorder: Recorder | None, calls: list) -> None:
        """Recorder calls (service/log_views.py) in order, until one fails (it ends the file)."""
        if recorder is not None:
            for name, *args in calls:
                try:
                    if not self._guarded(slot, getattr(recorder, name), *args):
                        return
                except Exception as e:     # this record only: the others of the batch still go in
                    self._lost(name, e)

    def _start(self, robot: str, goal, config: m.GoalConfig, started_at: datetime, log_time_ns: int) -> None:
        """A per-goal file for the goal (the previous one keeps its grace period); per run, the
        run's file, reopened if it had failed."""
        slot = self._slot(robot)
        if self.per_run:
            recorder = self.files.get(RUN) or self._open_run()
        else:
            previous = self.files.pop(robot, None)
            if previous is not None and all(g[2] is not previous for g in self.grace):
                self.grace.append((time.monotonic() + GRACE_S, robot, previous))
            metadata = {"robot": robot, "skill": goal.skill, "version": str(goal.version), "goal_id": goal.id,
                        "log_time": clock_name(config)}
            recorder = self._open(slot, lambda: session_path(self.journal.dir, robot, goal.skill, goal.id,
                                                             started_at), metadata)
        if recorder is not None:
            self.journal.paths[goal.id] = recorder.path
            if not self._guarded(slot, recorder.write_message, keys.robot_key(robot, keys.EXECUTOR_CONFIG),
                                 config, log_time_ns):
                recorder = None
        self._calls(slot, recorder, self.views.goal_started(robot, goal, config, log_time_ns))

    def _end(self, robot: str, deadline: float) -> None:
        recorder = self.files.get(robot)
        if recorder is not None:
            self.grace.append((deadline, robot, recorder))

    def _probe(self, robot: str, answer: Answer) -> None:
        slot = self._slot(robot)
        try:
            if slot == RUN and RUN not in self.files and self._open_run() is None:
                answer.text = self.journal.alarm(robot, time.monotonic())
            else:
                answer.text = self._probe_dir(slot)
        finally:
            answer.done.set()

    def _probe_dir(self, slot: str) -> str:
        """Write a small file next to the logs: "" if that works, else the alarm it raised.
        Success clears no alarm: only a log file that opens does."""
        path = self.journal.dir / f".probe-{os.getpid()}"
        try:
            make_dir(self.journal.dir)
            with open(path, "wb") as f:
                f.write(bytes(PROBE_BYTES))
                f.flush()
            return ""
        except LogUnwritable as e:
            return self._alarm_on(slot, e.reason)
        except OSError as e:
            return self._alarm_on(slot, e.strerror or str(e))
        finally:
            try:
                path.unlink(missing_ok=True)
            except OSError:
                pass

    def _close(self, recorder: Recorder) -> str:
        """Close a file; why it could not be finished, "" when it was. Such a file still reads
        up to the failure, and `cascade log recover` indexes it."""
        for slot, open_recorder in list(self.files.items()):
            if open_recorder is recorder:
                del self.files[slot]
        try:
            recorder.close()
            return ""
        except LogUnwritable as e:
            return e.reason

    def _close_all(self) -> None:
        for recorder in {id(r): r for r in [*self.files.values(), *(g[2] for g in self.grace)]}.values():
            failed = self._close(recorder)
            if failed:
                print(f"{recorder.path}: the session log could not be finished ({failed}); "
                      f"`cascade log recover {recorder.path}` rebuilds its index", file=sys.stderr, flush=True)
        self.files, self.grace = {}, []

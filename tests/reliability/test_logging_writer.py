"""The journal's writer thread against a disk that stalls or fills up (issue 11, items 12-13).

A real process cannot make its disk stall on cue, so the fault is injected at the lowest
boundary: the file object the recorder writes into. Everything above it is real: the journal,
its writer thread, MCAP files in a temporary directory, and a Zenoh session whose log topic a
subscriber in the same session listens to.
"""

import errno
import io
import os
import signal
import subprocess
import sys
import threading
import time
import traceback
from typing import NamedTuple

import msgspec
import pytest

from robots.protocol import keys
from robots.protocol import messages as m
from robots.protocol.session import ZenohSettings, open_session
from service import logfile
from service.config import LogPolicy
from service.journal import CLOSE_TIMEOUT_S, OVERFLOW_QUIET_S, Journal
from service.recorder import LogUnwritable, Recorder
from tests.processes import ROOT, wait_for

ROBOT = "panda0"
STATE = keys.robot_key(ROBOT, keys.STATE)
COMMAND = keys.robot_key(ROBOT, keys.CMD_JOINT_VELOCITY)
MARKS = f"cascade/v1/{ROBOT}/test/marks"
RECORDS_PER_STEP = 2
STALL_MARK = b'{"stall": true}'


class Goal(NamedTuple):
    id: str
    skill: str = "pick"
    version: int = 1


def config(goal: Goal) -> m.GoalConfig:
    return m.GoalConfig(timestamp=m.now(), seq=1, robot=ROBOT, goal_id=goal.id, skill=goal.skill,
                        version=goal.version, executor={}, start_segment=0)


def step(n: int) -> list:
    """What one control step records: the state, then the command answering it."""
    now = time.time_ns()
    return [(STATE, "test.Counter", b'{"n": %d}' % n, now), (COMMAND, "test.Counter", b'{"n": %d}' % n, now)]


def states_in(path) -> list[int]:
    return [msgspec.json.decode(r.data)["n"] for r in logfile.read_messages(path) if r.topic == STATE]


class Gate:
    """Where a stalled flush stands: `inside` once the writer is blocked in it, `left` once it
    got out (after `release`)."""

    def __init__(self):
        self.armed, self.inside, self.release, self.left = (threading.Event() for _ in range(4))


class StallingFile(io.BufferedWriter):
    """A real file; once STALL_MARK has been written to it, its next flush blocks until released."""

    def __init__(self, path, gate: Gate):
        super().__init__(io.FileIO(path, "xb"))
        self.gate = gate

    def write(self, data):
        if STALL_MARK in bytes(data):
            self.gate.armed.set()
        return super().write(data)

    def flush(self):
        if self.gate.armed.is_set() and not self.gate.left.is_set():
            self.gate.inside.set()
            self.gate.release.wait()
            self.gate.left.set()
        super().flush()


class Disk:
    """A disk that fills up on cue; `refusals` counts the writes and flushes it refused."""

    def __init__(self):
        self.full = threading.Event()
        self.refusals = 0


class FullDiskFile(io.BufferedWriter):
    """A real file whose writes and flushes fail with ENOSPC while its disk is full."""

    def __init__(self, path, disk: Disk):
        super().__init__(io.FileIO(path, "xb"))
        self.disk = disk

    def write(self, data):
        self._check()
        return super().write(data)

    def flush(self):
        self._check()
        super().flush()

    def _check(self):
        if self.disk.full.is_set():
            self.disk.refusals += 1
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


class LogTopic:
    """The robot's log topic, as an operator's viewer sees it."""

    def __init__(self, session):
        self.messages: list[m.Log] = []
        self._sub = session.declare_subscriber(keys.robot_key(ROBOT, keys.LOG), self._on_sample)

    def _on_sample(self, sample):
        self.messages.append(m.decode(sample.payload.to_bytes(), m.Log))

    def levels(self) -> list[int]:
        return [message.level for message in self.messages]


@pytest.fixture
def session():
    with open_session(ZenohSettings("peer")) as s:
        yield s


def test_a_stalled_flush_never_holds_up_the_control_path_and_overflow_is_counted(session, tmp_path):
    gate, log = Gate(), LogTopic(session)
    # Uncompressed chunks: the stalling file must see the mark go by.
    journal = Journal(session, [ROBOT], LogPolicy(dir=str(tmp_path), queue=10 * RECORDS_PER_STEP, compression="none"),
                      opener=lambda path: StallingFile(path, gate))
    goal = Goal("g1")
    try:
        journal.goal_started(ROBOT, goal, config(goal))
        journal.record_many(ROBOT, step(0))
        journal.record(ROBOT, MARKS, "test.Mark", STALL_MARK)
        assert gate.inside.wait(10), "the writer never reached the stalling flush"

        # The writer is blocked in flush with nothing queued: 10 steps fit, 90 are dropped.
        for n in range(1, 101):
            journal.record_many(ROBOT, step(n))
        assert not gate.left.is_set(), "every record_many returned while the writer was blocked"
        alarm, dropped = journal.health(ROBOT)
        assert dropped == 90 * RECORDS_PER_STEP
        assert "behind" in alarm and "dropped" in alarm
        for _ in range(3):
            journal.tick(time.monotonic())
        wait_for(lambda: log.messages, 5, what="the alarm on the log topic")
        assert log.levels() == [4]

        gate.release.set()
        journal.probe(ROBOT)          # the writer answers in order: what was queued is written
        journal.tick(time.monotonic() + OVERFLOW_QUIET_S)
        wait_for(lambda: len(log.messages) == 2, 5, what="the notice that logging recovered")
        assert log.levels() == [4, 2]
    finally:
        gate.release.set()
        journal.close()
    path = journal.paths[goal.id]
    assert logfile.info(path).complete
    recorded = list(logfile.read_messages(path))
    assert recorded[0].topic == keys.robot_key(ROBOT, keys.EXECUTOR_CONFIG)
    # What was queued before the queue filled, in order, each state followed by its command.
    steps = [(r.topic, msgspec.json.decode(r.data)["n"]) for r in recorded if r.topic in (STATE, COMMAND)]
    assert steps == [(topic, n) for n in range(11) for topic in (STATE, COMMAND)]
    # Where they were dropped, a note says how many (a rerun used to read on as if nothing was missing).
    gaps = [(n, logfile.lost_records(r)) for n, r in enumerate(recorded) if logfile.lost_records(r)]
    last_step = max(n for n, r in enumerate(recorded) if r.topic in (STATE, COMMAND))
    assert len(gaps) == 1 and gaps[0][0] > last_step and gaps[0][1] == journal.health(ROBOT)[1]
    assert logfile.info(path).dropped == journal.health(ROBOT)[1]


def test_a_record_no_file_can_hold_is_left_out_and_said_and_the_writer_goes_on(session, tmp_path, capfd):
    journal = Journal(session, [ROBOT], LogPolicy(dir=str(tmp_path)))
    goal = Goal("g1")
    try:
        journal.goal_started(ROBOT, goal, config(goal))
        journal.record_many(ROBOT, step(0))
        for _ in range(3):
            journal.record(ROBOT, MARKS, "test.Mark", b"{}", 2**64)    # MCAP's log times are uint64
        journal.record_many(ROBOT, [*step(1), (MARKS, "test.Mark", b"{}", -1), *step(2)])
    finally:
        journal.close()
    assert states_in(journal.paths[goal.id]) == [0, 1, 2] and logfile.info(journal.paths[goal.id]).complete
    err = capfd.readouterr().err
    assert err.count("session log: a 'write' failed and is left out (ValueError: ") == 1 and "log time" in err


@pytest.mark.parametrize("per", ["goal", "run"])
def test_a_full_disk_raises_one_alarm_control_goes_on_and_the_next_goal_is_logged(session, tmp_path, per, capfd):
    disk, log = Disk(), LogTopic(session)
    journal = Journal(session, [ROBOT], LogPolicy(dir=str(tmp_path), per=per),
                      opener=lambda path: FullDiskFile(path, disk))
    first, second = Goal("g1"), Goal("g2")
    try:
        journal.goal_started(ROBOT, first, config(first))
        for n in range(10):
            journal.record_many(ROBOT, step(n))
        journal.probe(ROBOT)
        # on disk at the writer's next flush; these must survive what follows
        wait_for(lambda: states_in(journal.paths[first.id]) == list(range(10)), 5, what="the first steps on disk")
        disk.full.set()
        for n in range(10, 1010):
            journal.record_many(ROBOT, step(n))
            journal.tick(time.monotonic())
        journal.probe(ROBOT)          # every step above has reached the writer
        # the chunk that holds them fails when it is closed, at the writer's next flush (<= 50 ms)
        alarm = wait_for(lambda: journal.health(ROBOT)[0], 5, what="the alarm")
        journal.tick(time.monotonic())
        alarm, dropped = journal.health(ROBOT)
        assert "No space left on device" in alarm and str(tmp_path) in alarm and dropped == 0
        wait_for(lambda: log.messages, 5, what="the alarm on the log topic")
        assert log.levels() == [4] and log.messages[0].message == alarm
        # The failed file was given up at once: after 2,000 more records, a handful of refusals
        # (the failing write, closing the file, and per run the probes' attempts to reopen it).
        assert disk.refusals <= 10

        disk.full.clear()
        journal.goal_ended(ROBOT, first)
        journal.goal_started(ROBOT, second, config(second))
        journal.record_many(ROBOT, step(2000))
        journal.probe(ROBOT)
        journal.tick(time.monotonic())
        wait_for(lambda: len(log.messages) == 2, 5, what="the notice that logging recovered")
        assert log.levels() == [4, 2] and journal.health(ROBOT) == ("", 0)
    finally:
        journal.close()
    assert not journal._writer.is_alive(), "close waited for the writer to finish the files"
    broken, recovered = journal.paths[first.id], journal.paths[second.id]
    assert broken != recovered
    salvaged = states_in(broken)
    assert len(salvaged) >= 10 and salvaged == list(range(len(salvaged)))   # whole and in order
    assert logfile.info(recovered).complete and states_in(recovered)[-1] == 2000
    assert "Traceback" not in capfd.readouterr().err


def test_a_disk_that_fills_as_a_goal_ends_raises_the_alarm_too(session, tmp_path):
    disk, log = Disk(), LogTopic(session)
    journal = Journal(session, [ROBOT], LogPolicy(dir=str(tmp_path)), opener=lambda path: FullDiskFile(path, disk))
    goal = Goal("g1")
    try:
        journal.goal_started(ROBOT, goal, config(goal))
        journal.record_many(ROBOT, step(0))
        journal.probe(ROBOT)
        disk.full.set()               # the goal's summary, written once its grace period is over, cannot be
        journal.goal_ended(ROBOT, goal)
        alarm = wait_for(lambda: journal.health(ROBOT)[0], 10, what="the alarm")
        assert "No space left on device" in alarm
        journal.tick(time.monotonic())
        wait_for(lambda: log.messages, 5, what="the alarm on the log topic")
        assert log.levels() == [4]
    finally:
        journal.close()
    assert not logfile.info(journal.paths[goal.id]).complete


def test_close_gives_up_on_a_writer_stuck_in_a_flush_so_the_service_can_end(session, tmp_path, capfd):
    gate = Gate()
    journal = Journal(session, [ROBOT], LogPolicy(dir=str(tmp_path), compression="none"),
                      opener=lambda path: StallingFile(path, gate))
    goal = Goal("g1")
    try:
        journal.goal_started(ROBOT, goal, config(goal))
        journal.record(ROBOT, MARKS, "test.Mark", STALL_MARK)
        assert gate.inside.wait(10)
        journal.close()
        assert journal._writer.is_alive() and not gate.left.is_set()
        assert f"still blocked after {CLOSE_TIMEOUT_S} s" in capfd.readouterr().err
    finally:
        gate.release.set()
    journal._writer.join(10)
    assert not journal._writer.is_alive()
    assert states_in(journal.paths[goal.id]) == []


def test_a_failed_recorder_raises_a_fresh_error_each_time_not_a_growing_one(tmp_path):
    disk = Disk()
    recorder = Recorder(tmp_path / "r.mcap", opener=lambda path: FullDiskFile(path, disk))
    recorder.write(STATE, "test.Counter", b'{"n": 0}', time.time_ns())
    disk.full.set()
    raised = []
    with pytest.raises(LogUnwritable, match="No space left on device") as error:
        recorder.flush()              # writing the chunk in progress fails
    raised.append(error.value)
    for n in range(1, 4):
        with pytest.raises(LogUnwritable, match="No space left on device") as error:
            recorder.write(STATE, "test.Counter", b'{"n": %d}' % n, time.time_ns())
        raised.append(error.value)
    assert len({id(e) for e in raised}) == 4
    assert len({len(traceback.extract_tb(e.__traceback__)) for e in raised[1:]}) == 1
    assert disk.refusals == 1, "after the first failure the recorder stops writing"
    with pytest.raises(LogUnwritable):
        recorder.close()
    recorder.close()              # closed is closed, failed or not


# A service's journal (per-run file) fed 500 steps a second; prints "<steps recorded> <log time
# of the last>" every 10 ms, so that the test knows what it had handed over when it was killed.
JOURNAL_CHILD = f"""
import sys, time
from robots.protocol.session import ZenohSettings, open_session
from service.config import LogPolicy
from service.journal import Journal
journal = Journal(open_session(ZenohSettings("peer")), ["{ROBOT}"], LogPolicy(dir=sys.argv[1], per="run"))
print("ready", flush=True)
n, last_report, due = 0, 0, time.monotonic()
while True:
    now = time.time_ns()
    journal.record_many("{ROBOT}", [("{STATE}", "test.Counter", b'{{"n": %d}}' % n, now)])
    n += 1
    if now - last_report >= 10_000_000:
        print(n, now, flush=True)
        last_report = now
    due += 0.002
    time.sleep(max(0.0, due - time.monotonic()))
"""


def test_a_journal_killed_with_kill_9_loses_at_most_the_last_100_ms(tmp_path):
    child = subprocess.Popen([sys.executable, "-c", JOURNAL_CHILD, str(tmp_path)], cwd=ROOT, text=True,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        assert child.stdout.readline().strip() == "ready", child.stderr.read()
        time.sleep(1.5)
    finally:
        child.send_signal(signal.SIGKILL)
        out, _ = child.communicate(timeout=10)
    written, last_ns = (int(v) for v in out.split("\n")[-2].split())
    assert written > 300, "the child was starved; the machine is too busy"
    (path,) = tmp_path.glob("*.mcap")
    salvaged = list(logfile.read_messages(path))
    assert [msgspec.json.decode(r.data)["n"] for r in salvaged] == list(range(len(salvaged)))
    assert (last_ns - salvaged[-1].log_time_ns) / 1e6 <= 100


def test_records_dropped_after_a_goal_ended_are_not_noted_in_the_next_goals_file(session, tmp_path):
    # Drops in a goal's grace period were noted at the head of the next goal's file, whose rerun
    # then compared nothing and called the log gapped.
    gate = Gate()
    journal = Journal(session, [ROBOT], LogPolicy(dir=str(tmp_path), queue=10 * RECORDS_PER_STEP, compression="none"),
                      opener=lambda path: StallingFile(path, gate))
    first, second = Goal("g1"), Goal("g2")
    try:
        journal.goal_started(ROBOT, first, config(first))
        journal.record_many(ROBOT, step(0))
        journal.record(ROBOT, MARKS, "test.Mark", STALL_MARK)
        assert gate.inside.wait(10), "the writer never reached the stalling flush"
        journal.goal_ended(ROBOT, first)
        for n in range(1, 101):                 # still arriving in the grace period, the writer stalled
            journal.record_many(ROBOT, step(n))
        assert journal.health(ROBOT)[1] > 0
        gate.release.set()
        journal.probe(ROBOT)
        journal.goal_started(ROBOT, second, config(second))
        for n in range(200, 210):
            journal.record_many(ROBOT, step(n))
        journal.goal_ended(ROBOT, second)
    finally:
        gate.release.set()
        journal.close()
    assert logfile.info(journal.paths[second.id]).dropped == 0
    assert states_in(journal.paths[second.id]) == list(range(200, 210))

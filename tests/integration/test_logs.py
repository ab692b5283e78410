"""Session logs across real processes: a recorder killed with kill -9, `cascade log`, and
`cascade replay --republish` over real Zenoh on loopback."""

import signal
import subprocess
import sys
import threading
import time

import msgspec
import pytest
from mcap.reader import make_reader

from robots.protocol import keys, messages as m
from robots.protocol.session import ZenohSettings, open_session
from service import logfile
from service.recorder import Recorder
from service.replay import republish
from tests.processes import ROOT, client_settings, free_endpoint, wait_for
from tools.cli import main

ROBOT = "panda0"
RATE_HZ = 500
RUN_S = 1.5
# A recorder at 500 Hz on two topics that prints "<messages written> <log time of the last>"
# every 10 ms, so the test knows what it had written when it was killed.
CHILD = f"""
import sys, time
from service.recorder import Recorder
topics = ("cascade/v1/{ROBOT}/state", "cascade/v1/{ROBOT}/cmd/joint_velocity")
with Recorder(sys.argv[1]) as rec:
    print("ready", flush=True)
    n, last_report, due = 0, 0, time.monotonic()
    while True:
        now = time.time_ns()
        rec.write(topics[n % 2], "test.Counter", b'{{"n": %d}}' % n, now)
        n += 1
        if now - last_report >= 10_000_000:
            print(n, now, flush=True)
            last_report = now
        due += {1 / RATE_HZ}
        time.sleep(max(0.0, due - time.monotonic()))
"""


def killed_recording(path) -> tuple[int, int]:
    """Run CHILD for RUN_S, kill -9 it; (messages it reported written, log time of the last)."""
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(path)], cwd=ROOT, text=True,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        assert child.stdout.readline().strip() == "ready", child.stderr.read()
        time.sleep(RUN_S)
    finally:
        child.send_signal(signal.SIGKILL)
        out, _ = child.communicate(timeout=10)
    assert child.returncode == -signal.SIGKILL
    written, last_ns = (int(v) for v in out.split("\n")[-2].split())
    return written, last_ns


def test_kill_9_loses_at_most_the_last_100_ms_and_recover_makes_it_valid(tmp_path, capsys):
    path = tmp_path / "killed.mcap"
    written, last_ns = killed_recording(path)
    assert written > 0.6 * RATE_HZ * RUN_S, "the recorder was starved; the machine is too busy"

    salvaged = list(logfile.read_messages(path))
    # Whole messages only, and a prefix of what was written: nothing skipped, nothing garbled.
    assert [msgspec.json.decode(r.data)["n"] for r in salvaged] == list(range(len(salvaged)))
    lost_ms = max(0, last_ns - salvaged[-1].log_time_ns) / 1e6
    with capsys.disabled():
        print(f"\nkill -9: {written} reported written, {len(salvaged)} salvaged, the last "
              f"{lost_ms:.1f} ms lost")
    assert lost_ms <= 100
    assert not logfile.info(path).complete

    out = tmp_path / "killed.recovered.mcap"
    assert main(["log", "recover", str(path)]) == 0
    with open(out, "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary().statistics.message_count == len(salvaged)
        assert sum(1 for _ in reader.iter_messages()) == len(salvaged)
    capsys.readouterr()
    assert main(["log", "info", str(out)]) == 0
    report = capsys.readouterr().out
    assert "complete" in report and "INCOMPLETE" not in report
    assert f"{len(salvaged)} messages" in report and f"cascade/v1/{ROBOT}/state" in report


def test_log_cli_errors_are_typed_exit_codes(tmp_path, capsys):
    assert main(["log", "info", str(tmp_path / "missing.mcap")]) == 3
    (tmp_path / "text.mcap").write_text("hello")
    assert main(["log", "info", str(tmp_path / "text.mcap")]) == 4
    assert "not an MCAP file" in capsys.readouterr().err
    assert main(["replay", str(tmp_path / "text.mcap"), "--rerun"]) == 4
    assert "not an MCAP file" in capsys.readouterr().err


def test_log_export_writes_csv_to_a_file(tmp_path, capsys):
    path, out = tmp_path / "s.mcap", tmp_path / "s.csv"
    with Recorder(path) as rec:
        for i in range(4):
            rec.write_message(keys.robot_key(ROBOT, keys.CMD_GRIPPER),
                              m.GripperCommand(timestamp=m.now(), seq=i, command=1.0), time.time_ns())
    topic = keys.robot_key(ROBOT, keys.CMD_GRIPPER)
    assert main(["log", "export", str(path), "--topic", topic, "--csv", "--out", str(out)]) == 0
    lines = out.read_text().splitlines()
    assert lines[0] == "log_time,publish_time,timestamp.sec,timestamp.nsec,seq,command,sender"
    assert len(lines) == 5


def recorded_session(path, n: int = 40, span_s: float = 0.8) -> list[tuple[str, str, bytes]]:
    """A log with live traffic of several topics over `span_s`, plus two keys that must not be
    republished; returns the (replayed key, schema, payload) expected on the replay side."""
    expected = []
    with Recorder(path) as rec:
        for i in range(n):
            t = 1_700_000_000_000_000_000 + int(i * span_s / (n - 1) * 1e9)
            if i % 3 == 2:
                topic, msg = keys.goal_status(ROBOT, "g1"), m.GoalStatus(
                    timestamp=m.now(), seq=i, robot=ROBOT, goal_id="g1", skill="ketchup",
                    version=1, state="running", progress=i / n)
            else:
                topic, msg = keys.robot_key(ROBOT, keys.CMD_JOINT_VELOCITY), m.JointVelocityCommand(
                    timestamp=m.now(), seq=i, velocity=[0.01 * i, 0.0], ttl_s=0.1)
            rec.write_message(topic, msg, t)
            expected.append((keys.replayed(topic), m.schema_name(type(msg)), m.encode(msg)))
            if i == 5:
                rec.write("some/other/tree", "", b"{}", t)
                rec.write(keys.replayed(topic), "", b"{}", t)
    return expected


class ReplayListener:
    """A test session subscribed to cascade/v1/replay/**, recording what arrives."""

    def __init__(self, session):
        self.received, self._lock = [], threading.Lock()
        self.probe = keys.replayed(keys.robot_key("probe", keys.STATE))
        self._session = session
        self._sub = session.declare_subscriber("cascade/v1/replay/**", self._on_sample)

    def _on_sample(self, sample):
        with self._lock:
            self.received.append((str(sample.key_expr), str(sample.encoding), sample.payload.to_bytes()))

    def wait_connected(self, publisher):
        """Put probes until one arrives: from then on the publisher knows our subscription."""
        def probe_arrived():
            publisher.put(self.probe, b"{}")
            return any(key == self.probe for key, _, _ in self.received)
        wait_for(probe_arrived, timeout=10, interval=0.05, what="the replay subscription to reach the publisher")
        time.sleep(0.1)     # late probes still in flight
        with self._lock:
            self.received.clear()

    def take(self, n: int) -> list:
        wait_for(lambda: len(self.received) >= n, timeout=10, what=f"{n} replayed messages")
        time.sleep(0.05)    # anything extra would show up here
        with self._lock:
            taken, self.received = self.received, []
        return taken


def as_received(expected):
    return [(key, f"application/json;{schema}", payload) for key, schema, payload in expected]


def test_republish_sends_every_live_message_under_replay_in_order_and_paced(tmp_path):
    path = tmp_path / "session.mcap"
    expected = recorded_session(path, span_s=0.8)
    endpoint = free_endpoint()
    with open_session(ZenohSettings("router", listen=(endpoint,))) as publisher, \
            open_session(client_settings(endpoint)) as subscriber:
        listener = ReplayListener(subscriber)
        listener.wait_connected(publisher)

        result = republish(path, publisher, speed=0)
        assert (result.published, result.skipped) == (len(expected), 2)
        assert listener.take(len(expected)) == as_received(expected)

        result = republish(path, publisher, speed=2.0)
        # 0.8 s of log at twice its speed: never sooner than 0.4 s (pacing waits for each record's
        # time; 0.12 s let a replay at 3x pass); the upper bound only says it ended
        assert 0.8 / 2.0 - 1e-3 <= result.duration_s < 10.0, result.duration_s
        assert listener.take(len(expected)) == as_received(expected)


def test_replay_cli_republishes_to_a_listening_peer(tmp_path, capsys):
    path = tmp_path / "session.mcap"
    expected = recorded_session(path, n=12)
    endpoint = free_endpoint()
    with open_session(ZenohSettings("router", listen=(endpoint,))) as viewer:
        listener = ReplayListener(viewer)
        assert main(["replay", str(path), "--republish", "--as-fast-as-possible", "--connect", endpoint]) == 0
        assert listener.take(len(expected)) == as_received(expected)
    assert f"republished {len(expected)} messages" in capsys.readouterr().out


@pytest.mark.parametrize("speed", ["-1", "nan"])
def test_replay_cli_refuses_a_bad_speed(tmp_path, speed):
    path = tmp_path / "s.mcap"
    recorded_session(path, n=3)
    assert main(["replay", str(path), "--republish", "--speed", speed]) == 2


def test_recover_keeps_every_metadata_record_and_attachment_and_says_where_reading_stopped(tmp_path, capsys):
    # A per-run log's metadata records of one name (a `clock` per goal) collapsed to the last, its
    # URDF attachments were dropped, and a damaged file was said to be "already complete".
    path = tmp_path / "run.mcap"
    with Recorder(path, metadata={"robots": "panda0"}) as rec:
        for goal in ("g1", "g2"):
            rec.add_metadata("clock", {"goal": goal, "offset_ns": "12"})
            rec.attach(f"{goal}.urdf", "application/xml", b"<robot/>", 1)
            for n in range(20):
                rec.write(f"cascade/v1/{ROBOT}/state", "test.Counter", b'{"n": %d}' % n, n + 1)
    out = tmp_path / "copy.mcap"
    assert main(["log", "recover", str(path), "--out", str(out)]) == 0
    assert "(the file was already complete)" in capsys.readouterr().out
    original, copy = logfile.info(path), logfile.info(out)
    assert copy.metadata_records == original.metadata_records and copy.attachments == original.attachments == 2
    assert [n for n, _ in copy.metadata_records].count("clock") == 2
    assert main(["log", "info", str(out)]) == 0
    assert capsys.readouterr().out.count("clock: goal=") == 2

    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(path.read_bytes()[:len(path.read_bytes()) // 2])
    assert main(["log", "recover", str(damaged), "--out", str(out), "--force"]) == 0
    said = capsys.readouterr().out
    assert "of what could be read: reading stopped near byte" in said and "already complete" not in said

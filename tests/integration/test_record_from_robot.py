"""`cascade record --from-robot` against real driver processes over loopback Zenoh: the
scripted teacher moves the arm, the MCAP holds what the driver said, and `cascade train` on
that file segments it at the scripted gripper actions."""

import signal
import subprocess
import sys
import threading

import msgspec
import numpy as np
import pytest

from robots.protocol import keys, messages as m
from robots.protocol.session import ZenohSettings, open_session
from service import logfile
from skills import Cascade, read_demo, segment
from skills.demo import CLOSE, OPEN
from skills.errors import NotFound
from tests.processes import ROOT, free_endpoint, spawn, wait_for
from tools.cli import main

WAYPOINTS = [((0.45, -0.10, 0.25), None), ((0.45, -0.10, 0.15), "close"), ((0.50, 0.10, 0.25), None),
             ((0.50, 0.10, 0.18), "open"), ((0.40, 0.00, 0.30), None)]
TEACH = "speed: 0.15\nwaypoints:\n" + "".join(
    f"  - {{position: [{x}, {y}, {z}]{f', gripper: {g}' if g else ''}}}\n" for (x, y, z), g in WAYPOINTS)
# The segments a cascade trained on the recording must have: one per gripper action, ending
# where it acted, and the last ending at the last waypoint.
EXPECTED = [(WAYPOINTS[1][0], CLOSE), (WAYPOINTS[3][0], OPEN), (WAYPOINTS[4][0], 0.0)]
MOCK = "mock1"


@pytest.fixture(scope="module")
def router():
    """This test's router session (loopback, no scouting); yields (endpoint, session)."""
    endpoint = free_endpoint()
    with open_session(ZenohSettings("router", listen=(endpoint,))) as session:
        yield endpoint, session


@pytest.fixture(scope="module")
def mock(router, tmp_path_factory):
    """`cascade driver --kind mock`, realtime at 100 Hz, publishing states."""
    endpoint, session = router
    seen = threading.Event()
    sub = session.declare_subscriber(keys.robot_key(MOCK, keys.STATE), lambda _: seen.set())
    log = tmp_path_factory.mktemp("mock") / "driver.log"
    with spawn("driver", "--kind", "mock", "--robot", MOCK, "--rate", "100", "--connect", endpoint, log=log):
        assert seen.wait(60), log.read_text()
        sub.undeclare()
        yield MOCK


def record(endpoint, robot, out, *flags, timeout=120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tools.cli", "record", "--from-robot", robot, "--out", str(out),
                           "--connect", endpoint, "--wait", "60", *flags],
                          cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def states_in(path, state_key) -> int:
    """States recorded so far: the file reads while it is written (as it would after a kill -9)."""
    try:
        return sum(r.topic == state_key for r in logfile.read_messages(path))
    except (logfile.LogCorrupt, NotFound):     # not created, or its header not written yet
        return 0


def driver_status(session, robot) -> m.DriverStatus:
    replies = list(session.get(keys.robot_key(robot, keys.DRIVER_MODE), payload=m.encode(m.ModeRequest()),
                               timeout=5.0))
    return m.decode(replies[0].ok.payload.to_bytes(), m.DriverStatus)


def assert_segments_match_the_script(segments) -> None:
    assert [s.gripper for s in segments] == [g for _, g in EXPECTED]
    for k, (s, (waypoint, _)) in enumerate(zip(segments, EXPECTED)):
        assert np.linalg.norm(np.asarray(s.subgoal) - waypoint) < 0.01, f"subgoal {k}: {s.subgoal} vs {waypoint}"


def test_a_lockstep_sim_taught_by_script_records_and_trains_at_its_gripper_actions(router, tmp_path, capsys):
    endpoint, session = router
    (tmp_path / "teach.yaml").write_text(TEACH)
    out = tmp_path / "new" / "folder" / "taught.mcap"        # the folder is made
    with spawn("sim", "--robot", "sim1", "--task", "ketchup", "--lockstep", "--connect", endpoint,
               log=tmp_path / "sim.log"):
        proc = record(endpoint, "sim1", out, "--script", tmp_path / "teach.yaml")
        assert proc.returncode == 0, proc.stderr + (tmp_path / "sim.log").read_text()
        assert "2 gripper actions" in proc.stdout and "the script's 5 waypoints done" in proc.stdout
        status = driver_status(session, "sim1")
    # Every command was taken (fresh, in order, from the holder) and the robot was let go.
    assert status.refused == {} and status.holder is None and status.commands > 50

    log = logfile.info(out)
    assert log.complete
    counts = {t.topic: t.messages for t in log.topics}
    state_key = keys.robot_key("sim1", keys.STATE)
    assert counts[keys.robot_key("sim1", keys.DRIVER_INFO)] == 1
    assert counts[state_key] > 50 and counts[keys.robot_key("sim1", keys.CMD_JOINT_VELOCITY)] > 50
    session_meta = log.metadata["session"]
    assert session_meta["robot"] == "sim1" and session_meta["driver"] == "pybullet-panda"
    assert len(msgspec.json.decode(session_meta["teach"])["waypoints"]) == len(WAYPOINTS)
    info, = [m.decode(r.data, m.DriverInfo) for r in logfile.read_messages(out) if r.topic.endswith("driver/info")]
    assert info.robot == "sim1" and info.stepping == "lockstep" and info.urdf

    store = tmp_path / "store"
    assert main(["train", str(out), "--name", "taught", "--store", str(store), "--epochs", "200",
                 "--fidelity-splits", "0", "--quiet"]) == 0   # 200 epochs stray: unsplit, the script's segments
    assert "3 segments" in capsys.readouterr().out
    cascade = Cascade.load(store / "taught")
    assert_segments_match_the_script(cascade.segments)


def test_a_realtime_mock_is_taught_and_recorded_at_the_asked_rate(router, mock, tmp_path):
    endpoint, session = router
    (tmp_path / "teach.yaml").write_text(TEACH)
    out = tmp_path / "mock.mcap"
    proc = record(endpoint, mock, out, "--script", tmp_path / "teach.yaml", "--rate", "50")
    assert proc.returncode == 0, proc.stderr
    status = driver_status(session, mock)
    assert status.refused == {} and status.holder is None

    demo = read_demo(out)
    assert demo.dt == pytest.approx(0.02)           # every other state of the 100 Hz driver
    assert_segments_match_the_script(segment(demo))


def test_a_recording_ends_on_sigterm_and_an_arm_that_never_moved_is_no_demo(router, mock, tmp_path, capsys):
    endpoint, _ = router
    out = tmp_path / "idle.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "tools.cli", "record", "--from-robot", mock, "--out", str(out),
                             "--connect", endpoint], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        assert proc.stdout.readline().startswith(f"recording {mock} into {out}")
        state_key = keys.robot_key(mock, keys.STATE)
        wait_for(lambda: states_in(out, state_key) >= 20, 30, interval=0.1, what="states in the recording")
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stderr
    assert f"recording: {out}" in stdout
    log = logfile.info(out)
    assert log.complete and {t.topic: t.messages for t in log.topics}[state_key] >= 20

    assert main(["train", str(out), "--name", "idle", "--store", str(tmp_path / "store"), "--quiet"]) == 2
    assert "the arm never moved" in capsys.readouterr().err

    again = record(endpoint, mock, out, "--duration", "0.5", "--force")   # --force overwrites; --duration ends it
    assert again.returncode == 0, again.stderr
    assert "ended: --duration 0.5 s" in again.stdout and logfile.info(out).complete


def test_no_driver_is_a_typed_error_and_writes_nothing(router, tmp_path):
    endpoint, _ = router
    out = tmp_path / "none.mcap"
    proc = subprocess.run([sys.executable, "-m", "tools.cli", "record", "--from-robot", "nobody", "--out", str(out),
                           "--connect", endpoint, "--wait", "1"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 9     # Unavailable (tools/cli/errors.py)
    assert "error [DriverUnavailable]: no driver description for robot 'nobody'" in proc.stderr
    assert "Traceback" not in proc.stderr and not out.exists()


def test_a_forced_recording_that_fails_keeps_the_one_it_would_have_replaced(router, mock, tmp_path):
    # --force used to truncate the good recording first; a failed teach then left a stub there.
    endpoint, _ = router
    out = tmp_path / "good.mcap"
    assert record(endpoint, mock, out, "--duration", "0.5").returncode == 0
    good = out.read_bytes()
    (tmp_path / "hasty.yaml").write_text(TEACH.replace("speed: 0.15\n", "speed: 0.15\ntimeout_s: 0.05\n"))
    failed = record(endpoint, mock, out, "--script", tmp_path / "hasty.yaml", "--force")
    assert failed.returncode == 13 and "TeachFailed" in failed.stderr, failed.stderr
    incomplete = tmp_path / "good.incomplete.mcap"
    assert out.read_bytes() == good and f"recording kept, up to the failure: {incomplete}" in failed.stderr
    assert logfile.info(incomplete).complete
    assert sorted(p.name for p in tmp_path.iterdir()) == ["good.incomplete.mcap", "good.mcap", "hasty.yaml"]


def test_a_new_recording_that_fails_is_kept_aside_and_a_second_failure_does_not_replace_the_first(router, mock,
                                                                                                    tmp_path):
    # A failed teach stayed under its name and trained without a word.
    endpoint, _ = router
    out = tmp_path / "new.mcap"
    (tmp_path / "hasty.yaml").write_text(TEACH.replace("speed: 0.15\n", "speed: 0.15\ntimeout_s: 0.05\n"))
    for kept in ("new.incomplete.mcap", "new.incomplete-2.mcap"):
        failed = record(endpoint, mock, out, "--script", tmp_path / "hasty.yaml")
        assert failed.returncode == 13 and "TeachFailed" in failed.stderr, failed.stderr
        assert f"recording kept, up to the failure: {tmp_path / kept}" in failed.stderr
        assert logfile.info(tmp_path / kept).complete and not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["hasty.yaml", "new.incomplete-2.mcap",
                                                          "new.incomplete.mcap"]


def test_a_recording_whose_driver_is_killed_fails_as_unavailable_and_keeps_what_it_recorded(router, tmp_path):
    # Without --script it recorded silence to its --duration and suggested training on it.
    import os

    endpoint, _ = router
    out = tmp_path / "cut.mcap"
    with spawn("driver", "--kind", "mock", "--robot", "mock2", "--rate", "100", "--connect", endpoint,
               log=tmp_path / "driver.log") as driver:
        proc = subprocess.Popen([sys.executable, "-m", "tools.cli", "record", "--from-robot", "mock2", "--out",
                                 str(out), "--connect", endpoint, "--wait", "60", "--duration", "60"], cwd=ROOT,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            wait_for(lambda: states_in(out, keys.robot_key("mock2", keys.STATE)) >= 20, 60, 0.1, "states")
            os.kill(driver.pid, signal.SIGKILL)
            _, err = proc.communicate(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
    assert proc.returncode == 9 and "no state for 5 s while recording: the driver is gone" in err, err
    kept = tmp_path / "cut.incomplete.mcap"      # not under its name: it would train as a whole demo
    assert f"recording kept, up to the failure: {kept}" in err and logfile.info(kept).complete
    assert not out.exists()

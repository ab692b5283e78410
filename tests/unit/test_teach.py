"""The scripted teacher of `cascade record --from-robot --script` and the checks the command
makes before it connects to anything."""

import re

import numpy as np
import pytest

from robots.kinematics import ArmModel
from robots.mock.config import MockConfig
from robots.mock.driver import MockDriver
from tools.cli import main
from tools.teach import CLOSE, OPEN, Teacher, TeachFailed, TeachScript, Waypoint, check_script, load_script

TEACH_YAML = """\
speed: 0.15
waypoints:
  - {position: [0.45, -0.10, 0.25]}
  - {position: [0.45, -0.10, 0.15], gripper: close, hold_s: 0.3}
  - {position: [0.40, 0.05, 0.30], gripper: open}
"""


def run_teacher(script: TeachScript, max_steps: int = 2000):
    """The teacher driving the kinematic mock in-process; (per step: t, position, gripper, waypoint, phase)."""
    driver = MockDriver(MockConfig(stepping="lockstep", rate_hz=50.0))
    driver.transition("configure")
    driver.transition("activate")
    teacher = Teacher(script, ArmModel.of(driver.description), driver.description.period)
    trace = []
    for _ in range(max_steps):
        r = driver.read()
        step = teacher.step(r.t, r.q, r.ee_position, r.ee_orientation_xyzw)
        trace.append((r.t, r.ee_position, step.gripper, step.waypoint, step.phase))
        if step.done:
            return trace, r
        assert np.all(np.abs(step.qdot) <= np.asarray(driver.description.v_max))
        driver.write(step.qdot, OPEN if step.gripper is None else step.gripper)
        driver.advance(driver.description.period)
    raise AssertionError("the script did not end")


def test_the_teacher_acts_at_each_waypoint_and_holds_there(tmp_path):
    (tmp_path / "teach.yaml").write_text(TEACH_YAML)
    script = load_script(tmp_path / "teach.yaml")
    trace, last = run_teacher(script)
    for k, wp in enumerate(script.waypoints):
        closest = min(np.linalg.norm(x - wp.position) for _, x, *_ in trace)
        assert closest <= script.tolerance, f"waypoint {k} was never reached"
        held = [(t, x, g) for t, x, g, i, phase in trace if i == k and phase == "hold"]
        if not wp.hold:
            assert not held        # passed through
            continue
        assert all(np.linalg.norm(x - wp.position) <= 0.01 for _, x, _ in held)
        assert held[-1][0] - held[0][0] == pytest.approx(wp.hold, abs=0.03)
        if wp.gripper:
            assert held[0][2] == {"close": CLOSE, "open": OPEN}[wp.gripper]
    assert [g for *_, g, _, _ in trace][0] is None                 # no gripper command before the first action
    assert abs(last.ee_orientation_xyzw[0]) == pytest.approx(1.0, abs=1e-3)   # the start's orientation kept


def test_a_waypoint_out_of_reach_fails_after_its_timeout():
    script = check_script(TeachScript([Waypoint((0.95, 0.0, 1.1))], timeout_s=2.0), "test")   # in the box, past the arm's reach
    with pytest.raises(TeachFailed, match=r"waypoint 0 \(0.950, 0.000, 1.100\) not reached within 2 s"):
        run_teacher(script)


@pytest.mark.parametrize("text, match", [
    ("waypoints: []", "waypoints: the list is empty"),
    ("waypoints: [{position: [0.4, 0, 0.3], gripper: grab}]", r"waypoints\[0\].gripper"),
    ("waypoints: [{position: [0.4, 0.3]}]", r"waypoints\[0\].position"),
    ("speed: 2\nwaypoints: [{position: [0.4, 0, 0.3]}]", r"speed must be in \(0, 0.5\]"),
    ("waypoints: [{position: [0.4, 0, 0.3], orientation: [1, 1, 0, 0]}]", "unit quaternion"),
    ("waypoint: [{position: [0.4, 0, 0.3]}]", "waypoint"),
    ("waypoints: [{position: [0.45, 0, -1.0]}]", r"waypoints\[0\].position \[0.45, 0.0, -1.0\] is outside the workspace"),
    ("waypoints: [{position: [5, 5, 5]}]", "outside the workspace"),
])
def test_bad_scripts_name_the_key(tmp_path, capsys, text, match):
    (tmp_path / "teach.yaml").write_text(text)
    assert main(["record", "--from-robot", "arm1", "--script", str(tmp_path / "teach.yaml"),
                 "--out", str(tmp_path / "out.mcap")]) == 2
    err = capsys.readouterr().err
    assert "error [InvalidConfig]" in err and "teach.yaml" in err
    assert re.search(match, err), err


def test_an_existing_recording_is_not_overwritten_without_force(tmp_path, capsys):
    out = tmp_path / "demo.mcap"
    out.write_bytes(b"an earlier recording")
    assert main(["record", "--from-robot", "arm1", "--out", str(out)]) == 2
    assert f"{out} exists; pass --force to overwrite it" in capsys.readouterr().err
    assert out.read_bytes() == b"an earlier recording"


@pytest.mark.parametrize("argv, match", [
    (["--from-robot", "arm1", "--out", "x.hdf5"], "must end in .mcap"),
    (["--from-robot", "arm1", "--out", "x.mcap", "--seed", "3"], "--seed: only with --task"),
    (["--from-robot", "arm1", "--out", "x.mcap", "--rate", "0"], "--rate must be a positive number"),
    (["--from-robot", "replay", "--out", "x.mcap"], "reserved for replayed logs"),
    (["--task", "ketchup", "--out", "x.hdf5", "--script", "t.yaml"], "--script: only with --from-robot"),
])
def test_flags_are_checked_before_connecting(tmp_path, capsys, argv, match):
    assert main(["record", *argv]) == 2
    assert match in capsys.readouterr().err

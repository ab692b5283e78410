"""A robot recording (MCAP) read as a demonstration: states to frames, gripper events from the
recorded commands or, without any, from the gripper width; still ends trimmed; typed errors."""

import numpy as np
import pytest
from mcap.reader import make_reader

from robots.protocol import keys, messages as m
from service.recorder import Recorder
from skills import demo_mcap
from skills.demo import CLOSE, OPEN
from skills.demo_io import read_demo
from skills.errors import DemoError
from skills.segment import segment

ROBOT = "arm1"
T0 = 1_700_000_000_000_000_000
JOINTS = ["a", "b", "c"]          # not a Panda: the reader takes whatever the driver has


def state(seq: int, t: float, x: float, width: float = 0.08) -> m.RobotState:
    stamp = m.Time(1_700_000_000, seq)
    return m.RobotState(timestamp=stamp, seq=seq, t=t, joints=m.JointStates(JOINTS, [x, 0.1, -0.2], [0.0] * 3),
                        ee_pose=m.PoseInFrame(stamp, "world", m.Pose(m.Vector3(x, 0.0, 0.3),
                                                                     m.Quaternion(1.0, 0.0, 0.0, 0.0))),
                        gripper_width=width, mode="active")


def path_x(n_still: int = 5, n_move: int = 40) -> np.ndarray:
    """Still at 0.3 (states 0-4), a ramp of 40 (5-44), still at 0.5 (45-49)."""
    ramp = np.linspace(0.3, 0.5, n_move + 2)[1:-1]
    return np.concatenate([np.full(n_still, 0.3), ramp, np.full(n_still, 0.5)])


def write(path, xs, dt=0.05, widths=None, commands=(), ts=None, robot=ROBOT, chunk_every=None):
    """One state per x; `commands`: (after state k, message) pairs recorded right after state k."""
    after = {}
    for k, msg in commands:
        after.setdefault(k, []).append(msg)
    ts = dt * np.arange(len(xs)) if ts is None else ts
    with Recorder(path, flush_interval_s=None) as rec:
        rec.write_message(keys.robot_key(robot, keys.DRIVER_STATUS),
                          m.DriverStatus(timestamp=m.now(), seq=0, robot=robot, mode="active", ok=True), T0)
        for k, x in enumerate(xs):
            width = 0.08 if widths is None else widths[k]
            rec.write_message(keys.robot_key(robot, keys.STATE), state(k, float(ts[k]), float(x), float(width)),
                              T0 + k)
            for msg in after.get(k, []):
                key = keys.CMD_GRIPPER if isinstance(msg, m.GripperCommand) else keys.CMD_JOINT_VELOCITY
                rec.write_message(keys.robot_key(robot, key), msg, T0 + k)
            if chunk_every and k % chunk_every == chunk_every - 1:
                rec.flush()     # closes a chunk, as the recorder's flusher does every 50 ms
    return path


def gripper(seq, value):
    return m.GripperCommand(timestamp=m.now(), seq=seq, command=value, sender="teacher")


def velocity(seq, value=None):
    return m.JointVelocityCommand(timestamp=m.now(), seq=seq, velocity=[0.0] * 3, ttl_s=0.2, gripper=value)


def test_schema_names_are_the_protocols():
    assert demo_mcap.STATE_SCHEMA == m.schema_name(m.RobotState)
    assert demo_mcap.GRIPPER_SCHEMA == m.schema_name(m.GripperCommand)
    assert demo_mcap.VELOCITY_SCHEMA == m.schema_name(m.JointVelocityCommand)


def test_states_become_frames_with_the_recorded_gripper_commands(tmp_path):
    xs = path_x()
    # close on cmd/gripper after state 20, open with a joint-velocity command's gripper after 34;
    # commands without a gripper field change nothing.
    commands = [(k, velocity(k)) for k in range(len(xs))] + [(20, gripper(1, CLOSE)), (34, velocity(100, -1.0))]
    demo = read_demo(write(tmp_path / "rec.mcap", xs, commands=commands))
    assert demo.dt == pytest.approx(0.05)
    # One still frame kept before the first motion (state 4) and after the last (state 45).
    assert demo.frames == 42
    np.testing.assert_allclose(demo.positions[:, 0], xs[4:46])
    np.testing.assert_allclose(demo.orientations, np.tile([1.0, 0, 0, 0], (42, 1)))
    expected = np.full(42, OPEN)
    expected[21 - 4:35 - 4] = CLOSE              # each command holds from the state after it
    np.testing.assert_array_equal(demo.gripper, expected)
    segs = segment(demo)
    assert [s.gripper for s in segs] == [CLOSE, OPEN, 0.0]
    assert segs[0].subgoal[0] == pytest.approx(xs[21])
    assert "rec.mcap" in demo.source and keys.robot_key(ROBOT, keys.STATE) in demo.source


def test_without_gripper_commands_the_width_decides_with_hysteresis(tmp_path):
    xs = path_x()
    n = len(xs)
    widths = np.full(n, 0.08)
    widths[15:20] = np.linspace(0.08, 0.02, 5)      # closes on the object: stops at 2 cm
    widths[20:30] = 0.02 + 0.012 * (np.arange(10) % 2)   # the fingers jitter inside the band: no event
    widths[30:] = 0.03
    widths[33:] = np.linspace(0.03, 0.08, n - 33)  # opens again
    demo = read_demo(write(tmp_path / "rec.mcap", xs, widths=widths))
    g = demo.gripper
    closed = np.flatnonzero(g == CLOSE) + 4          # back to recorded state indices
    # closed once below 2 + 0.35 * 6 = 4.1 cm (state 18), open again above 5.9 cm
    assert closed[0] == 18 and np.all(np.diff(closed) == 1)
    assert widths[closed[-1]] <= 0.059 < widths[closed[-1] + 1]
    assert [s.gripper for s in segment(demo)] == [CLOSE, OPEN, 0.0]


def test_a_width_that_never_changes_is_open_throughout(tmp_path):
    xs = path_x()
    widths = 0.08 - 0.001 * (np.arange(len(xs)) % 2)   # 1 mm of sensor noise
    demo = read_demo(write(tmp_path / "rec.mcap", xs, widths=widths))
    assert np.all(demo.gripper == OPEN) and len(segment(demo)) == 1


def test_paused_states_are_dropped_and_missing_ones_resampled(tmp_path):
    xs = np.linspace(0.3, 0.5, 30)
    ts = 0.05 * np.arange(30)
    ts[10:13] = ts[10]                              # a paused lockstep driver republishes its state
    keep = np.r_[0:11, 13:20, 22:30]                # ... and two states were lost
    demo = read_demo(write(tmp_path / "rec.mcap", xs[keep], ts=ts[keep]))
    # The republished states 11 and 12 are dropped; the gaps they and the lost ones leave are
    # filled on the 0.05 s grid from 0 to 1.45 s.
    assert demo.dt == pytest.approx(0.05) and demo.frames == 30
    np.testing.assert_allclose(demo.positions[:11, 0], xs[:11])
    np.testing.assert_allclose(demo.positions[22:, 0], xs[22:])
    assert np.all(np.diff(demo.positions[:, 0]) > 0)


def test_no_states_is_a_typed_error_that_lists_the_topics(tmp_path):
    path = tmp_path / "empty.mcap"
    with Recorder(path) as rec:
        rec.write_message(keys.robot_key(ROBOT, keys.CMD_GRIPPER), gripper(0, CLOSE), T0)
    with pytest.raises(DemoError, match=r"empty.mcap: no state messages \(cascade.RobotState\); topics found: "
                                        r"cascade/v1/arm1/cmd/gripper \(cascade.GripperCommand\)"):
        read_demo(path)


def test_other_unusable_recordings_are_typed_errors(tmp_path):
    still = write(tmp_path / "still.mcap", np.full(20, 0.3))
    with pytest.raises(DemoError, match="the arm never moved"):
        read_demo(still)
    with pytest.raises(DemoError, match="holds one demonstration; index 1"):
        read_demo(write(tmp_path / "rec.mcap", path_x()), 1)
    back = np.r_[0.05 * np.arange(20), 0.05 * np.arange(20)]
    with pytest.raises(DemoError, match="robot time goes back from 0.950 s to 0.000 s"):
        read_demo(write(tmp_path / "reset.mcap", np.r_[path_x(0, 20), path_x(0, 20)], ts=back))
    two = tmp_path / "two.mcap"
    with Recorder(two) as rec:
        for robot in ("arm1", "arm2"):
            rec.write_message(keys.robot_key(robot, keys.STATE), state(0, 0.0, 0.3), T0)
    with pytest.raises(DemoError, match="states of 2 robots"):
        read_demo(two)
    (tmp_path / "text.mcap").write_text("not a recording")
    with pytest.raises(DemoError, match="not an MCAP file"):
        read_demo(tmp_path / "text.mcap")


def test_a_recording_cut_short_is_refused_and_reads_up_to_the_cut_once_recovered(tmp_path):
    """A recorder killed with kill -9 leaves a file without its summary. It used to train as if
    the demo ended at the cut; `cascade log recover` makes that choice explicit."""
    from service.logfile import recover
    from service.recorder import create_new

    full = write(tmp_path / "rec.mcap", path_x(), chunk_every=10)
    with open(full, "rb") as f:
        third_chunk = make_reader(f).get_summary().chunk_indexes[2].chunk_start_offset
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(full.read_bytes()[:third_chunk + 5])     # + 5: inside the third chunk
    with pytest.raises(DemoError, match=r"cut\.mcap: reading stopped near byte \d+: the file is truncated.*"
                                        r"cascade log recover"):
        read_demo(cut)
    with create_new(tmp_path / "open.mcap") as writing:       # the same bytes, their writer still at it
        writing.write(cut.read_bytes())
        writing.flush()
        with pytest.raises(DemoError, match=r"open\.mcap: it is still being recorded"):
            read_demo(tmp_path / "open.mcap")
    recover(cut, tmp_path / "recovered.mcap")
    demo = read_demo(tmp_path / "recovered.mcap")
    assert 10 < demo.frames < 42
    np.testing.assert_allclose(demo.positions[0, 0], 0.3)


def test_a_recording_with_a_damaged_chunk_is_refused_and_so_is_its_recovered_copy(tmp_path):
    # Reading goes on past a damaged chunk: the demo would interpolate over the missing states.
    from service.logfile import recover

    full = write(tmp_path / "rec.mcap", path_x(), chunk_every=10)
    with open(full, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    data = bytearray(full.read_bytes())
    data[chunks[1].chunk_start_offset + chunks[1].chunk_length - 8] ^= 0xFF
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(data)
    with pytest.raises(DemoError, match=r"states are missing from the recording \(bytes \d+-\d+ skipped.*record the "
                                        r"demonstration again"):
        read_demo(damaged)
    recover(damaged, tmp_path / "recovered.mcap")
    with pytest.raises(DemoError, match=r"states are missing.*a recovered copy"):
        read_demo(tmp_path / "recovered.mcap")
    at_boundary = tmp_path / "boundary.mcap"          # killed between two chunks: cut short all the same
    at_boundary.write_bytes(full.read_bytes()[:chunks[2].chunk_start_offset])
    with pytest.raises(DemoError, match=r"the file is truncated.*cut short"):
        read_demo(at_boundary)


def raw(path, states: list[bytes], commands: list[bytes] = ()):
    """States (and gripper commands) as bytes, as any peer may put them on a recorded key."""
    with Recorder(path, flush_interval_s=None) as rec:
        for k, data in enumerate(states):
            rec.write(keys.robot_key(ROBOT, keys.STATE), demo_mcap.STATE_SCHEMA, data, T0 + k)
        for k, data in enumerate(commands):
            rec.write(keys.robot_key(ROBOT, keys.CMD_GRIPPER), demo_mcap.GRIPPER_SCHEMA, data, T0 + 100 + k)
    return path


def encoded(xs, ts=None, **change) -> list[bytes]:
    import json

    out = []
    for k, x in enumerate(xs):
        s = msgspec_json(state(k, float(0.05 * k if ts is None else ts[k]), float(x)))
        s.update(change)
        out.append(json.dumps(s).encode())
    return out


def msgspec_json(msg) -> dict:
    import msgspec

    return msgspec.json.decode(m.encode(msg))


@pytest.mark.parametrize("case, says", [
    ("seq", "is not a robot state"), ("joints", "at least one"), ("command", "not a number from -1 to 1"),
    ("deep", "is not a robot state"), ("jump", "a clock jump"),
])
def test_hostile_recordings_are_demo_errors_not_tracebacks(tmp_path, case, says):
    xs = path_x()
    states, commands = encoded(xs), [b'{"command": 0.5}']
    if case == "seq":
        states[3] = states[3].replace(b'"seq": 3', b'"seq": 1e999')
    elif case == "joints":
        states = encoded(xs, joints={"name": [], "position": [], "velocity": []})
    elif case == "command":
        commands = [b'{"command": ' + b"1" * 400 + b"}"]
    elif case == "deep":
        states[2] = b"[" * 200_000 + b"]" * 200_000
    elif case == "jump":
        ts = 1e-6 * np.arange(len(xs))
        ts[25:] += 1e6                            # mid-motion: 10^12 frames to resample
        states = encoded(xs, ts=ts)
    with pytest.raises(DemoError, match=says):
        read_demo(raw(tmp_path / f"{case}.mcap", states, commands))


def test_a_clock_that_stands_while_the_arm_moves_is_refused(tmp_path):
    # Every state with a repeated robot time was dropped: half the path went without a word.
    xs = path_x()
    ts = 0.05 * (np.arange(len(xs)) // 2)
    with pytest.raises(DemoError, match="robot time stands at .* while the joints move"):
        read_demo(write(tmp_path / "pairs.mcap", xs, ts=ts))


def test_an_orientation_that_is_no_unit_quaternion_is_refused_even_where_states_are_resampled(tmp_path):
    # Resampling normalised every orientation: (2, 0, 0, 0), or (0, 0, 0, 0) between two others, passed.
    path = tmp_path / "zero.mcap"
    xs = path_x()
    ts = 0.05 * np.delete(np.arange(len(xs) + 2), [10, 11])        # two states lost: resampled
    with Recorder(path, flush_interval_s=None) as rec:
        for k, x in enumerate(xs):
            s = state(k, float(ts[k]), float(x))
            if k == 25:
                s.ee_pose.pose.orientation.x = 0.0
            rec.write_message(keys.robot_key(ROBOT, keys.STATE), s, T0 + k)
    with pytest.raises(DemoError, match=r"the orientation of state 25 is not a unit quaternion \(norm 0\)"):
        read_demo(path)


def test_commands_beside_a_state_topic_without_a_slash_are_the_robot_s(tmp_path):
    path = tmp_path / "flat.mcap"
    xs = path_x()
    with Recorder(path, flush_interval_s=None) as rec:
        for k, x in enumerate(xs):
            rec.write_message("state", state(k, 0.05 * k, float(x)), T0 + k)
            if k == 20:
                rec.write_message("cmd_gripper", gripper(1, 1.0), T0 + k)
    assert CLOSE in read_demo(path).gripper          # the gripper command was ignored: open throughout

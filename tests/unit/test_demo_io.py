import json
from dataclasses import replace

import h5py
import numpy as np
import pytest

from skills.demo import CLOSE, OPEN, Demo
from skills.demo_io import example_demo_path, read_demo, write_demo_hdf5
from skills.errors import DemoError

N = 30


def _positions(n=N, d=3, seed=0):
    rng = np.random.default_rng(seed)
    return np.cumsum(rng.normal(0, 0.01, size=(n, d)), axis=0) + 0.4


def _quats(n=N):
    yaw = np.linspace(0, 0.5, n)
    return np.stack([np.cos(yaw / 2), np.sin(yaw / 2), np.zeros(n), np.zeros(n)], axis=1)


def _gripper(n=N, close_at=10, open_at=20):
    g = np.full(n, OPEN)
    g[close_at:open_at] = CLOSE
    return g


def _write_raw(path, demos, env_args=None):
    """demos: list of dicts of dataset path -> array, plus optional 'attrs'."""
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        if env_args is not None:
            data.attrs["env_args"] = json.dumps(env_args)
        for i, fields in demos.items():
            g = data.create_group(f"demo_{i}")
            for key, value in fields.items():
                if key == "attrs":
                    g.attrs.update(value)
                else:
                    g.create_dataset(key, data=value)
    return path


@pytest.fixture
def demo():
    return Demo(positions=_positions(), orientations=_quats(), gripper=_gripper(), dt=0.1)


def test_round_trip(tmp_path, demo):
    other = Demo(positions=_positions(seed=1), orientations=None, gripper=_gripper(close_at=3, open_at=N),
                 dt=0.05)
    path = write_demo_hdf5(tmp_path / "two.hdf5", [demo, other])
    for i, original in enumerate([demo, other]):
        back = read_demo(path, i)
        np.testing.assert_allclose(back.positions, original.positions)
        np.testing.assert_array_equal(back.gripper, original.gripper)
        assert back.dt == pytest.approx(original.dt)
        assert f"demo_{i}" in back.source and "two.hdf5" in back.source
    np.testing.assert_allclose(read_demo(path, 0).orientations, demo.orientations)
    assert read_demo(path, 1).orientations is None
    with h5py.File(path) as f:
        assert f["data"].attrs["total"] == 2 * N
        assert json.loads(f["data"].attrs["env_args"])["env_kwargs"]["control_freq"] == 10
        assert f["data/demo_0"].attrs["num_samples"] == N
        actions = f["data/demo_0/actions"][()]
        assert actions.shape == (N, 7)
        np.testing.assert_allclose(actions[:-1, :3], np.diff(demo.positions, axis=0))
        np.testing.assert_array_equal(actions[:, 6], demo.gripper)
        qpos = f["data/demo_0/obs/robot0_gripper_qpos"][()]
        np.testing.assert_allclose(qpos[0], [0.04, -0.04])
        np.testing.assert_allclose(qpos[15], [0.0, 0.0])


def test_write_single_demo_and_2d_refused(tmp_path, demo):
    back = read_demo(write_demo_hdf5(tmp_path / "one.h5", demo))
    np.testing.assert_allclose(back.positions, demo.positions)
    np.testing.assert_array_equal(back.gripper, demo.gripper)
    # the measured opening goes through (a made-up 0 mm read back as held_width 0: no grasp judged)
    opening = np.where(demo.gripper > 0, 0.03, 0.08)
    held = read_demo(write_demo_hdf5(tmp_path / "held.h5", replace(demo, fingers=opening)))
    np.testing.assert_allclose(held.fingers, opening)
    flat = Demo(positions=_positions(d=2), orientations=None, gripper=_gripper(), dt=0.1)
    with pytest.raises(DemoError, match="3-D"):
        write_demo_hdf5(tmp_path / "flat.hdf5", flat)


def test_choose_by_index_name_and_missing_index(tmp_path):
    path = _write_raw(tmp_path / "multi.hdf5", {
        0: {"obs/robot0_eef_pos": _positions(seed=0)},
        3: {"obs/robot0_eef_pos": _positions(seed=3)},
    })
    np.testing.assert_allclose(read_demo(path, "demo_3").positions, _positions(seed=3))
    np.testing.assert_allclose(read_demo(path, 1).positions, _positions(seed=3))   # the index counts demos
    with pytest.raises(DemoError, match=r"multi\.hdf5.*index 2.*it has 2 \(demo_0, demo_3\), indices 0\.\.1"):
        read_demo(path, 2)
    with pytest.raises(DemoError, match=r"multi\.hdf5.*ambiguous.*--demo demo_3"):
        read_demo(path, 3)                      # demo_3 exists but is index 1: say which
    with pytest.raises(DemoError, match=r"no demo named 'demo_7' in data; it has demo_0, demo_3"):
        read_demo(path, "demo_7")


def test_gripper_from_actions_sign(tmp_path):
    actions = np.zeros((N, 7))
    actions[:, 6] = np.where(_gripper() > 0, 1.0, -1.0)
    actions[:5, 6] = 0.0
    actions[12, 6] = 0.3
    path = _write_raw(tmp_path / "act.hdf5", {0: {"obs/robot0_eef_pos": _positions(), "actions": actions}})
    g = read_demo(path).gripper
    np.testing.assert_array_equal(g, _gripper())


def test_gripper_from_qpos_only(tmp_path):
    closed = _gripper() > 0
    width = np.where(closed, 0.005, 0.078) + np.linspace(0, 0.001, N)
    qpos = np.stack([width / 2, -width / 2], axis=1)
    path = _write_raw(tmp_path / "qpos.hdf5", {0: {"obs/robot0_eef_pos": _positions(),
                                                   "obs/robot0_gripper_qpos": qpos}})
    np.testing.assert_array_equal(read_demo(path).gripper, _gripper())


def test_the_finger_opening_is_kept_in_metres_and_gives_each_grasp_its_held_width(tmp_path):
    # What the hand held after a grasp: the executor checks a grasp against it (GRASP_EMPTY).
    from skills.segment import held_width, segment

    closed = _gripper() > 0
    width = np.where(closed, 0.03, 0.078)
    qpos = np.stack([width / 2, -width / 2], axis=1)
    path = _write_raw(tmp_path / "qpos.hdf5", {0: {"obs/robot0_eef_pos": _positions(),
                                                   "obs/robot0_gripper_qpos": qpos}})
    demo = read_demo(path)
    np.testing.assert_allclose(demo.fingers, width)
    segments = segment(demo)
    assert [s.gripper for s in segments] == [CLOSE, OPEN, 0.0]
    assert held_width(demo, segments, 0) == pytest.approx(0.03)
    assert held_width(demo, segments, 1) is None and held_width(demo, segments, 2) is None
    # finger columns in other units (a dataset's 0-255 gripper) still give the command, no width
    other = _write_raw(tmp_path / "units.hdf5", {0: {"obs/robot0_eef_pos": _positions(),
                                                     "obs/robot0_gripper_qpos": qpos * 4000}})
    odd = read_demo(other)
    assert odd.fingers is None and np.array_equal(odd.gripper, demo.gripper)


def test_qpos_that_barely_changes_is_open(tmp_path):
    qpos = np.stack([np.linspace(0.0395, 0.04, N), -np.linspace(0.0395, 0.04, N)], axis=1)
    path = _write_raw(tmp_path / "still.hdf5", {0: {"obs/robot0_eef_pos": _positions(),
                                                    "obs/robot0_gripper_qpos": qpos}})
    assert np.all(read_demo(path).gripper == OPEN)


def test_no_gripper_info_is_open_and_default_dt(tmp_path):
    path = _write_raw(tmp_path / "bare.hdf5", {0: {"obs/robot0_eef_pos": _positions()}})
    demo = read_demo(path)
    assert np.all(demo.gripper == OPEN)
    assert demo.orientations is None
    assert demo.dt == pytest.approx(0.05)


def test_dt_from_env_args_and_quaternion_normalised(tmp_path):
    quats = _quats() * 1.0005
    path = _write_raw(tmp_path / "freq.hdf5", {0: {"obs/robot0_eef_pos": _positions(),
                                                   "obs/robot0_eef_quat": quats}},
                      env_args={"env_name": "Lift", "env_kwargs": {"control_freq": 10}})
    demo = read_demo(path)
    assert demo.dt == pytest.approx(0.1)
    np.testing.assert_allclose(np.linalg.norm(demo.orientations, axis=1), 1.0)


def test_npz_long_names(tmp_path):
    actions = np.zeros((N, 7))
    actions[:, 6] = _gripper()
    path = tmp_path / "long.npz"
    np.savez(path, robot0_eef_pos=_positions(), robot0_eef_quat=_quats(), actions=actions, dt=0.1)
    demo = read_demo(path)
    np.testing.assert_allclose(demo.positions, _positions())
    np.testing.assert_allclose(demo.orientations, _quats())
    np.testing.assert_array_equal(demo.gripper, _gripper())
    assert demo.dt == pytest.approx(0.1)


def test_npz_short_names_2d(tmp_path):
    path = tmp_path / "short.npz"
    np.savez(path, positions=_positions(d=2), gripper=_gripper(), dt=np.array(0.02))
    demo = read_demo(path)
    assert demo.dim == 2 and demo.orientations is None
    np.testing.assert_array_equal(demo.gripper, _gripper())
    assert demo.dt == pytest.approx(0.02)
    np.savez(tmp_path / "pos_only.npz", positions=_positions())
    assert np.all(read_demo(tmp_path / "pos_only.npz").gripper == OPEN)


def _bad_hdf5_cases():
    nan_pos = _positions()
    nan_pos[7, 1] = np.nan
    nan_actions = np.zeros((N, 7))
    nan_actions[4, 6] = np.nan
    nan_qpos = np.full((N, 2), 0.04)
    nan_qpos[2, 0] = np.nan
    return {
        "missing_pos": ({0: {"obs/robot0_eef_quat": _quats()}}, "robot0_eef_pos"),
        "nan_pos": ({0: {"obs/robot0_eef_pos": nan_pos}}, "NaN"),
        "nan_actions": ({0: {"obs/robot0_eef_pos": _positions(), "actions": nan_actions}}, "actions.*NaN"),
        "nan_qpos": ({0: {"obs/robot0_eef_pos": _positions(), "obs/robot0_gripper_qpos": nan_qpos}}, "NaN"),
        "pos_2d": ({0: {"obs/robot0_eef_pos": _positions(d=2)}}, "shape"),
        "pos_1d": ({0: {"obs/robot0_eef_pos": np.zeros(N)}}, "shape"),
        "quat_shape": ({0: {"obs/robot0_eef_pos": _positions(), "obs/robot0_eef_quat": _quats()[:, :3]}}, "shape"),
        "actions_length": ({0: {"obs/robot0_eef_pos": _positions(), "actions": np.zeros((N - 1, 7))}}, "shape"),
        "quat_not_unit": ({0: {"obs/robot0_eef_pos": _positions(), "obs/robot0_eef_quat": _quats() * 2}}, "unit"),
        "too_few": ({0: {"obs/robot0_eef_pos": _positions(n=3)}}, "at least"),
        "huge_pos": ({0: {"obs/robot0_eef_pos": _positions() * 1e306}}, "check the units"),
        "millimetres": ({0: {"obs/robot0_eef_pos": _positions() * 1000}}, "are these millimetres"),
        "bad_dt": ({0: {"obs/robot0_eef_pos": _positions(), "attrs": {"dt": -1.0}}}, "dt"),
    }


@pytest.mark.parametrize("case", sorted(_bad_hdf5_cases()))
def test_bad_hdf5_gives_demo_error_naming_file(tmp_path, case):
    demos, pattern = _bad_hdf5_cases()[case]
    path = _write_raw(tmp_path / f"bad_{case}.hdf5", demos)
    with pytest.raises(DemoError, match=pattern) as info:
        read_demo(path)
    assert f"bad_{case}.hdf5" in str(info.value)
    assert "demo_0" in str(info.value)


def test_missing_data_group(tmp_path):
    path = tmp_path / "nodata.hdf5"
    with h5py.File(path, "w") as f:
        f.create_dataset("something", data=np.zeros(3))
    with pytest.raises(DemoError, match=r"nodata\.hdf5.*'data' group"):
        read_demo(path)


def test_not_an_hdf5_file(tmp_path):
    path = tmp_path / "fake.hdf5"
    path.write_text("hello, not hdf5")
    with pytest.raises(DemoError, match=r"fake\.hdf5.*not an HDF5 file"):
        read_demo(path)


def test_bad_npz(tmp_path):
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a zip archive at all")
    with pytest.raises(DemoError, match=r"garbage\.npz"):
        read_demo(garbage)
    nokey = tmp_path / "nokey.npz"
    np.savez(nokey, something=np.zeros((N, 3)))
    with pytest.raises(DemoError, match=r"nokey\.npz.*missing.*robot0_eef_pos"):
        read_demo(nokey)
    pickled = tmp_path / "pickled.npz"
    np.savez(pickled, positions=np.array([object()] * N, dtype=object))
    with pytest.raises(DemoError, match=r"pickled\.npz"):
        read_demo(pickled)
    nan_gripper = tmp_path / "nan_gripper.npz"
    np.savez(nan_gripper, positions=_positions(), gripper=np.full(N, np.nan))
    with pytest.raises(DemoError, match=r"nan_gripper\.npz.*NaN"):
        read_demo(nan_gripper)
    with pytest.raises(DemoError, match=r"nokey\.npz.*index 2"):
        read_demo(nokey, 2)


def test_unknown_suffix(tmp_path):
    path = tmp_path / "demo.csv"
    path.write_text("1,2,3\n")
    with pytest.raises(DemoError, match=r"demo\.csv.*\.hdf5, \.h5, \.npz"):
        read_demo(path)


def test_missing_file(tmp_path):
    with pytest.raises(DemoError, match=r"absent\.hdf5.*does not exist"):
        read_demo(tmp_path / "absent.hdf5")


def test_shipped_example():
    path = example_demo_path()
    assert path.is_file() and path.stat().st_size < 100_000
    demo = read_demo(path)
    assert 180 <= demo.frames <= 220
    assert demo.dim == 3
    assert demo.dt == pytest.approx(0.05)
    np.testing.assert_allclose(np.linalg.norm(demo.orientations, axis=1), 1.0, atol=1e-9)
    toggles = np.flatnonzero(np.diff(demo.gripper)) + 1
    assert len(toggles) == 2
    assert demo.gripper[0] == OPEN
    assert demo.gripper[toggles[0]] == CLOSE and demo.gripper[toggles[1]] == OPEN
    lo, hi = demo.positions.min(axis=0), demo.positions.max(axis=0)
    assert np.all(lo >= [0.3, -0.3, 0.02]) and np.all(hi <= [0.7, 0.3, 0.5])


def test_odd_but_readable_hdf5_files_read_or_fail_as_demo_errors(tmp_path):
    pos = {"obs/robot0_eef_pos": _positions()}
    listless = _write_raw(tmp_path / "listless.hdf5", {0: pos}, env_args={"env_kwargs": []})
    assert read_demo(listless).dt == pytest.approx(0.05)          # no control_freq: the default
    deep = _write_raw(tmp_path / "deep.hdf5", {0: pos})
    with h5py.File(deep, "a") as f:
        f["data"].attrs["env_args"] = "[" * 100_000 + "]" * 100_000
    with pytest.raises(DemoError, match=r"deep\.hdf5.*env_args.*not valid JSON"):
        read_demo(deep)
    odd = _write_raw(tmp_path / "odd.hdf5", {0: pos})
    with h5py.File(odd, "a") as f:
        f["data"].create_group("demo_²")                # str.isdigit() takes it, int() does not
        f.create_group("mask").create_dataset("bad", data=np.array([b"\xff\xfe"]))
    assert read_demo(odd).frames == N
    with pytest.raises(DemoError, match=r"mask/bad lists"):
        read_demo(odd, filter_key="bad")


def test_npz_cut_short_or_with_an_object_dt_or_no_frames_is_a_demo_error(tmp_path):
    whole = tmp_path / "whole.npz"
    np.savez(whole, positions=_positions(), robot0_gripper_qpos=np.full((N, 2), 0.04))
    cut = tmp_path / "cut.npz"
    cut.write_bytes(whole.read_bytes()[:-200])
    with pytest.raises(DemoError, match=r"cut\.npz"):
        read_demo(cut)
    object_dt = tmp_path / "object_dt.npz"
    np.savez(object_dt, positions=_positions(), dt=np.array([0.1], dtype=object))
    with pytest.raises(DemoError, match=r"object_dt\.npz: dt holds object values, not integer or floating-point"):
        read_demo(object_dt)
    empty = tmp_path / "empty.npz"
    np.savez(empty, positions=np.zeros((0, 3)), robot0_gripper_qpos=np.zeros((0, 2)))
    with pytest.raises(DemoError, match=r"empty\.npz: 0 frames"):
        read_demo(empty)


def test_a_demo_that_is_a_dataset_or_a_link_to_nothing_is_a_demo_error(tmp_path):
    not_group = tmp_path / "not_group.hdf5"
    with h5py.File(not_group, "w") as f:
        f.create_group("data").create_dataset("demo_0", data=np.zeros(3))
    dangling = tmp_path / "dangling.hdf5"
    with h5py.File(dangling, "w") as f:
        f.create_group("data")["demo_0"] = h5py.SoftLink("/nowhere")
    for path in (not_group, dangling):
        with pytest.raises(DemoError, match="no demos in data"):
            read_demo(path)
    external = tmp_path / "external.hdf5"
    with h5py.File(external, "w") as f:
        f.create_group("data/demo_0/obs")["robot0_eef_pos"] = h5py.ExternalLink(str(tmp_path / "gone.h5"), "/x")
    with pytest.raises(DemoError, match="obs/robot0_eef_pos is a link to another file"):
        read_demo(external)


@pytest.mark.parametrize("suffix", [".npz", ".hdf5"])
def test_any_few_flipped_bytes_in_a_demo_file_read_or_are_a_demo_error(tmp_path, suffix):
    """Seeded byte flips anywhere in the file: zipfile's and HDF5's own errors on a damaged
    structure (an unknown compression method, 'encrypted', a link iteration that failed, names
    that come back as bytes) are DemoErrors, never another exception."""
    import random

    source = tmp_path / f"demo{suffix}"
    if suffix == ".npz":
        np.savez(source, positions=_positions(), gripper=_gripper(), dt=np.array(0.05))
    else:
        write_demo_hdf5(source, Demo(positions=_positions(), orientations=_quats(), gripper=_gripper(), dt=0.05))
    data = source.read_bytes()
    broken = tmp_path / f"broken{suffix}"
    for trial in range(200):
        rng = random.Random(trial)
        damaged = bytearray(data)
        for _ in range(rng.randrange(1, 4)):
            damaged[rng.randrange(len(damaged))] ^= rng.randrange(1, 256)
        broken.write_bytes(damaged)
        try:
            demo = read_demo(broken)
        except DemoError:
            continue
        assert demo.frames == N


def test_a_demo_made_in_python_keeps_unit_quaternions_and_trains_into_a_storable_skill(tmp_path):
    # Off unit length by 5e-4 (within what is accepted) it trained, and saving it then failed: a
    # stored subgoal orientation must be a unit quaternion.
    from skills import TrainConfig, learn
    from tests.conftest import pick_place_positions

    positions, gripper = pick_place_positions()
    demo = Demo(positions, np.tile([0.0, 0.0, 0.0, 1.0005], (len(positions), 1)), gripper, 0.05)
    np.testing.assert_allclose(np.linalg.norm(demo.orientations, axis=1), 1.0)
    cascade = learn.save(learn.train(demo, TrainConfig(epochs=50)), tmp_path, "pick")
    assert all(abs(np.linalg.norm(s["orientation"]) - 1.0) < 1e-12 for s in cascade.manifest["segments"])


def test_a_demo_longer_than_the_waypoint_search_can_take_is_refused_saying_how_to_shorten_it():
    from skills.demo import MAX_FRAMES

    n = MAX_FRAMES + 1
    with pytest.raises(DemoError, match=r"20,001 frames.*cascade record --rate"):
        Demo(np.linspace([0.0, 0.0, 0.0], [0.3, 0.2, 0.1], n), None, -np.ones(n), 0.001)


def _fingers(n=N):
    closed = _gripper(n) > 0
    return np.stack([np.where(closed, 0.01, 0.04), np.where(closed, -0.01, -0.04)], axis=1)


def test_data_outside_the_file_is_refused_without_reading_it(tmp_path):
    # A link or external storage on a FIFO blocked for ever; on /dev/zero it read as zeros.
    import os

    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    stored = tmp_path / "stored.hdf5"
    with h5py.File(stored, "w") as f:
        f.create_dataset("data/demo_0/obs/robot0_eef_pos", shape=(N, 3), dtype="f8", external=[(str(fifo), 0, N * 24)])
    with pytest.raises(DemoError, match="keeps its data outside the file"):
        read_demo(stored)
    linked = _write_raw(tmp_path / "linked.hdf5", {0: {"obs/robot0_eef_pos": _positions()}})
    with h5py.File(linked, "a") as f:
        f["data/demo_1"] = h5py.ExternalLink(str(fifo), "/x")         # another demo: read demo 0 all the same
    assert read_demo(linked, 0).frames == N
    with pytest.raises(DemoError, match="no demo with index 1"):
        read_demo(linked, 1)


@pytest.mark.parametrize("column, make, said", [
    ("obs/robot0_eef_pos", lambda: _positions() > 0.4, "holds bool values"),
    ("obs/robot0_eef_pos", lambda: _positions() + 0j, "holds complex128 values"),
    ("actions", lambda: np.zeros((N, 3)), r"actions must have shape \(30, 7\)"),
])
def test_columns_that_would_be_coerced_or_misread_are_refused(tmp_path, column, make, said):
    fields = {"obs/robot0_eef_pos": _positions(), "obs/robot0_gripper_qpos": _fingers()}
    fields[column] = make()
    with pytest.raises(DemoError, match=said):
        read_demo(_write_raw(tmp_path / "x.hdf5", {0: fields}))


def test_declared_sizes_are_refused_before_they_are_read(tmp_path):
    # A 19 KB HDF5 file declared 48 GiB; an npz header 2 TiB: a MemoryError either way.
    path = tmp_path / "huge.hdf5"
    with h5py.File(path, "w") as f:
        f.create_dataset("data/demo_0/obs/robot0_eef_pos", shape=(2**31, 3), dtype="f8", chunks=(1024, 3))
    with pytest.raises(DemoError, match=r"has shape \(2147483648, 3\): more than a demonstration"):
        read_demo(path)
    npz = tmp_path / "huge.npz"
    np.savez(npz, positions=_positions())
    import zipfile

    with zipfile.ZipFile(npz, "w") as z:          # a header that declares 10**11 rows, and no data
        header = np.lib.format.header_data_from_array_1_0(_positions())
        header["shape"] = (10**11, 3)
        with z.open("positions.npy", "w") as member:
            np.lib.format.write_array_header_1_0(member, header)
    with pytest.raises(DemoError, match=r"positions has shape \(100000000000, 3\)"):
        read_demo(npz)


def test_two_names_for_one_demo_number_are_refused(tmp_path):
    # Which one was index 1 depended on the hash seed.
    path = _write_raw(tmp_path / "x.hdf5", {"1": {"obs/robot0_eef_pos": _positions()},
                                            "01": {"obs/robot0_eef_pos": _positions()}})
    with pytest.raises(DemoError, match="demo_01 and demo_1 are both demo number 1"):
        read_demo(path, 1)


def test_an_npz_gripper_column_is_a_command_and_agrees_with_the_fingers(tmp_path):
    widths = tmp_path / "widths.npz"
    np.savez(widths, positions=_positions(), gripper=np.where(_gripper() > 0, 0.02, 0.08))
    with pytest.raises(DemoError, match="gripper must hold commands"):
        read_demo(widths)
    inverted = tmp_path / "inverted.npz"
    np.savez(inverted, positions=_positions(), gripper=-_gripper(), robot0_gripper_qpos=_fingers())
    with pytest.raises(DemoError, match="the gripper command in gripper .*disagrees with the finger opening"):
        read_demo(inverted)
    np.testing.assert_array_equal(read_demo(inverted, gripper_sign="invert").gripper, _gripper())


@pytest.mark.parametrize("dt, said", [(1e300, "a time step of 1e[+]300 s is no robot's"),
                                      (1e-300, "a time step of 1e-300 s"), (True, "dt attribute must be a number")])
def test_a_time_step_no_robot_has_is_refused(tmp_path, dt, said):
    path = _write_raw(tmp_path / "dt.hdf5", {0: {"obs/robot0_eef_pos": _positions(), "attrs": {"dt": dt}}})
    with pytest.raises(DemoError, match=said):
        read_demo(path)

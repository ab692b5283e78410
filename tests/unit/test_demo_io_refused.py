"""Demo files that are malformed, damaged, implausible or too large, and over-long demos: each a
DemoError that says what is wrong."""

import h5py
import numpy as np
import pytest

from skills.demo import Demo
from skills.demo_io import read_demo, write_demo_hdf5
from skills.errors import DemoError
from tests.demo_files import N, gripper_commands, walk_positions, yaw_quats, write_raw


def _bad_hdf5_cases():
    nan_pos = walk_positions()
    nan_pos[7, 1] = np.nan
    nan_actions = np.zeros((N, 7))
    nan_actions[4, 6] = np.nan
    nan_qpos = np.full((N, 2), 0.04)
    nan_qpos[2, 0] = np.nan
    return {
        "missing_pos": ({0: {"obs/robot0_eef_quat": yaw_quats()}}, "robot0_eef_pos"),
        "nan_pos": ({0: {"obs/robot0_eef_pos": nan_pos}}, "NaN"),
        "nan_actions": ({0: {"obs/robot0_eef_pos": walk_positions(), "actions": nan_actions}}, "actions.*NaN"),
        "nan_qpos": ({0: {"obs/robot0_eef_pos": walk_positions(), "obs/robot0_gripper_qpos": nan_qpos}}, "NaN"),
        "pos_2d": ({0: {"obs/robot0_eef_pos": walk_positions(d=2)}}, "shape"),
        "pos_1d": ({0: {"obs/robot0_eef_pos": np.zeros(N)}}, "shape"),
        "quat_shape": ({0: {"obs/robot0_eef_pos": walk_positions(), "obs/robot0_eef_quat": yaw_quats()[:, :3]}},
                       "shape"),
        "actions_length": ({0: {"obs/robot0_eef_pos": walk_positions(), "actions": np.zeros((N - 1, 7))}}, "shape"),
        "quat_not_unit": ({0: {"obs/robot0_eef_pos": walk_positions(), "obs/robot0_eef_quat": yaw_quats() * 2}},
                          "unit"),
        "too_few": ({0: {"obs/robot0_eef_pos": walk_positions(n=3)}}, "at least"),
        "huge_pos": ({0: {"obs/robot0_eef_pos": walk_positions() * 1e306}}, "check the units"),
        "millimetres": ({0: {"obs/robot0_eef_pos": walk_positions() * 1000}}, "are these millimetres"),
        "bad_dt": ({0: {"obs/robot0_eef_pos": walk_positions(), "attrs": {"dt": -1.0}}}, "dt"),
    }


@pytest.mark.parametrize("case", sorted(_bad_hdf5_cases()))
def test_bad_hdf5_gives_demo_error_naming_file(tmp_path, case):
    demos, pattern = _bad_hdf5_cases()[case]
    path = write_raw(tmp_path / f"bad_{case}.hdf5", demos)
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
    np.savez(nan_gripper, positions=walk_positions(), gripper=np.full(N, np.nan))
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


def test_odd_but_readable_hdf5_files_read_or_fail_as_demo_errors(tmp_path):
    pos = {"obs/robot0_eef_pos": walk_positions()}
    listless = write_raw(tmp_path / "listless.hdf5", {0: pos}, env_args={"env_kwargs": []})
    assert read_demo(listless).dt == pytest.approx(0.05)          # no control_freq: the default
    deep = write_raw(tmp_path / "deep.hdf5", {0: pos})
    with h5py.File(deep, "a") as f:
        f["data"].attrs["env_args"] = "[" * 100_000 + "]" * 100_000
    with pytest.raises(DemoError, match=r"deep\.hdf5.*env_args.*not valid JSON"):
        read_demo(deep)
    odd = write_raw(tmp_path / "odd.hdf5", {0: pos})
    with h5py.File(odd, "a") as f:
        f["data"].create_group("demo_²")                # str.isdigit() takes it, int() does not
        f.create_group("mask").create_dataset("bad", data=np.array([b"\xff\xfe"]))
    assert read_demo(odd).frames == N
    with pytest.raises(DemoError, match=r"mask/bad lists"):
        read_demo(odd, filter_key="bad")


def test_npz_cut_short_or_with_an_object_dt_or_no_frames_is_a_demo_error(tmp_path):
    whole = tmp_path / "whole.npz"
    np.savez(whole, positions=walk_positions(), robot0_gripper_qpos=np.full((N, 2), 0.04))
    cut = tmp_path / "cut.npz"
    cut.write_bytes(whole.read_bytes()[:-200])
    with pytest.raises(DemoError, match=r"cut\.npz"):
        read_demo(cut)
    object_dt = tmp_path / "object_dt.npz"
    np.savez(object_dt, positions=walk_positions(), dt=np.array([0.1], dtype=object))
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
        np.savez(source, positions=walk_positions(), gripper=gripper_commands(), dt=np.array(0.05))
    else:
        write_demo_hdf5(source, Demo(positions=walk_positions(), orientations=yaw_quats(), gripper=gripper_commands(),
                                     dt=0.05))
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


def test_a_demo_longer_than_the_waypoint_search_can_take_is_refused_saying_how_to_shorten_it():
    from skills.demo import MAX_FRAMES

    n = MAX_FRAMES + 1
    with pytest.raises(DemoError, match=r"20,001 frames.*cascade record --rate"):
        Demo(np.linspace([0.0, 0.0, 0.0], [0.3, 0.2, 0.1], n), None, -np.ones(n), 0.001)


def _fingers(n=N):
    closed = gripper_commands(n) > 0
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
    linked = write_raw(tmp_path / "linked.hdf5", {0: {"obs/robot0_eef_pos": walk_positions()}})
    with h5py.File(linked, "a") as f:
        f["data/demo_1"] = h5py.ExternalLink(str(fifo), "/x")         # another demo: read demo 0 all the same
    assert read_demo(linked, 0).frames == N
    with pytest.raises(DemoError, match="no demo with index 1"):
        read_demo(linked, 1)


@pytest.mark.parametrize("column, make, said", [
    ("obs/robot0_eef_pos", lambda: walk_positions() > 0.4, "holds bool values"),
    ("obs/robot0_eef_pos", lambda: walk_positions() + 0j, "holds complex128 values"),
    ("actions", lambda: np.zeros((N, 3)), r"actions must have shape \(30, 7\)"),
])
def test_columns_that_would_be_coerced_or_misread_are_refused(tmp_path, column, make, said):
    fields = {"obs/robot0_eef_pos": walk_positions(), "obs/robot0_gripper_qpos": _fingers()}
    fields[column] = make()
    with pytest.raises(DemoError, match=said):
        read_demo(write_raw(tmp_path / "x.hdf5", {0: fields}))


def test_declared_sizes_are_refused_before_they_are_read(tmp_path):
    # A 19 KB HDF5 file declared 48 GiB; an npz header 2 TiB: a MemoryError either way.
    path = tmp_path / "huge.hdf5"
    with h5py.File(path, "w") as f:
        f.create_dataset("data/demo_0/obs/robot0_eef_pos", shape=(2**31, 3), dtype="f8", chunks=(1024, 3))
    with pytest.raises(DemoError, match=r"has shape \(2147483648, 3\): more than a demonstration"):
        read_demo(path)
    npz = tmp_path / "huge.npz"
    np.savez(npz, positions=walk_positions())
    import zipfile

    with zipfile.ZipFile(npz, "w") as z:          # a header that declares 10**11 rows, and no data
        header = np.lib.format.header_data_from_array_1_0(walk_positions())
        header["shape"] = (10**11, 3)
        with z.open("positions.npy", "w") as member:
            np.lib.format.write_array_header_1_0(member, header)
    with pytest.raises(DemoError, match=r"positions has shape \(100000000000, 3\)"):
        read_demo(npz)


def test_two_names_for_one_demo_number_are_refused(tmp_path):
    # Which one was index 1 depended on the hash seed.
    path = write_raw(tmp_path / "x.hdf5", {"1": {"obs/robot0_eef_pos": walk_positions()},
                                            "01": {"obs/robot0_eef_pos": walk_positions()}})
    with pytest.raises(DemoError, match="demo_01 and demo_1 are both demo number 1"):
        read_demo(path, 1)


def test_an_npz_gripper_column_is_a_command_and_agrees_with_the_fingers(tmp_path):
    widths = tmp_path / "widths.npz"
    np.savez(widths, positions=walk_positions(), gripper=np.where(gripper_commands() > 0, 0.02, 0.08))
    with pytest.raises(DemoError, match="gripper must hold commands"):
        read_demo(widths)
    inverted = tmp_path / "inverted.npz"
    np.savez(inverted, positions=walk_positions(), gripper=-gripper_commands(), robot0_gripper_qpos=_fingers())
    with pytest.raises(DemoError, match="the gripper command in gripper .*disagrees with the finger opening"):
        read_demo(inverted)
    np.testing.assert_array_equal(read_demo(inverted, gripper_sign="invert").gripper, gripper_commands())


@pytest.mark.parametrize("dt, said", [(1e300, "a time step of 1e[+]300 s is no robot's"),
                                      (1e-300, "a time step of 1e-300 s"), (True, "dt attribute must be a number")])
def test_a_time_step_no_robot_has_is_refused(tmp_path, dt, said):
    path = write_raw(tmp_path / "dt.hdf5", {0: {"obs/robot0_eef_pos": walk_positions(), "attrs": {"dt": dt}}})
    with pytest.raises(DemoError, match=said):
        read_demo(path)

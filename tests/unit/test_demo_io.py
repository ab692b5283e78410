"""Demo files read and written: robomimic HDF5 and npz layouts, demo choice, gripper, fingers and dt,
the shipped example."""

import json
from dataclasses import replace

import h5py
import numpy as np
import pytest

from skills.demo import CLOSE, OPEN, Demo
from skills.demo_io import example_demo_path, read_demo, write_demo_hdf5
from skills.errors import DemoError
from tests.demo_files import N, gripper_commands, walk_positions, yaw_quats, write_raw


@pytest.fixture
def demo():
    return Demo(positions=walk_positions(), orientations=yaw_quats(), gripper=gripper_commands(), dt=0.1)


def test_round_trip(tmp_path, demo):
    other = Demo(positions=walk_positions(seed=1), orientations=None, gripper=gripper_commands(close_at=3, open_at=N),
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
    flat = Demo(positions=walk_positions(d=2), orientations=None, gripper=gripper_commands(), dt=0.1)
    with pytest.raises(DemoError, match="3-D"):
        write_demo_hdf5(tmp_path / "flat.hdf5", flat)


def test_choose_by_index_name_and_missing_index(tmp_path):
    path = write_raw(tmp_path / "multi.hdf5", {
        0: {"obs/robot0_eef_pos": walk_positions(seed=0)},
        3: {"obs/robot0_eef_pos": walk_positions(seed=3)},
    })
    np.testing.assert_allclose(read_demo(path, "demo_3").positions, walk_positions(seed=3))
    np.testing.assert_allclose(read_demo(path, 1).positions, walk_positions(seed=3))   # the index counts demos
    with pytest.raises(DemoError, match=r"multi\.hdf5.*index 2.*it has 2 \(demo_0, demo_3\), indices 0\.\.1"):
        read_demo(path, 2)
    with pytest.raises(DemoError, match=r"multi\.hdf5.*ambiguous.*--demo demo_3"):
        read_demo(path, 3)                      # demo_3 exists but is index 1: say which
    with pytest.raises(DemoError, match=r"no demo named 'demo_7' in data; it has demo_0, demo_3"):
        read_demo(path, "demo_7")


def test_gripper_from_actions_sign(tmp_path):
    actions = np.zeros((N, 7))
    actions[:, 6] = np.where(gripper_commands() > 0, 1.0, -1.0)
    actions[:5, 6] = 0.0
    actions[12, 6] = 0.3
    path = write_raw(tmp_path / "act.hdf5", {0: {"obs/robot0_eef_pos": walk_positions(), "actions": actions}})
    g = read_demo(path).gripper
    np.testing.assert_array_equal(g, gripper_commands())


def test_gripper_from_qpos_only(tmp_path):
    closed = gripper_commands() > 0
    width = np.where(closed, 0.005, 0.078) + np.linspace(0, 0.001, N)
    qpos = np.stack([width / 2, -width / 2], axis=1)
    path = write_raw(tmp_path / "qpos.hdf5", {0: {"obs/robot0_eef_pos": walk_positions(),
                                                   "obs/robot0_gripper_qpos": qpos}})
    np.testing.assert_array_equal(read_demo(path).gripper, gripper_commands())


def test_the_finger_opening_is_kept_in_metres_and_gives_each_grasp_its_held_width(tmp_path):
    # What the hand held after a grasp: the executor checks a grasp against it (GRASP_EMPTY).
    from skills.segment import held_width, segment

    closed = gripper_commands() > 0
    width = np.where(closed, 0.03, 0.078)
    qpos = np.stack([width / 2, -width / 2], axis=1)
    path = write_raw(tmp_path / "qpos.hdf5", {0: {"obs/robot0_eef_pos": walk_positions(),
                                                   "obs/robot0_gripper_qpos": qpos}})
    demo = read_demo(path)
    np.testing.assert_allclose(demo.fingers, width)
    segments = segment(demo)
    assert [s.gripper for s in segments] == [CLOSE, OPEN, 0.0]
    assert held_width(demo, segments, 0) == pytest.approx(0.03)
    assert held_width(demo, segments, 1) is None and held_width(demo, segments, 2) is None
    # finger columns in other units (a dataset's 0-255 gripper) still give the command, no width
    other = write_raw(tmp_path / "units.hdf5", {0: {"obs/robot0_eef_pos": walk_positions(),
                                                     "obs/robot0_gripper_qpos": qpos * 4000}})
    odd = read_demo(other)
    assert odd.fingers is None and np.array_equal(odd.gripper, demo.gripper)


def test_qpos_that_barely_changes_is_open(tmp_path):
    qpos = np.stack([np.linspace(0.0395, 0.04, N), -np.linspace(0.0395, 0.04, N)], axis=1)
    path = write_raw(tmp_path / "still.hdf5", {0: {"obs/robot0_eef_pos": walk_positions(),
                                                    "obs/robot0_gripper_qpos": qpos}})
    assert np.all(read_demo(path).gripper == OPEN)


def test_no_gripper_info_is_open_and_default_dt(tmp_path):
    path = write_raw(tmp_path / "bare.hdf5", {0: {"obs/robot0_eef_pos": walk_positions()}})
    demo = read_demo(path)
    assert np.all(demo.gripper == OPEN)
    assert demo.orientations is None
    assert demo.dt == pytest.approx(0.05)


def test_dt_from_env_args_and_quaternion_normalised(tmp_path):
    quats = yaw_quats() * 1.0005
    path = write_raw(tmp_path / "freq.hdf5", {0: {"obs/robot0_eef_pos": walk_positions(),
                                                   "obs/robot0_eef_quat": quats}},
                      env_args={"env_name": "Lift", "env_kwargs": {"control_freq": 10}})
    demo = read_demo(path)
    assert demo.dt == pytest.approx(0.1)
    np.testing.assert_allclose(np.linalg.norm(demo.orientations, axis=1), 1.0)


def test_npz_long_names(tmp_path):
    actions = np.zeros((N, 7))
    actions[:, 6] = gripper_commands()
    path = tmp_path / "long.npz"
    np.savez(path, robot0_eef_pos=walk_positions(), robot0_eef_quat=yaw_quats(), actions=actions, dt=0.1)
    demo = read_demo(path)
    np.testing.assert_allclose(demo.positions, walk_positions())
    np.testing.assert_allclose(demo.orientations, yaw_quats())
    np.testing.assert_array_equal(demo.gripper, gripper_commands())
    assert demo.dt == pytest.approx(0.1)


def test_npz_short_names_2d(tmp_path):
    path = tmp_path / "short.npz"
    np.savez(path, positions=walk_positions(d=2), gripper=gripper_commands(), dt=np.array(0.02))
    demo = read_demo(path)
    assert demo.dim == 2 and demo.orientations is None
    np.testing.assert_array_equal(demo.gripper, gripper_commands())
    assert demo.dt == pytest.approx(0.02)
    np.savez(tmp_path / "pos_only.npz", positions=walk_positions())
    assert np.all(read_demo(tmp_path / "pos_only.npz").gripper == OPEN)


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

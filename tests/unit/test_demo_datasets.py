"""Demonstrations from real dataset layouts: LIBERO HDF5 (axis-angle), robosuite files that start
at demo_1 with robomimic masks, and the gripper-sign check; each trained through `cascade train`."""

import json

import h5py
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from skills.demo import CLOSE, OPEN
from skills.demo_io import read_demo, read_demo_with_origin
from skills.errors import DemoError
from tests.conftest import pick_place_positions
from tools.cli import main

POS, GRIP = pick_place_positions()          # 61 frames: open, closed 20..39, open
N = len(POS)
LAG = 2                                      # the fingers follow the command a few frames late


def rotvecs_down():
    """The hand pointing down: a half turn about a horizontal axis that swings; half-way the
    rotation vector flips to its negative (the same rotation), as LIBERO's do."""
    a = np.linspace(-0.4, 0.4, N)
    r = np.pi * np.stack([np.cos(a), np.sin(a), np.zeros(N)], axis=1)
    r[N // 2:] *= -1
    return r


def fingers(grip, lag=LAG, closed_width=0.02):
    """(N, 2) finger joints, +w/2 and -w/2, that follow `grip` `lag` frames late."""
    late = np.r_[np.full(lag, grip[0]), grip[:len(grip) - lag]]
    width = np.where(late > 0, closed_width, 0.08)
    return np.stack([width / 2, -width / 2], axis=1)


def actions(grip):
    a = np.zeros((len(grip), 7))
    a[:-1, :3] = np.diff(POS, axis=0) * 20
    a[:, 6] = grip
    return a


def libero_file(path, with_ee_pos=True, n_demos=2):
    """A LIBERO-layout file, as LIBERO's datasets have it (images shrunk to 4x4)."""
    env_args = {"type": 1, "env_name": "Libero_Tabletop_Manipulation", "problem_name": "libero_tabletop_manipulation",
                "bddl_file": "libero/bddl_files/libero_object/pick_up_the_ketchup.bddl",
                "env_kwargs": {"robots": ["Panda"], "controller": "OSC_POSE", "control_freq": 20}}
    problem_info = {"problem_name": "libero_tabletop_manipulation", "domain_name": "robosuite",
                    "language_instruction": "pick up the ketchup and place it in the basket"}
    rotvec = rotvecs_down()
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps(env_args)
        data.attrs["problem_info"] = json.dumps(problem_info)
        data.attrs["bddl_file_name"] = env_args["bddl_file"]
        data.attrs["num_demos"] = n_demos
        for i in range(n_demos):
            g = data.create_group(f"demo_{i}")
            g.attrs["num_samples"] = N
            pos = POS + 0.01 * i
            obs = g.create_group("obs")
            if with_ee_pos:
                obs.create_dataset("ee_pos", data=pos)
                obs.create_dataset("ee_ori", data=rotvec)
            obs.create_dataset("ee_states", data=np.c_[pos, rotvec])
            obs.create_dataset("gripper_states", data=fingers(GRIP))
            obs.create_dataset("joint_states", data=np.zeros((N, 7)))
            obs.create_dataset("agentview_rgb", data=np.zeros((N, 4, 4, 3), dtype=np.uint8))
            obs.create_dataset("eye_in_hand_rgb", data=np.zeros((N, 4, 4, 3), dtype=np.uint8))
            g.create_dataset("actions", data=actions(GRIP))
            g.create_dataset("states", data=np.zeros((N, 47)))
            g.create_dataset("robot_states", data=np.zeros((N, 9)))
            g.create_dataset("rewards", data=np.zeros(N))
            g.create_dataset("dones", data=np.zeros(N, dtype=np.uint8))
    return path


def robosuite_file(path, grip_in_actions=GRIP, qpos_grip=GRIP):
    """A robosuite collection converted by robomimic: demo_1, demo_2, demo_3, mask/train and mask/valid."""
    env_args = {"env_name": "PickPlaceCan", "type": 1, "env_kwargs": {"robots": ["Panda"], "control_freq": 20}}
    quat = Rotation.from_rotvec(rotvecs_down()).as_quat()
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps(env_args)
        for k in (1, 2, 3):
            g = data.create_group(f"demo_{k}")
            g.attrs["num_samples"] = N
            g.create_dataset("obs/robot0_eef_pos", data=POS + 0.01 * k)
            g.create_dataset("obs/robot0_eef_quat", data=quat)
            g.create_dataset("obs/robot0_gripper_qpos", data=fingers(qpos_grip))
            g.create_dataset("actions", data=actions(grip_in_actions))
        f.create_dataset("mask/train", data=np.array([b"demo_3", b"demo_1"]))
        f.create_dataset("mask/valid", data=np.array([b"demo_2"]))
    return path


def test_libero_layout_reads_axis_angle_as_continuous_quaternions(tmp_path):
    path = libero_file(tmp_path / "libero.hdf5")
    demo = read_demo(path, 1)
    np.testing.assert_allclose(demo.positions, POS + 0.01)
    np.testing.assert_array_equal(demo.gripper, GRIP)
    assert demo.dt == pytest.approx(0.05)                       # control_freq 20 in env_args
    assert "data/demo_1" in demo.source
    same = Rotation.from_quat(demo.orientations).inv() * Rotation.from_rotvec(rotvecs_down())
    assert np.max(same.magnitude()) < 1e-9                      # the same rotations ...
    assert np.all(np.sum(demo.orientations[1:] * demo.orientations[:-1], axis=1) > 0)   # ... without a flip


def test_libero_ee_states_alone_give_position_and_orientation(tmp_path):
    demo = read_demo(libero_file(tmp_path / "states.hdf5", with_ee_pos=False))
    np.testing.assert_allclose(demo.positions, POS)
    same = Rotation.from_quat(demo.orientations).inv() * Rotation.from_rotvec(rotvecs_down())
    assert np.max(same.magnitude()) < 1e-9


def test_libero_ee_states_with_other_frames_than_ee_pos_are_refused(tmp_path):
    path = libero_file(tmp_path / "short.hdf5")
    with h5py.File(path, "a") as f:
        obs = f["data/demo_0/obs"]
        short = obs["ee_states"][:-1]
        del obs["ee_states"]
        obs.create_dataset("ee_states", data=short)
    with pytest.raises(DemoError, match=rf"obs/ee_states must have shape \({N}, 6\), got \({N - 1}, 6\)"):
        read_demo(path)


def test_missing_position_lists_the_keys_found(tmp_path):
    path = tmp_path / "odd.hdf5"
    with h5py.File(path, "w") as f:
        f.create_dataset("data/demo_0/obs/joint_states", data=np.zeros((N, 7)))
        f.create_dataset("data/demo_0/obs/agentview_rgb", data=np.zeros((N, 2, 2, 3), dtype=np.uint8))
        f.create_dataset("data/demo_0/actions", data=np.zeros((N, 7)))
    with pytest.raises(DemoError, match=r"odd\.hdf5 \[data/demo_0\].*robot0_eef_pos.*ee_pos.*found "
                                        r"actions, obs/\{agentview_rgb, joint_states\}"):
        read_demo(path)
    with h5py.File(tmp_path / "nodata.hdf5", "w") as f:
        f.create_dataset("demos/demo_0", data=np.zeros(3))
    with pytest.raises(DemoError, match=r"'data' group.*found demos/\{demo_0\}"):
        read_demo(tmp_path / "nodata.hdf5")


def test_robosuite_file_starting_at_demo_1_by_index_and_by_name(tmp_path):
    path = robosuite_file(tmp_path / "robosuite.hdf5")
    demo, origin = read_demo_with_origin(path, 0)
    assert origin.name == "demo_1" and origin.index == 0
    np.testing.assert_allclose(demo.positions, POS + 0.01)
    demo, origin = read_demo_with_origin(path, "demo_2")
    assert origin.index == 1 and "data/demo_2" in demo.source
    with pytest.raises(DemoError, match=r"--demo 1 is ambiguous.*index 1 is demo_2.*--demo demo_1.*index, 0"):
        read_demo(path, 1)
    with pytest.raises(DemoError, match=r"no demo with index 5 in data: it has 3 \(demo_1, demo_2, demo_3\)"):
        read_demo(path, 5)


def test_filter_key_index_counts_within_the_mask_sorted_by_number(tmp_path):
    path = robosuite_file(tmp_path / "robosuite.hdf5")
    demo, origin = read_demo_with_origin(path, 1, filter_key="train")    # mask/train = demo_3, demo_1
    assert origin.name == "demo_3" and "mask/train #1" in demo.source
    np.testing.assert_allclose(demo.positions, POS + 0.03)
    assert read_demo_with_origin(path, 0, filter_key="valid")[1].name == "demo_2"
    assert read_demo_with_origin(path, "demo_1", filter_key="train")[1].index == 0
    with pytest.raises(DemoError, match=r"no demo named 'demo_2' in mask/train; it has demo_1, demo_3"):
        read_demo(path, "demo_2", filter_key="train")
    with pytest.raises(DemoError, match=r"no filter key 'test' \(mask/test\); filter keys in the file: train, valid"):
        read_demo(path, filter_key="test")
    with pytest.raises(DemoError, match=r"index 1 in mask/valid: it has 1"):
        read_demo(path, 1, filter_key="valid")


def test_inverted_gripper_sign_is_refused_naming_both_keys(tmp_path):
    path = robosuite_file(tmp_path / "inverted.hdf5", grip_in_actions=-GRIP)
    with pytest.raises(DemoError, match=r"inverted\.hdf5 \[data/demo_1\].*actions\[:, -1\].*disagrees.*"
                                        r"obs/robot0_gripper_qpos.*--gripper-sign invert") as info:
        read_demo(path)
    assert info.value.code == "InvalidDemo"
    np.testing.assert_array_equal(read_demo(path, gripper_sign="invert").gripper, GRIP)
    np.testing.assert_array_equal(read_demo(path, gripper_sign="trust").gripper, -GRIP)   # as it is, unchecked
    right = robosuite_file(tmp_path / "right.hdf5")
    with pytest.raises(DemoError, match=r"after --gripper-sign invert.*disagrees"):
        read_demo(right, gripper_sign="invert")                  # the override is checked too


@pytest.mark.parametrize("convention", [(1, -1), (1, 1)])     # robosuite's (q, -q); franka_ros's (q, q)
def test_an_inverted_or_never_closing_action_is_refused_whichever_sign_the_fingers_have(tmp_path, convention):
    # With both finger joints positive the opening read 0, and an inverted action trained. An
    # action that never closed agreed with the open frames, most of the demo, and passed.
    for name, command, says in (("inverted", -GRIP, "sign looks inverted"),
                                ("never", np.full(N, OPEN), "does not follow the fingers")):
        path = tmp_path / f"{name}{convention[1]}.hdf5"
        with h5py.File(path, "w") as f:
            f.create_dataset("data/demo_0/obs/robot0_eef_pos", data=POS)
            f.create_dataset("data/demo_0/obs/robot0_gripper_qpos", data=fingers(GRIP) * convention)
            f.create_dataset("data/demo_0/actions", data=actions(command))
        with pytest.raises(DemoError, match=says):
            read_demo(path)
    with h5py.File(tmp_path / "fine.hdf5", "w") as f:
        f.create_dataset("data/demo_0/obs/robot0_eef_pos", data=POS)
        f.create_dataset("data/demo_0/obs/robot0_gripper_qpos", data=fingers(GRIP) * convention)
    late = np.r_[np.full(LAG, GRIP[0]), GRIP[:-LAG]]
    np.testing.assert_array_equal(read_demo(tmp_path / "fine.hdf5").gripper, late)      # from the fingers alone


def test_fingertips_deflected_by_a_push_are_no_grasp_the_action_missed(tmp_path):
    # 3 mm of deflection over a fifth of the frames was refused as an action that never closes.
    deflected = np.where(np.arange(N) % 5 == 0, 0.077, 0.08)
    qpos = np.stack([deflected / 2, -deflected / 2], axis=1)
    with h5py.File(tmp_path / "push.hdf5", "w") as f:
        f.create_dataset("data/demo_0/obs/robot0_eef_pos", data=POS)
        f.create_dataset("data/demo_0/obs/robot0_gripper_qpos", data=qpos)
        f.create_dataset("data/demo_0/actions", data=actions(np.full(N, OPEN)))
    assert set(read_demo(tmp_path / "push.hdf5").gripper.tolist()) == {OPEN}


def test_gripper_check_tolerates_lag_and_still_fingers(tmp_path):
    lagging = fingers(GRIP, lag=6)
    still = np.full((N, 2), 0.04) * [1, -1]
    for name, qpos in (("lag.hdf5", lagging), ("still.hdf5", still)):
        with h5py.File(tmp_path / name, "w") as f:
            f.create_dataset("data/demo_0/obs/robot0_eef_pos", data=POS)
            f.create_dataset("data/demo_0/obs/robot0_gripper_qpos", data=qpos)
            f.create_dataset("data/demo_0/actions", data=actions(GRIP))
        np.testing.assert_array_equal(read_demo(tmp_path / name).gripper, GRIP)


def test_libero_gripper_states_are_checked_too(tmp_path):
    path = libero_file(tmp_path / "libero.hdf5", n_demos=1)
    with h5py.File(path, "r+") as f:
        f["data/demo_0/actions"][:, 6] = -GRIP
    with pytest.raises(DemoError, match=r"disagrees with the finger opening obs/gripper_states"):
        read_demo(path)


def _manifest(store, name):
    return json.loads((store / name / "1" / "manifest.json").read_text())


def test_cascade_train_from_libero_robosuite_and_an_inverted_file(tmp_path, capsys):
    store = tmp_path / "store"
    libero = libero_file(tmp_path / "libero.hdf5")
    robosuite = robosuite_file(tmp_path / "robosuite.hdf5")
    inverted = robosuite_file(tmp_path / "inverted.hdf5", grip_in_actions=-GRIP)
    common = ["--store", str(store), "--epochs", "20", "--quiet"]
    assert main(["train", str(libero), "--name", "libero", "--demo", "1", *common]) == 0
    m = _manifest(store, "libero")
    assert m["demo"]["index"] == 1 and "data/demo_1" in m["demo"]["source"] and len(m["segments"]) == 3
    assert main(["train", str(robosuite), "--name", "rs", "--demo", "demo_3", *common]) == 0
    assert _manifest(store, "rs")["demo"]["index"] == 2
    assert main(["train", str(robosuite), "--name", "rs-train", "--filter-key", "train", "--demo", "0", *common]) == 0
    assert "data/demo_1, mask/train #0" in _manifest(store, "rs-train")["demo"]["source"]
    capsys.readouterr()
    assert main(["train", str(robosuite), "--name", "empty", "--demo", "", *common]) == 2
    assert "picked by an index (0, 1, ...) or a name" in capsys.readouterr().err and not (store / "empty").exists()
    assert main(["train", str(inverted), "--name", "bad", *common]) == 2
    err = capsys.readouterr().err
    assert "error [InvalidDemo]" in err and "disagrees" in err and not (store / "bad").exists()
    assert main(["train", str(inverted), "--name", "flipped", "--gripper-sign", "invert", *common]) == 0
    grips = [s["gripper"] for s in _manifest(store, "flipped")["segments"]]
    assert grips[:2] == [CLOSE, OPEN]                           # closes at the grasp, opens at the place


def test_print_config_merges_yaml_and_flags_and_needs_no_demo(tmp_path, capsys):
    import yaml

    config = tmp_path / "train.yaml"
    config.write_text("epochs: 400\ngamma: 0.25\n")
    assert main(["train", "--print-config", "--config", str(config), "--epochs", "7"]) == 0
    printed = yaml.safe_load(capsys.readouterr().out)
    assert printed["epochs"] == 7 and printed["gamma"] == 0.25 and printed["method"] == "ours"
    assert main(["train", "--name", "x"]) == 2
    assert "DEMO, --store required" in capsys.readouterr().err

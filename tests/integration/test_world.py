"""The PyBullet world, its five tasks' success predicates and the scripted expert, run for real."""

import math
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pybullet as p
import pybullet_data
import pytest

from robots.driver import DriverConfigError
from robots.pybullet_panda.config import SimConfig
from robots.pybullet_panda.expert import record_demo
from robots.pybullet_panda.tasks import TASKS, ObjectState
from robots.pybullet_panda.world import VEL_LIMITS, PandaWorld
from skills.demo_io import read_demo
from skills.segment import gripper_events, segment

ROOT = Path(__file__).resolve().parents[2]
MISPLACED = (0.0, -0.15, 0.0)


@pytest.fixture(scope="module")
def world():
    w = PandaWorld()
    yield w
    w.close()


@pytest.fixture(scope="module")
def demos(world):
    return {task: record_demo(task, 0, world) for task in TASKS}


@pytest.mark.parametrize("task", list(TASKS))
def test_the_expert_succeeds_with_three_subgoals_at_20_hz(demos, task):
    result = demos[task]
    demo = result.demo
    assert result.success
    assert 100 <= demo.frames <= 300
    assert demo.dt == pytest.approx(0.05)
    assert np.allclose(np.diff(result.times), 0.05)
    assert len(gripper_events(demo.gripper)) >= 2
    segments = segment(demo)
    assert len(segments) >= 3 and [s.gripper for s in segments[:2]] == [1.0, -1.0]
    assert np.allclose(np.linalg.norm(demo.orientations, axis=1), 1.0)
    assert np.all(np.sum(demo.orientations[1:] * demo.orientations[:-1], axis=1) > 0)


@pytest.mark.parametrize("task", list(TASKS))
def test_the_grasp_is_physical_the_fingers_stop_on_the_object(world, demos, task):
    result = demos[task]
    closed = result.demo.gripper > 0
    width = result.gripper_qpos[:, 0] - result.gripper_qpos[:, 1]
    assert np.all(width[closed][5:] > 0.005)                 # held apart by the object
    assert np.all(width[~closed][:5] > 0.079)                # open before the grasp
    world.reset(task, 0)
    assert p.getNumConstraints(physicsClientId=world.client) == 1   # the finger gear only, no weld


@pytest.mark.parametrize("task", list(TASKS))
def test_dropping_the_object_during_the_carry_fails(world, task):
    assert not record_demo(task, 0, world, drop_midway=True).success


@pytest.mark.parametrize("task", list(TASKS))
def test_releasing_it_at_the_wrong_place_fails(world, task):
    assert not record_demo(task, 0, world, place_shift=MISPLACED).success


def test_the_predicates_need_a_resting_object_clear_of_the_robot():
    fixture = ObjectState(np.zeros(3), np.array([0, 0, 0, 1.0]), np.zeros(3), np.zeros(3), False)
    inside = {"ketchup": [0, 0, 0.02], "square": [0, 0, 0.012], "wine": [0, 0, 0.07],
              "bowl": [0, 0, 0.17], "cheese": [0, 0, 0.0175]}
    tipped = np.array([np.sin(np.radians(20) / 2), 0, 0, np.cos(np.radians(20) / 2)])
    for name, pos in inside.items():
        ok = TASKS[name].predicate
        state = dict(pos=np.array(pos, float), quat=np.array([0, 0, 0, 1.0]), lin_vel=np.zeros(3),
                     ang_vel=np.zeros(3), touching_robot=False)
        assert ok(ObjectState(**state), fixture), name
        assert not ok(ObjectState(**{**state, "touching_robot": True}), fixture), name
        assert not ok(ObjectState(**{**state, "lin_vel": np.array([0.2, 0, 0])}), fixture), name
        assert not ok(ObjectState(**{**state, "pos": np.array(pos) + [0.2, 0, 0]}), fixture), name
        if name in ("square", "wine", "bowl"):
            assert not ok(ObjectState(**{**state, "quat": tipped}), fixture), name


def test_same_seed_same_demo_different_seed_different_placement(world, demos):
    again = record_demo("square", 0)                          # a fresh world
    first = demos["square"]
    assert np.array_equal(again.demo.positions, first.demo.positions)
    assert np.array_equal(again.demo.orientations, first.demo.orientations)
    assert np.array_equal(again.gripper_qpos, first.gripper_qpos)
    assert np.array_equal(again.demo.gripper, first.demo.gripper)
    poses = []
    for seed in (1, 1, 2):
        world.reset("cheese", seed)
        poses.append(world.object_poses()["object"][0])
    assert np.array_equal(poses[0], poses[1]) and not np.allclose(poses[0], poses[2])


def test_world_observe_apply_and_state_restore(world):
    obs = world.reset("bowl", 3)
    assert obs["t"] == 0.0 and obs["q"].shape == (7,) and obs["qd"].shape == (7,)
    assert obs["ee_pos"].shape == (3,) and obs["ee_quat"].shape == (4,)
    assert obs["gripper_width"] == pytest.approx(0.08, abs=1e-3)
    assert set(world.object_poses()) == {"object", "fixture"}
    applied = world.apply(np.full(7, 10.0), 1.0)
    assert np.array_equal(applied["qdot"], VEL_LIMITS) and applied["gripper"] == 1.0
    sid = world.save_state()
    before = world.observe()
    world.apply(-VEL_LIMITS, -1.0)
    assert world.observe()["t"] == pytest.approx(0.1)
    world.restore_state(sid)
    after = world.observe()
    assert after["t"] == before["t"] and np.allclose(after["q"], before["q"])
    assert not world.success("bowl")
    with pytest.raises(ValueError):
        world.reset("teapot", 0)


def test_the_end_effector_is_the_urdf_grasp_target_though_the_hand_is_merged(world):
    """The world merges the hand's fixed links into link 7 (cheaper physics) and derives the
    grasp target from it: it must agree with panda_grasptarget of the Panda loaded as written
    (PyBullet reports float32 poses) and with the Pinocchio model the executor uses."""
    from robots.kinematics import ArmModel

    world.reset("cheese", 0)
    model = ArmModel.panda()
    ref_client = p.connect(p.DIRECT)
    try:
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=ref_client)
        ref = p.loadURDF("franka_panda/panda.urdf", useFixedBase=True, physicsClientId=ref_client)
        assert p.getJointInfo(ref, 11, physicsClientId=ref_client)[12].decode() == "panda_grasptarget"
        rng = np.random.default_rng(4)
        for _ in range(25):
            q = rng.uniform(model.q_min, model.q_max)
            for j in range(7):
                p.resetJointState(world.robot, j, q[j], physicsClientId=world.client)
                p.resetJointState(ref, j, q[j], physicsClientId=ref_client)
            obs = world.observe()
            link = p.getLinkState(ref, 11, computeForwardKinematics=True, physicsClientId=ref_client)
            position, quat = model.fk(q)
            np.testing.assert_allclose(obs["ee_pos"], link[4], atol=1e-6)
            np.testing.assert_allclose(obs["ee_pos"], position, atol=1e-6)
            assert abs(abs(np.dot(obs["ee_quat"], link[5])) - 1.0) < 1e-6
            assert abs(abs(np.dot(obs["ee_quat"], quat)) - 1.0) < 1e-6
    finally:
        p.disconnect(ref_client)


def test_the_hdf5_reads_back_with_the_measured_fingers(tmp_path, demos):
    result = demos["wine"]
    path = result.save(tmp_path / "wine.hdf5")
    demo = read_demo(path)
    assert np.array_equal(demo.positions, result.demo.positions)
    assert np.array_equal(demo.gripper, result.demo.gripper) and demo.dt == pytest.approx(0.05)
    with h5py.File(path) as f:
        assert np.array_equal(f["data/demo_0/obs/robot0_gripper_qpos"][()], result.gripper_qpos)


def cascade(*args):
    return subprocess.run([sys.executable, "-m", "tools", *map(str, args)], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)


def test_cli_record_writes_a_demo_that_reads_back(tmp_path):
    out = tmp_path / "demos" / "cheese.hdf5"          # its folder is created
    proc = cascade("record", "--task", "cheese", "--out", out, "--seed", 1)
    assert proc.returncode == 0, proc.stderr
    assert "3 segments" in proc.stdout and read_demo(out).frames > 100
    before = out.read_bytes()
    again = cascade("record", "--task", "cheese", "--out", out, "--seed", 2)
    assert again.returncode == 2 and "--force" in again.stderr and out.read_bytes() == before


def test_cli_record_refuses_an_unwritable_out_before_recording(tmp_path):
    (tmp_path / "a-file").write_text("")
    proc = cascade("record", "--task", "cheese", "--out", tmp_path / "a-file" / "cheese.hdf5")
    assert proc.returncode == 2 and "InvalidArgument" in proc.stderr and "is a file, not a folder" in proc.stderr
    assert "pybullet build time" not in proc.stdout + proc.stderr       # refused before the world was made


def test_cli_record_writes_nothing_when_the_expert_fails(tmp_path):
    out = tmp_path / "dropped.hdf5"
    proc = cascade("record", "--task", "ketchup", "--out", out, "--fault", "drop")
    assert proc.returncode != 0 and "ExpertFailed" in proc.stderr
    assert not out.exists()


def test_sim_config_substeps():
    assert SimConfig().substeps == 12
    with pytest.raises(ValueError):
        _ = SimConfig(control_rate=7.0).substeps


@pytest.mark.parametrize("overrides, field", [
    (dict(gravity=math.nan), "gravity"), (dict(time_step=0.0), "time_step"), (dict(time_step=1.0), "time_step"),
    (dict(arm_forces=(87.0,) * 6 + (-1.0,)), "arm_forces"), (dict(finger_force=math.inf), "finger_force"),
    (dict(table_friction=-0.1), "table_friction"), (dict(solver_iterations=0.5), "solver_iterations"),
    (dict(seed=-1), "seed"), (dict(gui="yes"), "gui")])
def test_physics_settings_bullet_would_misbehave_on_are_refused_by_name(overrides, field):
    with pytest.raises(DriverConfigError, match=f"SimConfig.{field}"):
        SimConfig(**overrides)


def test_a_gui_without_a_display_is_refused_before_pybullet_hangs_on_it(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    with pytest.raises(DriverConfigError, match="no display"):
        PandaWorld(SimConfig(gui=True))


def test_a_grasp_of_an_object_taken_away_is_grasp_empty_in_the_physics(world, demos, tmp_path):
    # The goal carried an empty hand on and ended "succeeded" (a grasp shoved off its object).
    from robots.kinematics import ArmModel
    from service.executor import Executor
    from skills import TrainConfig, learn
    from tools.evaluate import observation

    result = demos["ketchup"]
    cascade = learn.save(learn.train(result.demo, TrainConfig(epochs=2000)), tmp_path, "ketchup")
    assert cascade.segments[0].held_width > 0.01

    def run(take_away: bool):
        world.reset("ketchup", 0)
        if take_away:
            body = world.bodies["object"]
            _, quat = p.getBasePositionAndOrientation(body, physicsClientId=world.client)
            p.resetBasePositionAndOrientation(body, [0.2, 0.45, 0.05], quat, physicsClientId=world.client)
        executor = Executor(cascade, ArmModel.panda())
        for _ in range(600):
            state = world.observe()
            command = executor.step(observation(state, state["ee_pos"]))
            if command.abort or command.segment > 0:
                return command
            world.apply(command.qdot, command.gripper)
        return command

    empty = run(take_away=True)
    assert empty.abort.startswith("GRASP_EMPTY: segment 0's grasp closed the hand to 0.0 mm, where the demo's held ")
    held = run(take_away=False)
    assert held.segment == 1 and not held.abort

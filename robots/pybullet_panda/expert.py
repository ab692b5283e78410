"""A scripted, human-like expert that records one demonstration of a task at 20 Hz.

The plan: approach above the object, descend, close (hold while the fingers settle), lift and
carry along a curved arc, lower onto the place pose, open (hold), retreat up and away. Each move
is a cubic Bezier with a random bulge, timed by a warped minimum-jerk profile (uneven speed),
plus a ~1 mm tremor; it is tracked with joint velocities from PyBullet's IK to the next pose.
The place pose is computed from where the object actually sits in the hand after the grasp, as a
person looking at it would.
"""

from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import pybullet as p

from robots.pybullet_panda.config import SimConfig
from robots.pybullet_panda.tasks import TASKS, rotation
from robots.pybullet_panda.world import (ARM, FINGERS, HAND_LINK, LOWER, PANDA, REST, UPPER, VEL_LIMITS,
                                         PandaWorld, hand_link_pose)
from skills.demo import Demo
from skills.demo_gripper import opening_in_metres
from skills.demo_io import write_demo_hdf5

OPEN, CLOSE = -1.0, 1.0
DOWN = np.array([1.0, 0.0, 0.0, 0.0])     # grasp-target quaternion with the hand pointing down
PREGRASP = 0.08                            # m above the grasp / place pose
RETREAT = np.array([0.38, 0.0, 0.32])      # where the hand goes at the end
TREMOR = 0.001                             # m, peak


@dataclass(frozen=True)
class ExpertResult:
    demo: Demo
    success: bool
    gripper_qpos: np.ndarray    # (N, 2) measured finger joints, robosuite sign convention (f1, -f2)
    times: np.ndarray           # (N,) simulation time of each frame, s
    task: str
    seed: int
    states: tuple = ()          # world.save_state() ids: the start, then after each gripper action;
                                # valid in the recording world until its next reset

    def save(self, path) -> Path:
        """The robomimic HDF5 file, with the measured finger positions as robot0_gripper_qpos."""
        path = write_demo_hdf5(path, self.demo, env_name=f"pybullet_panda/{self.task}")
        with h5py.File(path, "a") as f:
            obs = f["data/demo_0/obs"]
            del obs["robot0_gripper_qpos"]
            obs.create_dataset("robot0_gripper_qpos", data=self.gripper_qpos)
            f["data"].attrs["task"] = self.task
            f["data"].attrs["seed"] = self.seed
        return path


def yaw_of(quat) -> float:
    r = rotation(quat)
    return float(np.arctan2(r[1, 0], r[0, 0]))


def hand_quat(yaw: float) -> np.ndarray:
    qz = np.array([0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)])
    return np.array(p.multiplyTransforms((0, 0, 0), qz, (0, 0, 0), DOWN)[1])


def bezier_move(a, b, kind: str, rng, speed: float, dt: float, min_time: float = 0.6) -> np.ndarray:
    """Frames (K, 3) from a (excluded) to b (included) along a cubic Bezier, warped min-jerk timing.

    kind: 'free' (random lateral bulge), 'lower' (arrive vertically), 'arc' (leave vertically,
    arrive with a lateral bulge), 'lift' (leave vertically)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    d = b - a
    length = float(np.linalg.norm(d))
    side = np.cross(d, [0.0, 0.0, 1.0]) if np.linalg.norm(d[:2]) > 1e-3 else np.array([1.0, 0.0, 0.0])
    side = side / max(np.linalg.norm(side), 1e-9) * rng.uniform(-1, 1) * 0.2 * length
    up = np.array([0.0, 0.0, 1.0])
    p1, p2 = a + d / 3 + side, a + 2 * d / 3 + side
    if kind == "lower":
        p1, p2 = a + d / 3 + 0.3 * side, b + up * rng.uniform(0.4, 0.6) * abs(d[2])
    elif kind == "arc":
        p1, p2 = a + up * rng.uniform(0.5, 0.8) * max(b[2] - a[2], 0.05), b - d * 0.25 + side
    elif kind == "lift":
        p1 = a + up * rng.uniform(0.6, 0.9) * max(b[2] - a[2], 0.05)
    frames = max(int(np.ceil(max(min_time, length / speed) / dt)), 2)
    tau = np.arange(1, frames + 1) / frames
    w = tau + rng.uniform(-0.45, 0.45) * np.sin(2 * np.pi * tau) / (2 * np.pi)      # uneven speed
    s = (10 * w**3 - 15 * w**4 + 6 * w**5)[:, None]
    return (1 - s) ** 3 * a + 3 * s * (1 - s) ** 2 * p1 + 3 * s**2 * (1 - s) * p2 + s**3 * b


class _Recorder:
    """Tracks desired frames with IK velocity commands and records what the sim measured."""

    def __init__(self, world: PandaWorld, rng):
        self.world, self.dt = world, world.config.control_dt
        self.freq = rng.uniform(4.0, 9.0, (3, 3))          # 3 sinusoids per axis
        self.phase = rng.uniform(0, 2 * np.pi, (3, 3))
        self.pos, self.quat, self.qpos, self.grip, self.t = [], [], [], [], []
        self.yaw = yaw_of(world.observe()["ee_quat"])

    def tremor(self, t: float) -> np.ndarray:
        return TREMOR / 3 * np.sin(2 * np.pi * self.freq * t + self.phase).sum(axis=1)

    def track(self, frames: np.ndarray, yaw_to: float, gripper: float, open_at: int | None = None,
              tremor: float = 1.0) -> None:
        """Follow `frames` (K, 3), turning the hand's yaw to `yaw_to`, with the gripper command
        (OPEN from frame `open_at` on) and the tremor scaled by `tremor`."""
        yaws = np.linspace(self.yaw, yaw_to, len(frames) + 1)[1:]
        for k, (target, yaw) in enumerate(zip(frames, yaws)):
            obs = self.world.observe()
            g = OPEN if open_at is not None and k >= open_at else gripper
            quat = obs["ee_quat"]
            if self.quat and np.dot(quat, self.quat[-1]) < 0:
                quat = -quat                                  # keep the recorded sign continuous
            self.pos.append(obs["ee_pos"]), self.quat.append(quat), self.t.append(obs["t"])
            self.qpos.append([obs["fingers"][0], -obs["fingers"][1]]), self.grip.append(g)
            q_goal = ik(self.world, target + tremor * self.tremor(obs["t"] + self.dt), hand_quat(yaw))
            self.world.apply(np.clip((q_goal - obs["q"]) / self.dt, -VEL_LIMITS, VEL_LIMITS), g)
        self.yaw = yaw_to

    def hold(self, at, seconds: float, gripper: float) -> None:
        """Stay at `at` while the fingers move. A steadier hand: a full tremor while squeezing an
        object that rests on a surface ratchets it round in the grasp (seen with the nut)."""
        frames = np.repeat(np.asarray(at, float)[None], int(round(seconds / self.dt)), 0)
        self.track(frames, self.yaw, gripper, tremor=0.2)


def ik(world: PandaWorld, pos, quat) -> np.ndarray:
    """Arm joint angles that put the grasp target at (pos, quat), from the current posture,
    with PyBullet's null-space IK pulling towards the rest posture."""
    fingers = len(FINGERS)
    lower, upper = list(LOWER) + [PANDA.finger_min] * fingers, list(UPPER) + [PANDA.finger_max] * fingers
    link_pos, link_quat = hand_link_pose(pos, quat)
    q = p.calculateInverseKinematics(world.robot, HAND_LINK, link_pos, link_quat, lowerLimits=lower,
                                     upperLimits=upper, jointRanges=[u - l for u, l in zip(upper, lower)],
                                     restPoses=list(REST) + [PANDA.finger_max / 2] * fingers, maxNumIterations=50,
                                     residualThreshold=1e-6, physicsClientId=world.client)
    return np.array(q[:len(ARM)])


SAVED_STATES = 3     # what record_demo saves: the start, after the grasp, after the release


def record_demo(task: str, seed: int = 0, world: PandaWorld | None = None, *, drop_midway: bool = False,
                place_shift=(0.0, 0.0, 0.0)) -> ExpertResult:
    """One scripted demonstration of `task` with placement and style drawn from `seed`.

    drop_midway opens the gripper halfway through the carry; place_shift (m) moves the release
    pose. Both exist to check that the task predicate detects failures."""
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; tasks: {', '.join(TASKS)}")
    spec = TASKS[task]
    own = world is None
    world = world or PandaWorld(SimConfig(seed=seed))
    try:
        world.reset(task, seed)
        rng, dt = np.random.default_rng([seed, 7]), world.config.control_dt
        rec = _Recorder(world, rng)
        fast, slow = rng.uniform(0.16, 0.24), rng.uniform(0.08, 0.12)
        start = world.observe()["ee_pos"]
        obj = world.object_states()["object"]
        grasp = obj.pos + rotation(obj.quat) @ np.array(spec.grasp)
        grasp_yaw = yaw_of(obj.quat) + spec.grasp_yaw
        above = grasp + [0, 0, PREGRASP]
        saved = [world.save_state()]
        rec.hold(start, rng.uniform(0.2, 0.4), OPEN)
        rec.track(bezier_move(start, above, "free", rng, fast, dt), grasp_yaw, OPEN)
        rec.track(bezier_move(above, grasp, "lower", rng, slow, dt), grasp_yaw, OPEN)
        rec.hold(grasp, rng.uniform(0.5, 0.7), CLOSE)
        saved.append(world.save_state())

        ee = world.observe()
        states = world.object_states()
        obj, fixture = states["object"], states["fixture"]
        ee_yaw = yaw_of(ee["ee_quat"])
        offset = _rz(-ee_yaw) @ (obj.pos - ee["ee_pos"])
        place_yaw = yaw_of(fixture.quat) - _wrap(yaw_of(obj.quat) - ee_yaw)
        target = fixture.pos + rotation(fixture.quat) @ np.array(spec.place)
        place = target - _rz(place_yaw) @ offset + np.asarray(place_shift, float)
        high = np.array([place[0], place[1], max(spec.carry_z, place[2] + PREGRASP)])
        carry = bezier_move(grasp, high, "arc", rng, fast, dt, min_time=1.5)
        rec.track(carry, place_yaw, CLOSE, open_at=len(carry) // 2 if drop_midway else None)
        g = OPEN if drop_midway else CLOSE
        rec.track(bezier_move(high, place, "lower", rng, slow, dt), place_yaw, g)
        rec.hold(place, rng.uniform(0.45, 0.6), OPEN)
        saved.append(world.save_state())
        up = place + [0, 0, rng.uniform(0.08, 0.12)]
        rec.track(bezier_move(place, up, "lift", rng, slow, dt), place_yaw, OPEN)
        rec.track(bezier_move(up, RETREAT + rng.uniform(-0.03, 0.03, 3), "free", rng, fast, dt),
                  place_yaw, OPEN)
        world.settle(1.0)
        success = world.success()
        demo = Demo(np.array(rec.pos), np.array(rec.quat), np.array(rec.grip), dt,
                    source=f"pybullet_panda:{task}:seed={seed}", fingers=opening_in_metres(np.array(rec.qpos)))
        return ExpertResult(demo, success, np.array(rec.qpos), np.array(rec.t), task, seed, tuple(saved))
    finally:
        if own:
            world.close()


def _wrap(angle: float) -> float:
    return float((angle + np.pi) % (2 * np.pi) - np.pi)


def _rz(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

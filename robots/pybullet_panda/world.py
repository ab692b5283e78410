"""PandaWorld: a Panda on a fixed base on a table, in its own PyBullet DIRECT client.

Built only from pybullet_data's shipped Panda URDF and primitive shapes. Every call passes
`physicsClientId`, so several worlds can live in one process. `reset` rebuilds the whole
simulation, so a world replays bit for bit for a given task and seed.
"""

import os
import sys
from contextlib import contextmanager

import numpy as np
import pybullet as p
import pybullet_data

from robots.driver import DriverConfigError
from robots.panda.config import PandaConfig
from robots.pybullet_panda.config import SimConfig
from robots.pybullet_panda.tasks import TASKS, ObjectState, Task, box

PANDA = PandaConfig()         # the arm's facts: joint count, limits, fingers
ARM = tuple(range(len(PANDA.joint_names)))
# The Panda is loaded with URDF_MERGE_FIXED_LINKS: panda_link8, panda_hand and panda_grasptarget
# hang on fixed joints and become part of panda_link7, which leaves one rigid body where Bullet
# had four (38 instead of 53-66 us per physics step for the arm alone, measured). The finger
# joints then follow the arm's directly, and the grasp target is a fixed offset of link 7.
FINGERS = (7, 8)
HAND_LINK = 6                 # panda_link7, carrying the merged hand
# panda_joint8 (0.107 m along z) + panda_hand_joint (-pi/4 about z) + panda_grasptarget_hand
# (0.105 m along z): link 7 -> grasp target (the end effector), from pybullet_data's panda.urdf
GRASP_OFFSET = ((0.0, 0.0, 0.212), (0.0, 0.0, -np.sin(np.pi / 8), np.cos(np.pi / 8)))
_TO_HAND_LINK = p.invertTransform(*GRASP_OFFSET)
VEL_LIMITS, LOWER, UPPER = np.array(PANDA.v_max), np.array(PANDA.q_min), np.array(PANDA.q_max)
# Where a reset puts the arm, hand down, y across: PANDA.q_rest unrounded (the tasks' scenes and
# the recorded demos start from it exactly).
REST = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])
TABLE = (box(0.65, 0.6, 0.02, 0.35, 0.0, -0.02),
         *(box(0.03, 0.03, 0.34, x, y, -0.38) for x in (-0.25, 0.95) for y in (-0.55, 0.55)))
FLOOR_Z = -0.72
MAX_PARTS = 16                # createVisualShapeArray segfaults on 17 or more shapes (pybullet 3.2.7)


class PandaWorld:
    def __init__(self, config: SimConfig | None = None):
        self.config = config or SimConfig()
        self._substeps = self.config.substeps      # checked once: a property with a check per call
        if self.config.gui and sys.platform.startswith("linux") and not (
                os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            # PyBullet's GUI then says "cannot connect to X server" and hangs, deaf to Ctrl-C.
            raise DriverConfigError("gui: no display here (DISPLAY is not set); run without --gui")
        self.client = p.connect(p.GUI if self.config.gui else p.DIRECT)
        self.task: Task | None = None
        self.bodies: dict[str, int] = {}
        self.steps = 0
        self._states: dict[int, tuple] = {}
        self._gripper = -1.0

    # --- building ---------------------------------------------------------------------------
    def reset(self, task_name: str, seed: int | None = None) -> dict:
        """Rebuild the scene with the task's objects (placement jittered by `seed`); arm at rest."""
        if task_name not in TASKS:
            raise ValueError(f"unknown task {task_name!r}; tasks: {', '.join(TASKS)}")
        cfg, c = self.config, self.client
        seed = cfg.seed if seed is None else seed
        self.task = task = TASKS[task_name]
        rng = np.random.default_rng(seed)
        p.resetSimulation(physicsClientId=c)
        p.setPhysicsEngineParameter(fixedTimeStep=cfg.time_step, numSolverIterations=cfg.solver_iterations,
                                    deterministicOverlappingPairs=1, physicsClientId=c)
        p.setGravity(0, 0, cfg.gravity, physicsClientId=c)
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=c)
        floor = p.loadURDF("plane.urdf", [0, 0, FLOOR_Z], physicsClientId=c)
        table = self._spawn(TABLE, 0.0, (0, 0, 0), 0.0, (0.55, 0.4, 0.25, 1))
        with _quiet_stdout():             # the merge logs every link to the C stdout
            self.robot = p.loadURDF("franka_panda/panda.urdf", [0, 0, 0], useFixedBase=True,
                                    flags=p.URDF_MERGE_FIXED_LINKS, physicsClientId=c)
        # The real hand's fingers are coupled (the URDF's <mimic>, which PyBullet ignores): a gear
        # keeps them symmetric, else a squeezed object drifts sideways with both fingers at their
        # force limit.
        gear = p.createConstraint(self.robot, FINGERS[0], self.robot, FINGERS[1], p.JOINT_GEAR, [1, 0, 0],
                                  [0, 0, 0], [0, 0, 0], physicsClientId=c)
        p.changeConstraint(gear, gearRatio=-1, erp=0.1, maxForce=50, physicsClientId=c)
        for j in FINGERS:
            p.changeDynamics(self.robot, j, lateralFriction=cfg.finger_friction,
                             spinningFriction=cfg.spinning_friction, physicsClientId=c)
        for body in (floor, table):
            p.changeDynamics(body, -1, lateralFriction=cfg.table_friction, physicsClientId=c)
        fx, fy = np.array(task.fixture_xy) + rng.uniform(-0.5, 0.5, 2) * task.jitter
        fixture_yaw = rng.uniform(-0.5, 0.5) * task.yaw_jitter
        ox, oy = np.array(task.object_xy) + rng.uniform(-1, 1, 2) * task.jitter
        object_yaw = rng.uniform(-1, 1) * task.yaw_jitter
        fixture = self._spawn(task.fixture_parts, 0.0, (fx, fy, task.fixture_z), fixture_yaw, task.fixture_color)
        obj = self._spawn(task.object_parts, task.object_mass, (ox, oy, task.object_z), object_yaw,
                          task.object_color)
        p.changeDynamics(fixture, -1, lateralFriction=cfg.table_friction, physicsClientId=c)
        p.changeDynamics(obj, -1, lateralFriction=cfg.object_friction, spinningFriction=cfg.spinning_friction,
                         rollingFriction=0.0, restitution=0.0, physicsClientId=c)
        self.bodies = {"object": obj, "fixture": fixture}
        for j, q in zip(ARM, REST):
            p.resetJointState(self.robot, j, q, physicsClientId=c)
        for j in FINGERS:
            p.resetJointState(self.robot, j, cfg.finger_open, physicsClientId=c)
        self.steps, self._states = 0, {}
        self.apply(np.zeros(len(ARM)), -1.0)      # let the objects settle on the table, arm held still
        self.steps = 0
        return self.observe()

    def _spawn(self, parts: tuple, mass: float, pos, yaw: float, color) -> int:
        if len(parts) > MAX_PARTS:
            raise ValueError(f"a compound body has at most {MAX_PARTS} parts in PyBullet, got {len(parts)}")
        c = self.client
        kinds = [p.GEOM_BOX if part.kind == "box" else p.GEOM_CYLINDER for part in parts]
        half = [part.size if part.kind == "box" else (0, 0, 0) for part in parts]
        radii = [part.size[0] if part.kind == "cylinder" else 0 for part in parts]
        lengths = [part.size[1] if part.kind == "cylinder" else 0 for part in parts]
        offsets = [part.offset for part in parts]
        turns = [p.getQuaternionFromEuler((0, 0, part.yaw)) for part in parts]
        shape = p.createCollisionShapeArray(kinds, radii=radii, halfExtents=half, lengths=lengths,
                                            collisionFramePositions=offsets,
                                            collisionFrameOrientations=turns, physicsClientId=c)
        visual = p.createVisualShapeArray(kinds, radii=radii, halfExtents=half, lengths=lengths,
                                          visualFramePositions=offsets, visualFrameOrientations=turns,
                                          rgbaColors=[color] * len(parts), physicsClientId=c)
        return p.createMultiBody(mass, shape, visual, pos, p.getQuaternionFromEuler((0, 0, yaw)),
                                 physicsClientId=c)

    # --- control ----------------------------------------------------------------------------
    def observe(self) -> dict:
        """The robot's state as measured in the simulation (noise-free)."""
        c = self.client
        arm = p.getJointStates(self.robot, ARM, physicsClientId=c)
        fingers = np.array([s[0] for s in p.getJointStates(self.robot, FINGERS, physicsClientId=c)])
        link = p.getLinkState(self.robot, HAND_LINK, computeForwardKinematics=True, physicsClientId=c)
        ee_pos, ee_quat = p.multiplyTransforms(link[4], link[5], *GRASP_OFFSET)
        return {"t": self.steps * self.config.time_step,
                "q": np.array([s[0] for s in arm]), "qd": np.array([s[1] for s in arm]),
                "ee_pos": np.array(ee_pos), "ee_quat": np.array(ee_quat),
                "fingers": fingers, "gripper_command": self._gripper,
                # Closed on nothing, the fingers sink a fraction of a millimetre past zero in
                # PyBullet's contact solver; a width sensor would read 0.
                "gripper_width": max(float(fingers.sum()), 0.0)}

    def apply(self, qdot, gripper: float) -> dict:
        """Command joint velocities (clipped to the Panda's limits) and the gripper (-1 open /
        +1 close, fingers position-controlled with a force limit) for one control period."""
        cfg, c = self.config, self.client
        qdot = np.clip(np.asarray(qdot, dtype=float).reshape(len(ARM)), -VEL_LIMITS, VEL_LIMITS)
        self._gripper = 1.0 if gripper > 0 else -1.0
        finger = 0.0 if self._gripper > 0 else cfg.finger_open
        p.setJointMotorControlArray(self.robot, ARM, p.VELOCITY_CONTROL, targetVelocities=qdot.tolist(),
                                    forces=list(cfg.arm_forces), physicsClientId=c)
        p.setJointMotorControlArray(self.robot, FINGERS, p.POSITION_CONTROL, targetPositions=[finger, finger],
                                    forces=[cfg.finger_force] * 2, physicsClientId=c)
        for _ in range(self._substeps):
            p.stepSimulation(physicsClientId=c)
        self.steps += self._substeps
        return {"qdot": qdot, "gripper": self._gripper, "finger_target": finger}

    def settle(self, seconds: float) -> None:
        """Hold the arm still, gripper unchanged, for `seconds` (rounded to control periods)."""
        for _ in range(int(round(seconds * self.config.control_rate))):
            self.apply(np.zeros(len(ARM)), self._gripper)

    # --- ground truth and resets ------------------------------------------------------------
    def object_states(self) -> dict[str, ObjectState]:
        c, out = self.client, {}
        for name, body in self.bodies.items():
            pos, quat = p.getBasePositionAndOrientation(body, physicsClientId=c)
            lin, ang = p.getBaseVelocity(body, physicsClientId=c)
            touching = len(p.getContactPoints(self.robot, body, physicsClientId=c)) > 0
            out[name] = ObjectState(np.array(pos), np.array(quat), np.array(lin), np.array(ang), touching)
        return out

    def object_poses(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Ground-truth (position, xyzw quaternion) of the task's bodies; for scoring only."""
        return {name: (s.pos, s.quat) for name, s in self.object_states().items()}

    def success(self, task: str | None = None) -> bool:
        """The task's predicate on the current physics state."""
        if self.task is None:
            raise RuntimeError("success() before reset()")
        if task is not None and task != self.task.name:
            raise ValueError(f"the world holds task {self.task.name!r}, not {task!r}")
        s = self.object_states()
        return bool(self.task.predicate(s["object"], s["fixture"]))

    def reset_arm(self, q) -> None:
        """Put the arm's joints at `q` (rad), at rest, leaving fingers, objects and time as they
        are: an episode that starts away from a saved state's posture (the evaluation's
        far-start). A teleport, not motion: only before the episode's first step."""
        q = np.asarray(q, dtype=float).reshape(len(ARM))
        if not (np.all(np.isfinite(q)) and np.all(q >= LOWER) and np.all(q <= UPPER)):
            raise ValueError(f"arm joints {q.tolist()} are not finite and within the Panda's limits")
        for j, angle in zip(ARM, q.tolist()):
            p.resetJointState(self.robot, j, angle, 0.0, physicsClientId=self.client)

    def save_state(self) -> int:
        sid = p.saveState(physicsClientId=self.client)
        self._states[sid] = (self.steps, self._gripper)
        return sid

    def restore_state(self, state_id: int) -> float:
        """The saved physics state again; returns the gripper command it was saved with."""
        if state_id not in self._states:
            raise ValueError(f"no saved state {state_id} in this world (states are lost on reset)")
        p.restoreState(stateId=state_id, physicsClientId=self.client)
        self.steps, self._gripper = self._states[state_id]
        return self._gripper

    def close(self) -> None:
        if self.client is not None and p.isConnected(self.client):
            p.disconnect(physicsClientId=self.client)
        self.client = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def hand_link_pose(ee_pos, ee_quat) -> tuple:
    """The pose of link 7 (HAND_LINK) that puts the grasp target at (ee_pos, ee_quat xyzw):
    what PyBullet's IK is asked for, since the grasp target is no link of its own here."""
    return p.multiplyTransforms(list(ee_pos), list(ee_quat), *_TO_HAND_LINK)


@contextmanager
def _quiet_stdout():
    """Silence the C library's stdout (file descriptor 1) for the duration."""
    try:
        fd = os.dup(1)
    except OSError:             # no stdout to silence
        yield
        return
    sys.stdout.flush()          # what Python buffered belongs before the silence
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            yield
    finally:
        os.dup2(fd, 1)
        os.close(fd)

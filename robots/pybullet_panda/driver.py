"""PandaSimDriver: the PyBullet Panda world of one task, as a driver.

It speaks exactly what a hardware driver speaks: joint states, a measured end-effector pose
(noisy when configured), the gripper width. Ground truth (object poses, the task's success
predicate) stays in `self.world` for whoever scores a run in-process; it is never published.
"""

import numpy as np

from robots.driver import ACTIVE, Description, Driver, DriverError, Reading, TaskOutcome
from robots.ik import IKConfig, solve
from robots.kinematics import ArmModel
from robots.panda.config import PandaConfig
from robots.pybullet_panda.config import PandaDriverConfig
from robots.pybullet_panda.disturbance import Disturbance


def describe(config: PandaDriverConfig) -> Description:
    """What the sim driver of `config` says it is (`driver/info`); also what the in-process
    evaluator, which runs the same world without a driver, takes the arm's facts from."""
    arm = PandaConfig()
    return Description("pybullet-panda", tuple(arm.joint_names), tuple(arm.q_min), tuple(arm.q_max),
                       tuple(arm.v_max), config.sim.control_rate, config.stepping, arm.urdf_text(), arm.ee_frame,
                       config.disturbance.noise, tuple(arm.a_max), tuple(arm.j_max), tuple(arm.q_rest))


class PandaSimDriver(Driver):
    scores_task = True
    def __init__(self, config: PandaDriverConfig | None = None):
        self.config = config = config or PandaDriverConfig()
        super().__init__(describe(config))
        noise_seed, shove_seed = np.random.SeedSequence(config.seed).spawn(2)
        self.disturbance = Disturbance(config.disturbance, np.random.default_rng(noise_seed),
                                       np.random.default_rng(shove_seed))
        self.world = None
        self._demo_states = None                 # saved physics states of the scripted demo, once recorded
        self.model: ArmModel | None = None       # only for converting shoves to joint velocities
        self._qdot = np.zeros(self.description.n_joints)

    def _on_configure(self) -> None:
        # Imported here: pybullet prints a banner on import, and the config alone needs none of it.
        from robots.pybullet_panda.world import PandaWorld

        world = PandaWorld(self.config.sim)
        try:
            world.reset(self.config.task, self.config.seed)
        except Exception:
            world.close()
            raise
        self.world = world
        if self.config.disturbance.perturb:
            self.model = ArmModel.of(self.description)
            self.ik = IKConfig(dt=self.config.sim.control_dt)

    def _on_activate(self) -> None:
        self.disturbance.restart()

    def _on_deactivate(self) -> None:
        self.disturbance.restart()                # a shove under way ends with the activation

    def _read(self) -> Reading:
        s = self.world.observe()
        return Reading(s["t"], s["q"], s["qd"], self.disturbance.measured(s["ee_pos"]), s["ee_quat"],
                       s["gripper_width"])

    def _send(self, qdot: np.ndarray, gripper: float) -> None:
        self._qdot = qdot.copy()
        self._gripper = gripper

    def _advance(self, seconds: float) -> None:
        dt = self.config.sim.control_dt
        periods = round(seconds / dt)
        if periods < 1 or abs(periods * dt - seconds) > 1e-9:
            raise DriverError(f"pybullet-panda advances in whole control periods of {dt} s, not {seconds} s")
        for _ in range(periods):
            qdot = self._qdot
            if self.model is not None:
                qdot = self._shoved(qdot, dt)
            self.world.apply(qdot, self._gripper)

    def _shoved(self, qdot: np.ndarray, dt: float) -> np.ndarray:
        moving = self.mode == ACTIVE and bool(np.any(qdot != 0.0))
        s = self.world.observe()
        push = self.disturbance.shove(dt, moving, s["ee_pos"])
        if push is None:
            return qdot
        return solve(self.model, s["q"], push, np.zeros(3), self.ik).qdot

    def task_outcome(self) -> TaskOutcome:
        if self.world is None:
            raise DriverError("pybullet-panda: task_outcome() before configure()")
        states = self.world.object_states()
        obj, fixture = states["object"], states["fixture"]
        x, y, z = fixture.local(obj.pos)
        return TaskOutcome(self.config.task, self.world.success(),
                           f"object at ({x:+.3f}, {y:+.3f}, {z:+.3f}) m in the fixture frame, "
                           f"{'resting' if obj.resting() else 'moving or held'}")

    def restore_demo_state(self, k: int) -> float:
        """The scene as the task's scripted demo (this driver's task and seed) left it at its
        k-th saved state: 0 its start, k after its k-th gripper action. The demo is recorded in
        this world the first time, exactly as `cascade eval` records it in its own world, so an
        evaluation through the service starts every episode from the same physics state.
        A state that does not exist is refused before anything moves; should the expert fail
        while recording, the scene is rebuilt as configure left it."""
        from robots.pybullet_panda.expert import SAVED_STATES, record_demo

        if self.world is None:
            raise DriverError("pybullet-panda: configure the driver before resetting its scene")
        if not (isinstance(k, int) and 0 <= k < SAVED_STATES):
            raise DriverError(f"demo state {k} does not exist (the demo has {SAVED_STATES})")
        if self._demo_states is None:
            result = record_demo(self.config.task, self.config.seed, self.world)
            if not result.success:
                self.world.reset(self.config.task, self.config.seed)
                raise DriverError(f"the scripted expert failed on {self.config.task}; no demo states")
            self._demo_states = result.states
        gripper = self.world.restore_state(self._demo_states[k])
        self._qdot, self._gripper = np.zeros(len(self._qdot)), gripper    # (stepped with while inactive)
        return gripper

    def close(self) -> None:
        if self.world is not None:
            self.world.close()
            self.world = None

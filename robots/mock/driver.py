"""MockDriver: q += qdot dt inside the position limits, Pinocchio FK, a gripper that takes time."""

import numpy as np

from robots.driver import CLOSE, Description, Driver, Reading
from robots.kinematics import ArmModel
from robots.mock.config import MockConfig


class MockDriver(Driver):
    def __init__(self, config: MockConfig | None = None):
        self.config = config = config or MockConfig()
        arm = config.arm
        super().__init__(Description("mock", tuple(arm.joint_names), tuple(arm.q_min), tuple(arm.q_max),
                                     tuple(arm.v_max), config.rate_hz, config.stepping, arm.urdf_text(),
                                     arm.ee_frame, a_max=tuple(arm.a_max), j_max=tuple(arm.j_max),
                                     q_rest=tuple(arm.q_rest), grasp_sensing=False))
        self.model: ArmModel | None = None
        self.t = 0.0
        self.q = np.array(arm.q_rest if config.q0 is None else config.q0, dtype=float)
        self.qd = np.zeros(len(self.q))
        self.width = config.gripper_open
        self._qdot = np.zeros(len(self.q))

    def _on_configure(self) -> None:
        self.model = ArmModel.of(self.description)    # loading the URDF is the slow part (~10 ms)

    def _read(self) -> Reading:
        position, orientation = self.model.fk(self.q)
        return Reading(self.t, self.q.copy(), self.qd.copy(), position, orientation, self.width)

    def _send(self, qdot: np.ndarray, gripper: float) -> None:
        self._qdot = qdot.copy()
        self._gripper = gripper

    def _advance(self, seconds: float) -> None:
        before = self.q
        # A joint at its limit stops there, as a real arm's joint would: the reported velocity
        # is the motion that happened, not the command.
        self.q = np.clip(before + self._qdot * seconds, self.model.q_min, self.model.q_max)
        self.qd = (self.q - before) / seconds
        target = 0.0 if self._gripper == CLOSE else self.config.gripper_open
        step = self.config.gripper_speed * seconds
        self.width = min(max(target, self.width - step), self.width + step)
        self.t += seconds

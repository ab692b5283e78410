"""Forward kinematics and the end-effector Jacobian of an arm, with Pinocchio.

The URDF is loaded without meshes; gripper joints are locked (at their neutral value, which
does not move the end-effector frame of a parallel gripper), so `nq` is the arm's joint count
and the joint order is the URDF's, i.e. PyBullet's movable arm joints.
"""

import math

import numpy as np
import pinocchio as pin

from robots.errors import KinematicsError
from robots.panda.config import PandaConfig

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def _readonly(values) -> np.ndarray:
    a = np.array(values, dtype=float)
    a.flags.writeable = False
    return a


class ArmModel:
    """Kinematics of one arm. Not thread-safe: every call writes into one `pin.Data`."""

    def __init__(self, config: PandaConfig | None = None):
        config = PandaConfig() if config is None else config
        full = pin.buildModelFromUrdf(config.urdf_path)
        locked = [full.getJointId(name) for name in config.finger_joint_names]
        if any(j >= full.njoints for j in locked):
            raise KinematicsError(f"{config.urdf_path} lacks one of the joints {config.finger_joint_names}")
        self.model = pin.buildReducedModel(full, locked, pin.neutral(full))
        self.data = self.model.createData()
        names = tuple(self.model.names[1:])
        if names != tuple(config.joint_names) or self.model.nq != len(names):
            raise KinematicsError(f"{config.urdf_path}: joints {names} are not the configured {config.joint_names}")
        if not self.model.existFrame(config.ee_frame):
            raise KinematicsError(f"{config.urdf_path} has no frame {config.ee_frame!r}")
        self.config = config
        self.ee_frame_id = self.model.getFrameId(config.ee_frame)
        self.nq = self.model.nq
        self.joint_names = names
        self.q_min = _readonly(config.q_min)
        self.q_max = _readonly(config.q_max)
        self.v_max = _readonly(config.v_max)
        self.q_rest = _readonly(config.q_rest)
        self.q_mid = _readonly((self.q_min + self.q_max) / 2)
        self.q_half_range = _readonly((self.q_max - self.q_min) / 2)
        self._bands = {}

    @classmethod
    def from_config(cls, config: PandaConfig) -> "ArmModel":
        return cls(config)

    def check_q(self, q) -> np.ndarray:
        """`q` as a float array of shape (nq,), or KinematicsError if it is malformed or not finite."""
        try:
            q = np.asarray(q, dtype=float)
        except (TypeError, ValueError) as exc:
            raise KinematicsError(f"joint positions are not numbers: {exc}") from None
        if q.shape != (self.nq,):
            raise KinematicsError(f"joint positions need shape ({self.nq},), got {q.shape}")
        # A finite sum proves every entry finite; np.isfinite only settles the rare rest (overflow).
        if not math.isfinite(sum(q.tolist())) and not np.isfinite(q).all():
            raise KinematicsError(f"joint positions must be finite, got {q}")
        return q

    def fk(self, q) -> tuple[np.ndarray, np.ndarray]:
        """End-effector position (3,) and orientation as a unit quaternion xyzw (4,), world frame."""
        q = self.check_q(q)
        pin.forwardKinematics(self.model, self.data, q)
        placement = pin.updateFramePlacement(self.model, self.data, self.ee_frame_id)
        return placement.translation.copy(), pin.Quaternion(placement.rotation).coeffs().copy()

    def jacobian(self, q) -> np.ndarray:
        """End-effector Jacobian (6, nq), LOCAL_WORLD_ALIGNED: rows are (linear xyz, angular xyz)."""
        return self.jacobian_unchecked(self.check_q(q))

    def jacobian_unchecked(self, q: np.ndarray) -> np.ndarray:
        """`jacobian` for a `q` that `check_q` already accepted (the IK hot path)."""
        return pin.computeFrameJacobian(self.model, self.data, q, self.ee_frame_id, _LWA)

    def clear_band(self, margin: float, dt: float) -> tuple[list, list]:
        """(lower, upper) joint positions, as lists, strictly between which no joint gets within
        `margin` of its limits in `dt` at any velocity within v_max (1e-9 rad to spare, for
        rounding). Memoised per (margin, dt): the IK tests every tick's q against it."""
        band = self._bands.get((margin, dt))
        if band is None:
            reach = margin + self.v_max * (dt * (1.0 + 1e-9)) + 1e-9
            band = self._bands[(margin, dt)] = ((self.q_min + reach).tolist(), (self.q_max - reach).tolist())
        return band

    def within_limits(self, q, tolerance: float = 0.0) -> bool:
        q = self.check_q(q)
        return bool(np.all(q >= self.q_min - tolerance) and np.all(q <= self.q_max + tolerance))

"""Forward kinematics and the end-effector Jacobian of an arm, with Pinocchio.

The model is built from URDF text (what a driver serves on `driver/info`), without meshes;
every movable joint that is not one of the arm's (a parallel gripper's fingers) is locked at
its neutral value, which does not move the end-effector frame. `nq` is then the arm's joint
count and the joint order is the URDF's. Models are cached by the URDF's hash: a service that
sees the same arm again (a driver restarted, a second robot of the same kind) parses it once.
"""

import functools
import math

import numpy as np
import pinocchio as pin

from robots.driver import urdf_sha256
from robots.errors import KinematicsError

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def _readonly(values) -> np.ndarray:
    a = np.array(values, dtype=float)
    a.flags.writeable = False
    return a


@functools.lru_cache(maxsize=16)
def _reduced_model(urdf: str, joint_names: tuple[str, ...]) -> pin.Model:
    try:
        full = pin.buildModelFromXML(urdf)
    except (RuntimeError, ValueError) as e:
        raise KinematicsError(f"the URDF does not parse: {e}") from None
    missing = [name for name in joint_names if not full.existJointName(name)]
    if missing:
        raise KinematicsError(f"the URDF has no joint {', '.join(missing)}; its joints: {', '.join(full.names[1:])}")
    locked = [j for j in range(1, full.njoints) if full.names[j] not in joint_names]
    return pin.buildReducedModel(full, locked, pin.neutral(full)) if locked else full


class ArmModel:
    """Kinematics of one arm. Not thread-safe: every call writes into one `pin.Data`."""

    def __init__(self, urdf: str, joint_names, ee_frame: str, q_min, q_max, v_max, q_rest=()):
        joint_names = tuple(joint_names)
        self.model = _reduced_model(urdf, joint_names)
        self.data = self.model.createData()
        names = tuple(self.model.names[1:])
        if names != joint_names or self.model.nq != len(names):
            raise KinematicsError(f"the URDF's arm joints are {names} (nq {self.model.nq}), not {joint_names}")
        if not self.model.existFrame(ee_frame):
            raise KinematicsError(f"the URDF has no frame {ee_frame!r}")
        self.urdf_sha256 = urdf_sha256(urdf)
        self.ee_frame = ee_frame
        self.ee_frame_id = self.model.getFrameId(ee_frame)
        self.nq = self.model.nq
        self.joint_names = names
        for name, values in (("q_min", q_min), ("q_max", q_max), ("v_max", v_max)):
            if len(values) != self.nq:
                raise KinematicsError(f"{name} has {len(values)} values for {self.nq} joints")
        self.q_min = _readonly(q_min)
        self.q_max = _readonly(q_max)
        self.v_max = _readonly(v_max)
        self.q_mid = _readonly((self.q_min + self.q_max) / 2)
        self.q_half_range = _readonly((self.q_max - self.q_min) / 2)
        # The IK's null-space pull goes toward the rest posture; without one, mid-range.
        self.q_rest = _readonly(q_rest) if len(q_rest) else self.q_mid
        if self.q_rest.shape != (self.nq,):
            raise KinematicsError(f"q_rest has {len(q_rest)} values for {self.nq} joints")
        self._bands = {}

    @classmethod
    def of(cls, description) -> "ArmModel":
        """The model a driver's description (robots.driver.Description or a DriverInfo) names."""
        return cls(description.urdf, description.joint_names, description.ee_frame, description.q_min,
                   description.q_max, description.v_max, description.q_rest)

    @classmethod
    def panda(cls) -> "ArmModel":
        """The pybullet_data Panda, for in-process tools that run the PyBullet world directly."""
        from robots.panda.config import PandaConfig

        arm = PandaConfig()
        return cls(arm.urdf_text(), arm.joint_names, arm.ee_frame, arm.q_min, arm.q_max, arm.v_max, arm.q_rest)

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

    def clear_band(self, margin: float, dt: float, braking: tuple = ()) -> tuple[list, list]:
        """(lower, upper) joint positions, as lists, strictly between which no joint gets within
        `margin` of its limits moving dt at any velocity within v_max and then braking at
        `braking` (rad/s^2 per joint; () = not braking) (1e-9 rad to spare, for rounding).
        Memoised per (margin, dt, braking): the IK tests every tick's q against it."""
        band = self._bands.get((margin, dt, braking))
        if band is None:
            stop = self.v_max * self.v_max / (2.0 * np.asarray(braking)) if braking else 0.0
            reach = margin + self.v_max * (dt * (1.0 + 1e-9)) + stop * (1.0 + 1e-9) + 1e-9
            band = self._bands[(margin, dt, braking)] = ((self.q_min + reach).tolist(), (self.q_max - reach).tolist())
        return band

    def within_limits(self, q, tolerance: float = 0.0) -> bool:
        q = self.check_q(q)
        return bool(np.all(q >= self.q_min - tolerance) and np.all(q <= self.q_max + tolerance))

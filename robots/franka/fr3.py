"""The Franka Research 3's limits as Franka documents them (docs: "Limits for Franka Research 3",
control-parameters-joint-fr3.csv), which the arm itself does not tell the driver: franky-control
2.0 reports the Panda's (FER) acceleration and jerk limits whatever the arm (15-20 rad/s^2 where
the FR3 allows 10), and the URDF's joint ranges are the mechanism's, wider than the FCI's.

The velocity limits are the most the FR3 allows anywhere; near a position limit it allows less
(its position-dependent velocity limits), which the driver does not model: keep away from the
joint limits at speed (docs/hardware.md)."""

from dataclasses import dataclass

URDF_NAME = "fr3"     # the robot name of the FR3's URDF (franka_description; what `robot.model_urdf` holds)


@dataclass(frozen=True)
class ArmLimits:
    q_min: tuple[float, ...]        # rad
    q_max: tuple[float, ...]        # rad
    v_max: tuple[float, ...]        # rad/s
    a_max: tuple[float, ...]        # rad/s^2
    j_max: tuple[float, ...]        # rad/s^3


FR3 = ArmLimits(
    q_min=(-2.7437, -1.7837, -2.9007, -3.0421, -2.8065, 0.5445, -3.0159),
    q_max=(2.7437, 1.7837, 2.9007, -0.1518, 2.8065, 4.5169, 3.0159),
    v_max=(2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26),
    a_max=(10.0,) * 7,
    j_max=(5000.0,) * 7,
)

# The highest collision threshold the driver takes, per joint (N m) and per Cartesian axis (N, N m):
# the highest in common use (Franka's examples stay at 20-40; franka_ros users at 100, to keep a
# stiff contact from reflexing). Above the FR3's joint torques (87 / 12 N m), a threshold (a
# typo of 2000 for 20) would turn collision detection off without a word.
COLLISION_MAX = 100.0

"""What the session-log tests record: a robot's states and a goal's statuses, stamped."""

from robots.protocol import messages as m

ROBOT = "panda0"
T0 = 1_700_000_000_000_000_000


def state(seq: int) -> m.RobotState:
    return m.RobotState(timestamp=m.Time(1_700_000_000, seq), seq=seq, t=0.05 * seq,
                        joints=m.JointStates(["j1", "j2"], [0.1 * seq, -0.2], [0.0, 0.5]),
                        ee_pose=m.PoseInFrame(m.Time(1_700_000_000, seq), "world",
                                              m.Pose(m.Vector3(0.4, 0.0, 0.3), m.Quaternion(0.0, 0.0, 0.0, 1.0))),
                        gripper_width=0.04, mode="active")


def goal(goal_id: str, seq: int, state: str, reason: str = "") -> m.GoalStatus:
    return m.GoalStatus(timestamp=m.now(), seq=seq, robot=ROBOT, goal_id=goal_id, skill="ketchup",
                        version=2, state=state, reason=reason)

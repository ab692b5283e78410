"""A driver's `Description` as the `driver/info` message, its `Reading` as the `state` message,
a queryable that serves the description for a program that plays a driver itself (a
benchmark's or a test's fake robots), and the query that asks a driver for it."""

from robots.driver import Description, Reading
from robots.errors import ProtocolError
from robots.protocol import keys
from robots.protocol import messages as m
from robots.protocol.session import reply


def driver_info(d: Description, robot: str, seq: int = 0, mode: str = "inactive", fault: str = "") -> m.DriverInfo:
    """A driver's description as the `driver/info` message."""
    return m.DriverInfo(timestamp=m.now(), seq=seq, robot=robot, driver=d.driver, joint_names=list(d.joint_names),
                        q_min=list(d.q_min), q_max=list(d.q_max), v_max=list(d.v_max), rate_hz=d.rate_hz,
                        stepping=d.stepping, urdf=d.urdf, urdf_sha256=d.urdf_sha256, ee_frame=d.ee_frame, mode=mode,
                        position_sigma=d.position_sigma, a_max=list(d.a_max), j_max=list(d.j_max),
                        q_rest=list(d.q_rest), fault=fault[:m.MAX_TEXT], grasp_sensing=d.grasp_sensing)


def robot_state(r: Reading, joint_names, seq: int, mode: str) -> m.RobotState:
    """A reading as the `state` message, stamped now."""
    stamp = m.now()
    x, y, z = r.ee_position.tolist()
    qx, qy, qz, qw = r.ee_orientation_xyzw.tolist()
    return m.RobotState(timestamp=stamp, seq=seq, t=r.t, joints=m.JointStates(list(joint_names), r.q.tolist(), r.qd.tolist()),
                        ee_pose=m.PoseInFrame(stamp, "world", m.Pose(m.Vector3(x, y, z), m.Quaternion(qx, qy, qz, qw))),
                        gripper_width=r.gripper_width, mode=mode)


def ee_pose_of(state: m.RobotState) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    """The end effector's position and xyzw orientation in a `state` message (robot_state's inverse)."""
    p, o = state.ee_pose.pose.position, state.ee_pose.pose.orientation
    return (p.x, p.y, p.z), (o.x, o.y, o.z, o.w)


def declare_info(session, robot: str, description: Description, mode: str = "active"):
    """A `driver/info` queryable answering with `description`: for a program that plays a
    driver itself (a benchmark's or a test's fake robots) instead of running a DriverNode."""
    def answer(query):
        reply(query, driver_info(description, robot, mode=mode), keys.robot_key(robot, keys.DRIVER_INFO))
    return session.declare_queryable(keys.robot_key(robot, keys.DRIVER_INFO), answer)


def ask_info(session, robot: str, timeout: float) -> tuple[m.DriverInfo | None, str]:
    """One query of the robot's `driver/info`: (its description, "") or (None, why not)."""
    why = "nothing answered"
    for answer in session.get(keys.robot_key(robot, keys.DRIVER_INFO), timeout=timeout):
        if answer.ok is None:
            why = f"an error reply: {answer.err.payload.to_bytes()[:200]!r}"
            continue
        try:
            return m.decode(answer.ok.payload.to_bytes(), m.DriverInfo), ""
        except ProtocolError as e:
            why = f"a description that does not decode: {e}"
    return None, why

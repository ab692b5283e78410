"""A driver's `Description` as the `driver/info` message, and a queryable that serves one for a
program that plays a driver itself (a benchmark's or a test's fake robots)."""

from robots.driver import Description
from robots.protocol import keys
from robots.protocol import messages as m
from robots.protocol.session import reply


def driver_info(d: Description, robot: str, seq: int = 0, mode: str = "inactive", fault: str = "") -> m.DriverInfo:
    """A driver's description as the `driver/info` message."""
    return m.DriverInfo(timestamp=m.now(), seq=seq, robot=robot, driver=d.driver, joint_names=list(d.joint_names),
                        q_min=list(d.q_min), q_max=list(d.q_max), v_max=list(d.v_max), rate_hz=d.rate_hz,
                        stepping=d.stepping, urdf=d.urdf, urdf_sha256=d.urdf_sha256, ee_frame=d.ee_frame, mode=mode,
                        position_sigma=d.position_sigma, a_max=list(d.a_max), j_max=list(d.j_max),
                        q_rest=list(d.q_rest), fault=fault[:4096])


def declare_info(session, robot: str, description: Description, mode: str = "active"):
    """A `driver/info` queryable answering with `description`: for a program that plays a
    driver itself (a benchmark's or a test's fake robots) instead of running a DriverNode."""
    def answer(query):
        reply(query, driver_info(description, robot, mode=mode), keys.robot_key(robot, keys.DRIVER_INFO))
    return session.declare_queryable(keys.robot_key(robot, keys.DRIVER_INFO), answer)

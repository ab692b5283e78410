"""A Franka's description from what the arm reports: its URDF with the TCP added as a fixed
frame on the flange (so FK gives exactly the `O_T_EE` franky reports) and franky's per-joint
limits, held to the FR3's documented ones (robots/franka/fr3.py: franky reports the Panda's),
scaled by the relative dynamics factor."""

import xml.etree.ElementTree as ET

import pinocchio as pin

from robots.driver import Description, DriverConfigError
from robots.franka.config import FrankaConfig
from robots.franka.fr3 import FR3, URDF_NAME

DRIVER = "franka"
MOVABLE = ("revolute", "continuous", "prismatic")


def _rpy(quaternion_xyzw) -> tuple[float, float, float]:
    """URDF roll-pitch-yaw (fixed axes x, y, z) of a unit quaternion (Pinocchio's conversion,
    exact to ~1e-15 even at gimbal lock)."""
    x, y, z, w = (float(v) for v in quaternion_xyzw)
    rotation = pin.Quaternion(w, x, y, z).normalized().toRotationMatrix()
    return tuple(float(v) for v in pin.rpy.matrixToRpy(rotation))


def _flange(root: ET.Element) -> str:
    """The arm's last link: the one leaf of the chain (a hand-less URDF), named like `link8`."""
    parents = {j.find("parent").get("link") for j in root.iter("joint") if j.find("parent") is not None}
    leaves = [link.get("name") for link in root.iter("link") if link.get("name") not in parents]
    named = [name for name in leaves if name.endswith("link8")]
    if len(named) == 1 or len(leaves) == 1:
        return (named or leaves)[0]
    raise DriverConfigError(f"the arm's URDF has no single flange link (leaf links: {', '.join(leaves)}); "
                            "a Franka's model ends in link8")


def with_tcp(urdf: str, translation, quaternion_xyzw) -> tuple[str, str]:
    """(the URDF with a fixed frame at the TCP added on the flange, that frame's name)."""
    try:
        root = ET.fromstring(urdf)
    except ET.ParseError as e:
        raise DriverConfigError(f"the arm's URDF does not parse: {e}") from None
    flange = _flange(root)
    ee = f"{root.get('name') or 'franka'}_ee"
    if any(link.get("name") == ee for link in root.iter("link")):
        raise DriverConfigError(f"the arm's URDF already has a link {ee!r}; cannot add the TCP frame under that name")
    xyz = " ".join(repr(float(v)) for v in translation)
    rpy = " ".join(repr(v) for v in _rpy(quaternion_xyzw))
    tcp = (f'  <joint name="{ee}_joint" type="fixed">\n    <parent link="{flange}"/>\n    <child link="{ee}"/>\n'
           f'    <origin xyz="{xyz}" rpy="{rpy}"/>\n  </joint>\n  <link name="{ee}"/>\n')
    end = urdf.rfind("</robot>")
    return urdf[:end] + tcp + urdf[end:], ee


def planning_limits(urdf: str, v_limit, a_limit, j_limit) -> tuple[tuple, tuple, tuple]:
    """franky's velocity, acceleration and jerk limits, each no higher than the FR3's when the
    URDF is an FR3's: what the driver sets franky to plan within, and describes (scaled)."""
    if _name(urdf) != URDF_NAME:
        return tuple(map(float, v_limit)), tuple(map(float, a_limit)), tuple(map(float, j_limit))
    return tuple(tuple(min(float(v), arm) for v, arm in zip(values, fr3))
                 for values, fr3 in ((v_limit, FR3.v_max), (a_limit, FR3.a_max), (j_limit, FR3.j_max)))


def _name(urdf: str) -> str:
    try:
        return ET.fromstring(urdf).get("name") or ""
    except ET.ParseError:
        return ""       # with_tcp says why


def describe(urdf: str, f_t_ee, v_limit, a_limit, j_limit, config: FrankaConfig) -> Description:
    """The driver's description from the arm's URDF, its TCP (`F_T_EE` as (translation,
    quaternion xyzw)) and franky's per-joint limits (held to an FR3's), scaled by the relative
    dynamics factor."""
    urdf, ee = with_tcp(urdf, *f_t_ee)
    joints = [j for j in ET.fromstring(urdf).iter("joint") if j.get("type") in MOVABLE]
    names = tuple(j.get("name") for j in joints)
    if len(names) != len(FR3.q_min):
        raise DriverConfigError(f"the arm's URDF has {len(names)} movable joints ({', '.join(names)}), "
                                f"not an FR3's {len(FR3.q_min)}")
    limits = [j.find("limit") for j in joints]
    if any(lim is None for lim in limits):
        raise DriverConfigError("the arm's URDF lacks a <limit> on a joint")
    q_min = tuple(float(lim.get("lower")) for lim in limits)
    q_max = tuple(float(lim.get("upper")) for lim in limits)
    if _name(urdf) == URDF_NAME:      # the URDF's ranges are the mechanism's, wider than the FCI's
        q_min = tuple(max(q, arm) for q, arm in zip(q_min, FR3.q_min))
        q_max = tuple(min(q, arm) for q, arm in zip(q_max, FR3.q_max))
    v_limit, a_limit, j_limit = planning_limits(urdf, v_limit, a_limit, j_limit)
    urdf_v = [float(lim.get("velocity", "inf")) for lim in limits]
    rdf = config.relative_dynamics_factor
    # franky's limits are the ones it plans within; the URDF's velocity caps them (the service refuses more)
    v_max = tuple(min(float(v) * rdf, u) for v, u in zip(v_limit, urdf_v))
    a_max = tuple(float(a) * rdf for a in a_limit)
    j_max = tuple(float(j) * rdf for j in j_limit)
    if len(config.q_rest) != len(names):
        raise DriverConfigError(f"FrankaConfig.q_rest needs {len(names)} values, got {len(config.q_rest)}")
    for i, (lo, r, hi) in enumerate(zip(q_min, config.q_rest, q_max)):
        if not lo <= r <= hi:
            raise DriverConfigError(f"FrankaConfig.q_rest[{i}] = {r} is outside {names[i]}'s limits [{lo}, {hi}]")
    return Description(DRIVER, names, q_min, q_max, v_max, config.rate_hz, "hardware", urdf, ee,
                       a_max=a_max, j_max=j_max, q_rest=config.q_rest, grasp_sensing=config.gripper)

"""The observation layouts of an HDF5 demo group: robomimic / robosuite, and LIBERO.

Both keep one group per demo, ``data/demo_<i>``, with ``actions`` (N, 7), the last column the
gripper command (-1 open / +1 close); they differ in the names under ``obs/``:

    robomimic / robosuite            LIBERO
    obs/robot0_eef_pos   (N, 3)      obs/ee_pos          (N, 3)
    obs/robot0_eef_quat  (N, 4) xyzw obs/ee_ori          (N, 3) axis-angle (rotation vector)
                                     obs/ee_states       (N, 6) ee_pos then ee_ori (when those two are absent)
    obs/robot0_gripper_qpos (N, 2)   obs/gripper_states  (N, 2) finger joints

(LIBERO also has ``joint_states`` (N, 7) and the camera images; neither is used.) A group with
the robomimic names is read as robomimic even if it has LIBERO's too. Axis-angle orientations
become xyzw quaternions with scipy, made sign-continuous (q and -q are the same rotation; a
rotation vector near pi flips direction, the quaternion must not).
"""

from dataclasses import dataclass

import h5py
import numpy as np
from scipy.spatial.transform import Rotation

from skills.demo import MAX_FRAMES, continuous
from skills.errors import DemoError

MAX_VALUES = MAX_FRAMES * 64      # numbers in one column read: far above any demo's (7 action values a frame)


@dataclass(frozen=True)
class Observations:
    """What one demo group says about the end effector, and under which keys."""

    layout: str                      # "robomimic" or "LIBERO"
    positions: np.ndarray            # (N, 3)
    orientations: np.ndarray | None  # (N, 4) xyzw
    fingers: np.ndarray | None       # (N, 2) finger joints
    position_key: str
    fingers_key: str | None


def read_observations(group: h5py.Group, where: str) -> Observations:
    """The end effector's observations of `group` in whichever layout it has; a DemoError listing
    the keys found when it has neither."""
    obs = group.get("obs")
    if isinstance(obs, h5py.Group) and "robot0_eef_pos" in obs:
        return _robomimic(group, where)
    if isinstance(obs, h5py.Group) and ("ee_pos" in obs or "ee_states" in obs):
        return _libero(group, where)
    raise DemoError(f"{where}: missing dataset obs/robot0_eef_pos (robomimic/robosuite) or obs/ee_pos / "
                    f"obs/ee_states (LIBERO); found {found_keys(group)}")


def found_keys(group: h5py.Group) -> str:
    """e.g. "obs/{agentview_rgb, joint_states}, actions, rewards": for messages."""
    parts = []
    for key in sorted(group.keys(), key=str):      # a damaged file's names may come back as bytes
        node = None if outside(group, key) else group.get(key)     # None too for a link to nothing
        if isinstance(node, h5py.Group):
            inner = ", ".join(map(str, sorted(node.keys(), key=str)))
            parts.append(f"{key}/{{{inner}}}" if inner else f"{key}/ (empty)")
        else:
            parts.append(str(key))
    return ", ".join(parts) if parts else "no keys"


def quaternions_from_axis_angle(rotvec: np.ndarray) -> np.ndarray:
    """(N, 3) rotation vectors -> (N, 4) unit quaternions xyzw, each in the hemisphere of the last."""
    quat = Rotation.from_rotvec(rotvec).as_quat()
    return continuous(quat)


def outside(group: h5py.Group, key: str) -> bool:
    """Whether `group[key]` reaches out of the file: an external link, whose target (a FIFO
    would block for ever) and contents are not what the file's hash covers."""
    parts = key.split("/")
    for depth in range(1, len(parts) + 1):
        link = group.get("/".join(parts[:depth]), getlink=True)
        if isinstance(link, h5py.ExternalLink):
            return True
        if link is None:
            return False
    return False


def dataset(group: h5py.Group, key: str, where: str) -> np.ndarray | None:
    """`group[key]` as float64, None when absent; a DemoError when it is no dataset of real
    numbers held in the file, or one larger than a demonstration's columns can be."""
    if outside(group, key):
        raise DemoError(f"{where}: {key} is a link to another file; a demonstration's data must be in its own")
    node = group.get(key)
    if node is None:
        if group.get(key, getlink=True) is not None:
            raise DemoError(f"{where}: {key} is a link to nothing (its file or object is missing)")
        return None
    if not isinstance(node, h5py.Dataset):
        raise DemoError(f"{where}: {key} is not a dataset")
    if node.external or node.is_virtual:        # raw data elsewhere (a FIFO, /dev/zero, another file)
        raise DemoError(f"{where}: {key} keeps its data outside the file; a demonstration's data must be in its own")
    if node.dtype.kind not in "iuf":            # bools, complex numbers, strings would be coerced silently
        raise DemoError(f"{where}: {key} holds {node.dtype} values, not integer or floating-point numbers")
    if node.size > MAX_VALUES:                  # declared sizes: a 19 KB file may declare 48 GiB
        raise DemoError(f"{where}: {key} has shape {node.shape}: more than a demonstration of {MAX_FRAMES:,} "
                        f"frames holds")
    return np.asarray(node[()], dtype=np.float64)


def check_rows(a: np.ndarray, cols: int | None, key: str, where: str, n: int | None = None) -> int:
    ok_cols = a.ndim == 2 and (cols is None and a.shape[1] in (2, 3) or a.shape[1] == cols)
    if not ok_cols or (n is not None and a.shape[0] != n):
        want = f"({n if n is not None else 'N'}, {cols if cols is not None else '2 or 3'})"
        raise DemoError(f"{where}: {key} must have shape {want}, got {a.shape}")
    return a.shape[0]


def _robomimic(group: h5py.Group, where: str) -> Observations:
    pos = dataset(group, "obs/robot0_eef_pos", where)
    check_rows(pos, 3, "obs/robot0_eef_pos", where)
    return Observations("robomimic", pos, dataset(group, "obs/robot0_eef_quat", where),
                        dataset(group, "obs/robot0_gripper_qpos", where), "obs/robot0_eef_pos",
                        "obs/robot0_gripper_qpos")


def _libero(group: h5py.Group, where: str) -> Observations:
    states = dataset(group, "obs/ee_states", where)
    if states is not None:
        check_rows(states, 6, "obs/ee_states", where)
    pos, pos_key = dataset(group, "obs/ee_pos", where), "obs/ee_pos"
    if pos is None:
        pos, pos_key = states[:, :3], "obs/ee_states[:, 0:3]"
    n = check_rows(pos, 3, pos_key, where)
    if states is not None:
        check_rows(states, 6, "obs/ee_states", where, n)     # the same frames as the positions
    rotvec, rot_key = dataset(group, "obs/ee_ori", where), "obs/ee_ori"
    if rotvec is None and states is not None:
        rotvec, rot_key = states[:, 3:6], "obs/ee_states[:, 3:6]"
    quat = None
    if rotvec is not None:
        check_rows(rotvec, 3, f"{rot_key} (axis-angle)", where, n)
        if not np.all(np.isfinite(rotvec)):
            bad = int(np.argmax(~np.all(np.isfinite(rotvec), axis=1)))
            raise DemoError(f"{where}: {rot_key} contain NaN or Inf (first bad frame {bad})")
        quat = quaternions_from_axis_angle(rotvec)
    return Observations("LIBERO", pos, quat, dataset(group, "obs/gripper_states", where), pos_key,
                        "obs/gripper_states")

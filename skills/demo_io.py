"""Read and write demonstration files.

HDF5 (``.hdf5`` / ``.h5``): the robomimic / LIBERO layout, one group per demo::

    data/demo_<i>/obs/robot0_eef_pos       (N, 3) metres, required
    data/demo_<i>/obs/robot0_eef_quat      (N, 4) xyzw, optional
    data/demo_<i>/obs/robot0_gripper_qpos  (N, 2) finger joints, optional
    data/demo_<i>/actions                  (N, k) last column = gripper, -1 open / +1 close
    data/demo_<i>.attrs["dt"]              optional; else control_freq in data.attrs["env_args"]

npz (``.npz``), one demo per file, loaded without pickle. Either the robomimic names
(``robot0_eef_pos``, ``robot0_eef_quat``, ``robot0_gripper_qpos``, ``actions``) or the short
names (``positions`` (N, 2|3), ``orientations`` (N, 4) xyzw, ``gripper`` (N,)), plus an
optional scalar ``dt``.

MCAP (``.mcap``): a recording of one robot's states (``cascade record --from-robot``), read by
skills/demo_mcap.py.

The gripper command comes from the sign of the action's last column (> 0 closed, else open);
without actions, from the finger opening; with neither, it is open throughout.
"""

import json
from pathlib import Path

import h5py
import numpy as np

from skills.demo import CLOSE, OPEN, Demo
from skills.demo_mcap import read_mcap_demo
from skills.errors import DemoError

HDF5_SUFFIXES = (".hdf5", ".h5")
NPZ_SUFFIXES = (".npz",)
MCAP_SUFFIXES = (".mcap",)
DEFAULT_DT = 0.05
QPOS_OPEN, QPOS_CLOSED = (0.04, -0.04), (0.0, 0.0)
MIN_WIDTH_RANGE = 0.002

_NPZ_KEYS = {
    "positions": ("robot0_eef_pos", "positions"),
    "orientations": ("robot0_eef_quat", "orientations"),
    "qpos": ("robot0_gripper_qpos", None),
    "actions": ("actions", None),
    "gripper": (None, "gripper"),
}


def example_demo_path() -> Path:
    """The shipped example: a synthetic 3-D pick-and-place demo at 20 Hz."""
    return Path(__file__).resolve().parent / "data" / "example_pick_place.hdf5"


def read_demo(path, index: int = 0) -> Demo:
    """Read demo number ``index`` from an HDF5, npz or MCAP file; any problem raises DemoError."""
    path = Path(path)
    suffix = path.suffix.lower()
    supported = ", ".join(HDF5_SUFFIXES + NPZ_SUFFIXES + MCAP_SUFFIXES)
    if suffix not in HDF5_SUFFIXES + NPZ_SUFFIXES + MCAP_SUFFIXES:
        raise DemoError(f"{path}: unsupported file type {suffix or '(none)'!r}; supported: {supported}")
    if not path.is_file():
        raise DemoError(f"{path}: file does not exist")
    if suffix in HDF5_SUFFIXES:
        return _read_hdf5(path, index)
    if suffix in MCAP_SUFFIXES:
        return read_mcap_demo(path, index)
    return _read_npz(path, index)


def write_demo_hdf5(path, demos, env_name: str = "skill-cascade") -> Path:
    """Write one Demo or a sequence of them as data/demo_0, data/demo_1, ... (robomimic layout)."""
    path = Path(path)
    demos = [demos] if isinstance(demos, Demo) else list(demos)
    if not demos:
        raise DemoError(f"{path}: no demonstrations to write")
    if path.suffix.lower() not in HDF5_SUFFIXES:
        raise DemoError(f"{path}: HDF5 files must end in {' or '.join(HDF5_SUFFIXES)}")
    for i, demo in enumerate(demos):
        if demo.dim != 3:
            raise DemoError(f"{path}: demo {i} ({demo.source}) has d = {demo.dim}; "
                            "HDF5 is for 3-D arm demos, write d = 2 demos as .npz (positions key)")
    env_args = {"env_name": env_name, "type": 1,
                "env_kwargs": {"control_freq": int(round(1.0 / demos[0].dt))}}
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["total"] = int(sum(d.frames for d in demos))
        data.attrs["env_args"] = json.dumps(env_args)
        for i, demo in enumerate(demos):
            g = data.create_group(f"demo_{i}")
            g.attrs["num_samples"] = demo.frames
            g.attrs["dt"] = float(demo.dt)
            obs = g.create_group("obs")
            obs.create_dataset("robot0_eef_pos", data=np.asarray(demo.positions, dtype=np.float64))
            if demo.orientations is not None:
                obs.create_dataset("robot0_eef_quat", data=np.asarray(demo.orientations, dtype=np.float64))
            closed = demo.gripper > 0
            qpos = np.where(closed[:, None], QPOS_CLOSED, QPOS_OPEN)
            obs.create_dataset("robot0_gripper_qpos", data=qpos)
            actions = np.zeros((demo.frames, 7))
            actions[:-1, :3] = np.diff(demo.positions, axis=0)
            actions[:, 6] = demo.gripper
            g.create_dataset("actions", data=actions)
    return path


def _read_hdf5(path: Path, index: int) -> Demo:
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise DemoError(f"{path}: not an HDF5 file ({e})") from None
    with f:
        data = f.get("data")
        if not isinstance(data, h5py.Group):
            raise DemoError(f"{path}: missing 'data' group (expected the robomimic layout data/demo_<i>)")
        name = f"demo_{index}"
        group = data.get(name)
        if not isinstance(group, h5py.Group):
            raise DemoError(f"{path}: no demo with index {index} (data/{name}); "
                            f"available indices: {_demo_indices(data) or 'none'}")
        where = f"{path} [data/{name}]"
        pos = _dataset(group, "obs/robot0_eef_pos", where, required=True)
        n = _check_rows(pos, 3, "obs/robot0_eef_pos", where)
        quat = _dataset(group, "obs/robot0_eef_quat", where)
        qpos = _dataset(group, "obs/robot0_gripper_qpos", where)
        actions = _dataset(group, "actions", where)
        dt = _hdf5_dt(group, data, where)
    return _build(where, n, pos, quat, qpos, actions, None, dt)


def _demo_indices(data: h5py.Group) -> list[int]:
    names = [k[len("demo_"):] for k in data.keys() if k.startswith("demo_")]
    return sorted(int(s) for s in names if s.isdigit())


def _dataset(group: h5py.Group, key: str, where: str, required: bool = False) -> np.ndarray | None:
    node = group.get(key)
    if node is None:
        if required:
            raise DemoError(f"{where}: missing dataset {key}")
        return None
    if not isinstance(node, h5py.Dataset):
        raise DemoError(f"{where}: {key} is not a dataset")
    try:
        return np.asarray(node[()], dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise DemoError(f"{where}: {key} is not numeric ({e})") from None


def _hdf5_dt(group: h5py.Group, data: h5py.Group, where: str) -> float:
    if "dt" in group.attrs:
        return _positive(group.attrs["dt"], "dt attribute", where)
    if "env_args" not in data.attrs:
        return DEFAULT_DT
    raw = data.attrs["env_args"]
    try:
        env_args = json.loads(raw.decode() if isinstance(raw, bytes) else str(raw))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DemoError(f"{where}: data.attrs['env_args'] is not valid JSON ({e})") from None
    freq = env_args.get("env_kwargs", {}).get("control_freq") if isinstance(env_args, dict) else None
    if freq is None:
        return DEFAULT_DT
    return 1.0 / _positive(freq, "env_args control_freq", where)


def _positive(value, what: str, where: str) -> float:
    try:
        x = float(np.asarray(value).reshape(()))
    except (TypeError, ValueError):
        raise DemoError(f"{where}: {what} must be a single number, got {value!r}") from None
    if not (np.isfinite(x) and x > 0):
        raise DemoError(f"{where}: {what} must be a positive number, got {x}")
    return x


def _read_npz(path: Path, index: int) -> Demo:
    if index != 0:
        raise DemoError(f"{path}: an npz file holds one demo; index {index} does not exist (available: 0)")
    try:
        archive = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as e:
        raise DemoError(f"{path}: not a readable npz archive ({e})") from None
    if not isinstance(archive, np.lib.npyio.NpzFile):
        raise DemoError(f"{path}: not an npz archive (a single .npy array)")
    where = str(path)
    with archive:
        fields = {}
        for field, names in _NPZ_KEYS.items():
            present = [k for k in names if k is not None and k in archive.files]
            if len(present) > 1:
                raise DemoError(f"{where}: both {present[0]!r} and {present[1]!r} given; use one")
            if present:
                try:
                    fields[field] = np.asarray(archive[present[0]], dtype=np.float64)
                except (TypeError, ValueError) as e:
                    raise DemoError(f"{where}: {present[0]} is not a numeric array ({e})") from None
        if "positions" not in fields:
            raise DemoError(f"{where}: missing array 'robot0_eef_pos' (or 'positions'); has {archive.files}")
        dt = _positive(archive["dt"], "dt", where) if "dt" in archive.files else DEFAULT_DT
    pos = fields["positions"]
    n = _check_rows(pos, None, "positions", where)
    return _build(where, n, pos, fields.get("orientations"), fields.get("qpos"),
                  fields.get("actions"), fields.get("gripper"), dt)


def _check_rows(a: np.ndarray, cols: int | None, key: str, where: str, n: int | None = None) -> int:
    ok_cols = a.ndim == 2 and (cols is None and a.shape[1] in (2, 3) or a.shape[1] == cols)
    if not ok_cols or (n is not None and a.shape[0] != n):
        want = f"({n if n is not None else 'N'}, {cols if cols is not None else '2 or 3'})"
        raise DemoError(f"{where}: {key} must have shape {want}, got {a.shape}")
    return a.shape[0]


def _build(where, n, pos, quat, qpos, actions, gripper, dt) -> Demo:
    if quat is not None:
        _check_rows(quat, 4, "robot0_eef_quat", where, n)
        norms = np.linalg.norm(quat, axis=1)
        near_unit = np.isfinite(norms) & (np.abs(norms - 1.0) <= 1e-3)
        quat = quat.copy()
        quat[near_unit] /= norms[near_unit, None]
    if gripper is not None:
        if gripper.shape != (n,):
            raise DemoError(f"{where}: gripper must have shape ({n},), got {gripper.shape}")
        _check_finite(gripper, "gripper", where)
    if actions is not None:
        if actions.ndim != 2 or actions.shape[0] != n or actions.shape[1] < 1:
            raise DemoError(f"{where}: actions must have shape ({n}, 7), got {actions.shape}")
        _check_finite(actions, "actions", where)
    if qpos is not None:
        _check_rows(qpos, 2, "robot0_gripper_qpos", where, n)
        _check_finite(qpos, "robot0_gripper_qpos", where)
    if gripper is not None:
        command = gripper
    elif actions is not None:
        command = actions[:, -1]
    elif qpos is not None:
        command = _command_from_qpos(qpos)
    else:
        command = np.full(n, OPEN)
    grip = np.where(command > 0, CLOSE, OPEN)
    return Demo(positions=pos, orientations=quat, gripper=grip, dt=float(dt), source=where)


def _command_from_qpos(qpos: np.ndarray) -> np.ndarray:
    width = np.abs(qpos[:, 0] - qpos[:, 1])
    lo, hi = float(width.min()), float(width.max())
    if hi - lo < MIN_WIDTH_RANGE:
        return np.full(len(width), OPEN)
    return np.where(width < (lo + hi) / 2, CLOSE, OPEN)


def _check_finite(a: np.ndarray, key: str, where: str) -> None:
    if not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(a.reshape(len(a), -1)))[0, 0]
        raise DemoError(f"{where}: {key} contain NaN or Inf (first bad frame {int(bad)})")

"""Read and write demonstrations: files, and lerobot dataset directories.

HDF5 (``.hdf5`` / ``.h5``): one group per demo, ``data/demo_<i>``, in the robomimic / robosuite
layout or LIBERO's (skills/demo_libero.py has both tables of keys)::

    data/demo_<i>/obs/robot0_eef_pos       (N, 3) metres, required  LIBERO: obs/ee_pos (or ee_states[:, :3])
    data/demo_<i>/obs/robot0_eef_quat      (N, 4) xyzw, optional    LIBERO: obs/ee_ori, axis-angle
    data/demo_<i>/obs/robot0_gripper_qpos  (N, 2) finger joints     LIBERO: obs/gripper_states
    data/demo_<i>/actions                  (N, 7) last column = gripper, -1 open / +1 close
    data/demo_<i>.attrs["dt"]              optional; else control_freq in data.attrs["env_args"]
    mask/<filter_key>                      optional robomimic filter lists: mask/train = [b"demo_1", ...]

A demo is picked by name ("demo_1") or by index: the index counts within the file's demos
sorted by number (robosuite files start at demo_1: index 0 is demo_1 there), or within the
filter key's list when one is given. Without a filter key, an index I that is not demo_I while
a demo_I exists is refused as ambiguous (say demo_I, or its index).

npz (``.npz``), one demo per file, loaded without pickle. Either the robomimic names
(``robot0_eef_pos``, ``robot0_eef_quat``, ``robot0_gripper_qpos``, ``actions``) or the short
names (``positions`` (N, 2|3), ``orientations`` (N, 4) xyzw, ``gripper`` (N,)), plus an
optional scalar ``dt``.

MCAP (``.mcap``): a recording of one robot's states (``cascade record --from-robot``), read by
skills/demo_mcap.py. A directory with ``meta/info.json``: a lerobot v2.x dataset, the index
being the episode index (skills/demo_lerobot.py, with its FieldMap of columns).

The gripper command comes from the action's sign, the finger opening or neither, and the two
must agree (``gripper_sign``: an action whose sign is inverted trains a skill that opens at
the grasp): skills/demo_gripper.py.
"""

import json
import math
import zipfile
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from skills.demo import MAX_FRAMES, Demo
from skills.demo_lerobot import FieldMap, is_lerobot_dataset, read_lerobot_episode
from skills.demo_libero import check_rows as _check_rows
from skills.demo_libero import MAX_VALUES, dataset, found_keys, outside, read_observations
from skills.demo_gripper import GRIPPER_SIGNS, build_demo
from skills.demo_mcap import read_mcap_demo
from skills.errors import DemoError
from skills.files import is_number

HDF5_SUFFIXES = (".hdf5", ".h5")
NPZ_SUFFIXES = (".npz",)
MCAP_SUFFIXES = (".mcap",)
DEFAULT_DT = 0.05
QPOS_OPEN, QPOS_CLOSED = (0.04, -0.04), (0.0, 0.0)

_NPZ_KEYS = {
    "positions": ("robot0_eef_pos", "positions"),
    "orientations": ("robot0_eef_quat", "orientations"),
    "qpos": ("robot0_gripper_qpos", None),
    "actions": ("actions", None),
    "gripper": (None, "gripper"),
}


@dataclass(frozen=True)
class DemoOrigin:
    """Where a demo came from: the file holding its bytes (the episode's parquet file for a
    lerobot dataset), its index and its name there."""

    file: Path
    index: int
    name: str


def example_demo_path() -> Path:
    """The shipped example: a synthetic 3-D pick-and-place demo at 20 Hz."""
    return Path(__file__).resolve().parent / "data" / "example_pick_place.hdf5"


def read_demo(path, index: int | str = 0, *, filter_key: str | None = None, gripper_sign: str = "check",
              fields: FieldMap | None = None) -> Demo:
    """Demo `index` (an index, or a name such as "demo_1") of an HDF5, npz or MCAP file or of a
    lerobot dataset directory (the episode index); any problem raises DemoError."""
    return read_demo_with_origin(path, index, filter_key=filter_key, gripper_sign=gripper_sign, fields=fields)[0]


def read_demo_with_origin(path, index: int | str = 0, *, filter_key: str | None = None,
                          gripper_sign: str = "check", fields: FieldMap | None = None) -> tuple[Demo, DemoOrigin]:
    """read_demo, and where exactly the demo came from."""
    path = Path(path)
    if gripper_sign not in GRIPPER_SIGNS:
        raise DemoError(f"gripper sign {gripper_sign!r}: choose one of {', '.join(GRIPPER_SIGNS)}")
    index = _selector(index)
    lerobot = is_lerobot_dataset(path)
    if fields is not None and not lerobot:
        raise DemoError(f"{path}: a field map applies to lerobot datasets (a directory with meta/info.json) only")
    if lerobot:
        if filter_key is not None:
            raise DemoError(f"{path}: filter keys are robomimic HDF5 masks; pick a lerobot episode by its index")
        if not isinstance(index, int):
            raise DemoError(f"{path}: a lerobot episode is picked by its episode index (an integer), not {index!r}")
        where, pos, quat, fingers, actions, dt, file = read_lerobot_episode(path, index, fields)
        n = _check_rows(pos, 3, "position", where)
        demo = build_demo(where, n, pos, quat, fingers, actions, None, dt, gripper_sign, "fingers", "action", None)
        return demo, DemoOrigin(Path(file), index, f"episode {index}")
    suffix = path.suffix.lower()
    supported = ", ".join(HDF5_SUFFIXES + NPZ_SUFFIXES + MCAP_SUFFIXES)
    if path.is_dir():
        raise DemoError(f"{path}: a directory but not a lerobot dataset (no meta/info.json); "
                        f"give a demo file ({supported}) or a lerobot v2.x dataset directory")
    if suffix not in HDF5_SUFFIXES + NPZ_SUFFIXES + MCAP_SUFFIXES:
        raise DemoError(f"{path}: unsupported file type {suffix or '(none)'!r}; supported: {supported}, "
                        "or a lerobot dataset directory")
    if not path.is_file():
        raise DemoError(f"{path}: file does not exist")
    if filter_key is not None and suffix not in HDF5_SUFFIXES:
        raise DemoError(f"{path}: filter keys (mask/<key>) exist in robomimic HDF5 files only")
    if suffix in HDF5_SUFFIXES:
        return _read_hdf5(path, index, filter_key, gripper_sign)
    if not isinstance(index, int):
        raise DemoError(f"{path}: this file holds one demo, index 0; it has no demo named {index!r}")
    if suffix in MCAP_SUFFIXES:
        if gripper_sign != "check":
            raise DemoError(f"{path}: an MCAP recording has no gripper actions to invert or trust; "
                            "leave the gripper sign at 'check'")
        return read_mcap_demo(path, index), DemoOrigin(path, index, "recording")
    return _read_npz(path, index, gripper_sign), DemoOrigin(path, index, "npz")


def _selector(index) -> int | str:
    if isinstance(index, str) and is_number(index.strip()):
        return int(index)
    if isinstance(index, (int, np.integer)) and not isinstance(index, bool):
        if index < 0:
            raise DemoError(f"demo index must be >= 0, got {index}")
        return int(index)
    if isinstance(index, str) and index.strip():
        return index.strip()
    raise DemoError(f"a demo is picked by an index (0, 1, ...) or a name (demo_1), got {index!r}")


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
                "env_kwargs": {"control_freq": round(1.0 / demos[0].dt)}}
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
            if demo.fingers is not None:    # the measured opening, as robosuite's (q, -q)
                qpos = np.stack([demo.fingers / 2, -demo.fingers / 2], axis=1)
            else:                           # made up: a hand closed to 0 mm, which judges no grasp
                qpos = np.where((demo.gripper > 0)[:, None], QPOS_CLOSED, QPOS_OPEN)
            obs.create_dataset("robot0_gripper_qpos", data=qpos)
            actions = np.zeros((demo.frames, 7))
            actions[:-1, :3] = np.diff(demo.positions, axis=0)
            actions[:, 6] = demo.gripper
            g.create_dataset("actions", data=actions)
    return path


def _read_hdf5(path: Path, selector: int | str, filter_key: str | None, sign: str) -> tuple[Demo, DemoOrigin]:
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise DemoError(f"{path}: not an HDF5 file ({e})") from None
    try:
        with f:
            data = f.get("data")
            if not isinstance(data, h5py.Group):
                raise DemoError(f"{path}: missing 'data' group (expected the robomimic/LIBERO layout "
                                f"data/demo_<i>); found {found_keys(f)}")
            name, index, note = _select(f, data, selector, filter_key, path)
            group = data[name]
            where = f"{path} [data/{name}{note}]"
            obs = read_observations(group, where)
            actions = dataset(group, "actions", where)
            dt = _hdf5_dt(group, data, where)
    except (OSError, RuntimeError, KeyError) as e:     # HDF5's own errors on a damaged file's structure
        raise DemoError(f"{path}: the HDF5 file is damaged ({e})") from None
    n = obs.positions.shape[0]
    demo = build_demo(where, n, obs.positions, obs.orientations, obs.fingers, actions, None, dt, sign,
                  obs.fingers_key, "actions")
    return demo, DemoOrigin(path, index, name)


def _select(f: h5py.File, data: h5py.Group, selector: int | str, filter_key: str | None,
            path: Path) -> tuple[str, int, str]:
    """(group name, index, a note for messages) of the demo that `selector` picks."""
    if filter_key is None:
        names, scope = _demo_names((k for k in data.keys() if _is_group(data, k)), path), "data"
    else:
        masks = f.get("mask")
        mask = masks.get(filter_key) if isinstance(masks, h5py.Group) else None
        if not isinstance(mask, h5py.Dataset):
            have = sorted(masks.keys()) if isinstance(masks, h5py.Group) else []
            raise DemoError(f"{path}: no filter key {filter_key!r} (mask/{filter_key}); "
                            f"filter keys in the file: {', '.join(have) or 'none'}")
        listed = [x.decode(errors="replace") if isinstance(x, bytes) else str(x)
                  for x in np.asarray(mask[()]).reshape(-1)]
        absent = [x for x in listed if not _is_group(data, x)]
        if absent:
            raise DemoError(f"{path}: mask/{filter_key} lists {absent[0]}, which is not a group in data/")
        unnamed = [x for x in listed if x not in _demo_names(listed, path)]
        if unnamed:
            raise DemoError(f"{path}: mask/{filter_key} lists {unnamed[0]!r}, which is no demo_<i> of data/")
        names, scope = _demo_names(listed, path), f"mask/{filter_key}"
    if not names:
        raise DemoError(f"{path}: no demos in {scope} (expected groups data/demo_<i>); found {found_keys(data)}")
    if isinstance(selector, str):
        if selector not in names:
            raise DemoError(f"{path}: no demo named {selector!r} in {scope}; it has {_names(names)}")
        index = names.index(selector)
    elif filter_key is None and f"demo_{selector}" in names and names[selector:selector + 1] != [f"demo_{selector}"]:
        named = f"demo_{selector}"
        shown = f"index {selector} is {names[selector]}" if selector < len(names) else f"there is no index {selector}"
        raise DemoError(f"{path}: --demo {selector} is ambiguous: {shown} (the file's demos start at {names[0]}), "
                        f"but data/{named} exists; pick it by name (--demo {named}) or by its index, "
                        f"{names.index(named)}")
    elif selector >= len(names):
        raise DemoError(f"{path}: no demo with index {selector} in {scope}: it has {len(names)} "
                        f"({_names(names)}), indices 0..{len(names) - 1}; or pick one by name (--demo {names[0]})")
    else:
        index = selector
    note = f", {scope} #{index}" if filter_key is not None else ""
    return names[index], index, note


def _is_group(data: h5py.Group, key: str) -> bool:
    """A group in the file itself (an external link's target is not read: a FIFO would block)."""
    return not outside(data, key) and isinstance(data.get(key), h5py.Group)


def _demo_names(keys, path) -> list[str]:
    """The demo_<i> names among `keys`, sorted by number (as robomimic sorts them); a DemoError
    when two names are one number (demo_01 and demo_1: which is index 1?)."""
    found = {k for k in keys if k.startswith("demo_") and k[len("demo_"):].isascii() and k[len("demo_"):].isdigit()
             and len(k) <= len("demo_") + 18}         # int() of 4,300 digits and more raises
    numbers: dict[int, str] = {}
    for name in sorted(found):
        other = numbers.setdefault(int(name[len("demo_"):]), name)
        if other != name:
            raise DemoError(f"{path}: {other} and {name} are both demo number {int(name[len('demo_'):])}; "
                            "rename one (or pick it with a filter key)")
    return [numbers[n] for n in sorted(numbers)]


def _names(names: list[str]) -> str:
    return ", ".join(names) if len(names) <= 6 else f"{', '.join(names[:4])}, ..., {names[-1]}"


def _hdf5_dt(group: h5py.Group, data: h5py.Group, where: str) -> float:
    if "dt" in group.attrs:
        return _positive(group.attrs["dt"], "dt attribute", where)
    if "env_args" not in data.attrs:
        return DEFAULT_DT
    raw = data.attrs["env_args"]
    try:
        env_args = json.loads(raw.decode() if isinstance(raw, bytes) else str(raw))
    except (ValueError, RecursionError) as e:     # JSONDecodeError, UnicodeDecodeError, nested too deep
        raise DemoError(f"{where}: data.attrs['env_args'] is not valid JSON ({e})") from None
    kwargs = env_args.get("env_kwargs") if isinstance(env_args, dict) else None
    freq = kwargs.get("control_freq") if isinstance(kwargs, dict) else None
    if freq is None:
        return DEFAULT_DT
    return 1.0 / _positive(freq, "env_args control_freq", where)


def _positive(value, what: str, where: str) -> float:
    if isinstance(value, (bool, np.bool_)) or (isinstance(value, np.ndarray) and value.dtype == bool):
        raise DemoError(f"{where}: {what} must be a number, got {value!r}")
    try:
        x = float(np.asarray(value).reshape(()))
    except (TypeError, ValueError, OverflowError):
        raise DemoError(f"{where}: {what} must be a single number, got {value!r}") from None
    if not (np.isfinite(x) and x > 0):
        raise DemoError(f"{where}: {what} must be a positive number, got {x}")
    return x


def _read_npz(path: Path, index: int, sign: str) -> Demo:
    if index != 0:
        raise DemoError(f"{path}: an npz file holds one demo; index {index} does not exist (available: 0)")
    try:
        archive = np.load(path, allow_pickle=False)
    except ZIP_DAMAGE as e:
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
                fields[field] = _npz_array(archive, present[0], where)
        if "positions" not in fields:
            raise DemoError(f"{where}: missing array 'robot0_eef_pos' (or 'positions'); has {archive.files}")
        dt = _positive(_npz_array(archive, "dt", where), "dt", where) if "dt" in archive.files else DEFAULT_DT
    pos = fields["positions"]
    n = _check_rows(pos, None, "positions", where)
    return build_demo(where, n, pos, fields.get("orientations"), fields.get("qpos"), fields.get("actions"),
                  fields.get("gripper"), dt, sign, "robot0_gripper_qpos", "actions")


def _npz_header(archive, key: str) -> tuple[tuple, np.dtype]:
    """The shape and dtype an npz member's header declares, read before its data."""
    with archive.zip.open(f"{key}.npy") as f:
        version = np.lib.format.read_magic(f)
        read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        shape, _, dtype = read(f)
    return shape, dtype


# What zipfile raises on a damaged archive: a bad header or CRC, a member cut short, and the
# flags a flipped bit can set (an unknown compression method, encryption).
ZIP_DAMAGE = (OSError, ValueError, EOFError, zipfile.BadZipFile, NotImplementedError, RuntimeError)


def _npz_array(archive, key: str, where: str) -> np.ndarray:
    try:
        shape, dtype = _npz_header(archive, key)
    except ZIP_DAMAGE as e:
        raise DemoError(f"{where}: {key} cannot be read from the archive ({e})") from None
    if dtype.kind not in "iuf":          # bools, complex numbers, strings would be coerced silently
        raise DemoError(f"{where}: {key} holds {dtype} values, not integer or floating-point numbers")
    if math.prod(shape) > MAX_VALUES:    # what the header declares: a 2 MB file may declare terabytes
        raise DemoError(f"{where}: {key} has shape {shape}: more than a demonstration of {MAX_FRAMES:,} frames holds")
    try:
        return np.asarray(archive[key], dtype=np.float64)
    except (TypeError, ValueError) as e:      # ValueError too: an object array, which needs pickle
        raise DemoError(f"{where}: {key} is not a numeric array ({e})") from None
    except ZIP_DAMAGE as e:
        raise DemoError(f"{where}: {key} cannot be read from the archive ({e})") from None

"""Episodes of a lerobot dataset (the v2.x and v3.0 layouts), read with pyarrow.

    DIR/meta/info.json           codebase_version "v2.0" / "v2.1", fps, chunks_size, data_path
                                 (default data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet)
    DIR/meta/episodes.jsonl      one {"episode_index": i, "length": n, ...} per line (optional)
    DIR/data/chunk-000/episode_000000.parquet   one episode: a row per frame

v3.0 packs many episodes into each data file and says where each is in meta/episodes:

    DIR/meta/info.json           codebase_version "v3.0", fps, data_path
                                 (default data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet)
    DIR/meta/episodes/chunk-000/file-000.parquet   a row per episode: episode_index,
                                 data/chunk_index, data/file_index (its data file), ...
    DIR/data/chunk-000/file-000.parquet            the rows of several episodes (episode_index)

Which columns hold what is a FieldMap: each field names a column, optionally with a slice of
its per-frame vector (``observation.state[3:7]``), or ``none``. The defaults are the layout of
robomimic data on the Hub, ``observation.state`` = eef_pos (3) + eef_quat (4, xyzw) +
gripper_qpos (2) and ``action`` (7, the last column the gripper, -1 open / +1 close)::

    position: observation.state[0:3]
    orientation: observation.state[3:7]      # or none
    orientation_format: quat_xyzw            # quat_wxyz, or axis_angle (a rotation vector, 3 values)
    fingers: observation.state[7:9]          # finger joints (2) or the opening (1); or none
    action: action                           # the gripper command is its last column; or none

(LIBERO on the Hub, ``observation.state`` = eef_pos + axis-angle + gripper_qpos:
``orientation: observation.state[3:6]``, ``orientation_format: axis_angle``,
``fingers: observation.state[6:8]``.) The time step is 1 / fps. Frames are ordered by
``frame_index`` when the file has it.
"""

import json
import math
import re
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from skills.config import read_yaml
from skills.demo import continuous
from skills.demo_libero import quaternions_from_axis_angle
from skills.errors import DemoError
from skills.files import is_number

DEFAULT_DATA_PATH = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
DEFAULT_V3_DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
V3_LOCATOR = ("episode_index", "data/chunk_index", "data/file_index")    # meta/episodes: where each episode is
ORIENTATION_FORMATS = {"quat_xyzw": 4, "quat_wxyz": 4, "axis_angle": 3}
_SPEC = re.compile(r"^(?P<column>[^\[\]]+?)(?:\[(?P<start>\d*):(?P<stop>\d*)\]|\[(?P<one>\d+)\])?\Z")


@dataclass(frozen=True)
class FieldMap:
    """Which parquet column (and slice of it) is which part of the demonstration."""

    position: str = "observation.state[0:3]"
    orientation: str | None = "observation.state[3:7]"
    orientation_format: str = "quat_xyzw"
    fingers: str | None = "observation.state[7:9]"
    action: str | None = "action"

    def __post_init__(self):
        if self.position is None:
            raise DemoError("field map: position: a column is required (e.g. observation.state[0:3])")
        for name in ("position", "orientation", "fingers", "action"):
            spec = getattr(self, name)
            if spec is not None and (not isinstance(spec, str) or not _SPEC.match(spec.strip())):
                raise DemoError(f"field map: {name}: {spec!r} is not COLUMN or COLUMN[start:stop] "
                                "(e.g. observation.state[3:7]), or none")
        if self.orientation_format not in ORIENTATION_FORMATS:
            raise DemoError(f"field map: orientation_format: {self.orientation_format!r} is not one of "
                            f"{', '.join(ORIENTATION_FORMATS)}")

    def to_dict(self) -> dict:
        return asdict(self)


def field_map(values: dict | None = None, base: FieldMap | None = None, where: str = "field map") -> FieldMap:
    """`base` (the defaults) with `values` applied; "none" / null drops an optional field."""
    values = values or {}
    if not isinstance(values, dict):
        raise DemoError(f"{where}: expected a mapping of field: column, got {type(values).__name__}")
    known = [f.name for f in fields(FieldMap)]
    unknown = [k for k in values if k not in known]
    if unknown:
        raise DemoError(f"{where}: unknown field {unknown[0]!r}; known fields: {', '.join(known)}")
    cleaned = {k: None if v is None or str(v).strip().lower() in ("none", "null", "") else str(v).strip()
               for k, v in values.items()}
    try:
        return replace(base or FieldMap(), **cleaned)
    except DemoError as e:
        raise DemoError(f"{where}: {str(e).removeprefix('field map: ')}") from None


def load_field_map(path, overrides: dict | None = None) -> FieldMap:
    """A FieldMap from a YAML file (a mapping at top level), then `overrides` (flags) on top."""
    base = FieldMap()
    if path is not None:
        values = read_yaml(path, DemoError, "field map file")
        base = field_map(values, where=str(path))
    return field_map(overrides, base, where="command line") if overrides else base


def is_lerobot_dataset(path) -> bool:
    return Path(path).is_dir() and (Path(path) / "meta" / "info.json").is_file()


def episode_file(root, episode: int) -> tuple[Path, int | None]:
    """The parquet file of `episode` and its length as meta/ gives it (None where it does not);
    a DemoError listing the episodes there are when it has none."""
    root = Path(root)
    info = _info(root)
    located = _v3_locators(root) if _is_v3(info) else None      # read once: Hub tables list thousands
    lengths = {e: where[2] for e, where in located.items()} if located is not None else _episodes(root)
    if episode not in lengths:
        raise DemoError(f"{root}: no episode {episode}; the dataset has {_summary(sorted(lengths))}")
    if located is not None:
        chunk, file, _ = located[episode]
        template, names, wanted = info.get("data_path", DEFAULT_V3_DATA_PATH), \
            {"chunk_index": chunk, "file_index": file}, "{chunk_index}/{file_index}"
    else:
        size = info.get("chunks_size", 1000)
        if isinstance(size, bool) or not isinstance(size, int) or size < 1:
            raise DemoError(f"{root / 'meta' / 'info.json'}: chunks_size must be a positive integer, got {size!r}")
        template, names, wanted = info.get("data_path", DEFAULT_DATA_PATH), \
            {"episode_chunk": episode // size, "episode_index": episode}, "{episode_chunk}/{episode_index}"
    try:
        path = root / template.format(**names)
        inside = path.resolve().is_relative_to(root.resolve())
        exists = path.is_file()
    except (KeyError, IndexError, ValueError, AttributeError, MemoryError, OSError) as e:   # a width of 10**9, a name too long
        raise DemoError(f"{root / 'meta' / 'info.json'}: data_path {str(template)[:200]!r} is not a {wanted} "
                        f"template of a file name ({str(e)[:200]})") from None
    if not inside:
        raise DemoError(f"{root / 'meta' / 'info.json'}: data_path {template!r} leads out of the dataset ({path})")
    if not exists:
        raise DemoError(f"{root}: episode {episode} is listed but its file {path.relative_to(root)} does not exist")
    return path, lengths[episode]


def read_lerobot_episode(root, episode: int, mapping: FieldMap | None = None):
    """(where, positions, orientations, fingers, actions, dt, file) of one episode, each array
    checked for its width (the frame count and the values are checked by the caller)."""
    root = Path(root)
    mapping = mapping or FieldMap()
    info = _info(root)
    path, expected = episode_file(root, episode)
    where = f"{root} [episode {episode}: {path.relative_to(root)}]"
    try:
        table = pq.read_table(path)
    except (pa.ArrowException, OSError) as e:
        raise DemoError(f"{where}: not a readable parquet file ({e})") from None
    if _is_v3(info):           # the file holds several episodes: this one's rows
        if "episode_index" not in table.column_names:
            raise DemoError(f"{where}: a v3.0 data file without an episode_index column")
        mine = np.asarray(table.column("episode_index").to_numpy(zero_copy_only=False)) == episode
        table = table.filter(pa.array(mine))
    fps = info.get("fps")
    try:
        finite = not isinstance(fps, bool) and isinstance(fps, (int, float)) and math.isfinite(float(fps))
    except OverflowError:        # an integer of 400 digits
        finite = False
    if not finite or fps <= 0:
        raise DemoError(f"{root / 'meta' / 'info.json'}: fps must be a positive number, got {str(fps)[:40]}")
    try:
        table = _ordered(table, episode, 1.0 / float(fps), where)
    except (pa.ArrowException, TypeError, ValueError, OverflowError) as e:    # a frame_index of strings, nulls, lists
        raise DemoError(f"{where}: its frame_index or timestamp column is not numbers ({str(e)[:200]})") from None
    if expected is not None and expected != table.num_rows:      # rows missing, or in another file
        raise DemoError(f"{where}: the episode has {table.num_rows} rows in its file, and meta/ says its length "
                        f"is {expected}")
    pos = _field(table, mapping.position, "position", where, want=3)
    quat = None
    if mapping.orientation is not None:
        width = ORIENTATION_FORMATS[mapping.orientation_format]
        raw = _field(table, mapping.orientation, f"orientation ({mapping.orientation_format})", where, want=width)
        if not np.all(np.isfinite(raw)):
            raise DemoError(f"{where}: orientation {mapping.orientation} contains NaN or Inf")
        if mapping.orientation_format == "axis_angle":
            quat = quaternions_from_axis_angle(raw)
        else:
            quat = raw if mapping.orientation_format == "quat_xyzw" else raw[:, [1, 2, 3, 0]]
            quat = continuous(quat)          # made unit by Demo (within 1e-3 of it, else refused)
    fingers = None if mapping.fingers is None else _field(table, mapping.fingers, "fingers", where, want=(1, 2))
    actions = None if mapping.action is None else _field(table, mapping.action, "action", where)
    return where, pos, quat, fingers, actions, 1.0 / float(fps), str(path)


def _info(root: Path) -> dict:
    path = root / "meta" / "info.json"
    try:
        info = json.loads(path.read_text())
    except FileNotFoundError:
        raise DemoError(f"{root}: not a lerobot dataset (no meta/info.json)") from None
    except (ValueError, RecursionError) as e:     # JSONDecodeError, UnicodeDecodeError, nested too deep
        raise DemoError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(info, dict):
        raise DemoError(f"{path}: expected a JSON object, got {type(info).__name__}")
    version = str(info.get("codebase_version", ""))
    if not version.startswith(("v2", "v3")):
        raise DemoError(f"{path}: codebase_version {version or '(none)'!r}: the lerobot v2.x and v3.0 layouts "
                        "are read")
    return info


def _is_v3(info: dict) -> bool:
    return str(info.get("codebase_version", "")).startswith("v3")


def _v3_locators(root: Path) -> dict[int, tuple[int, int, int | None]]:
    """Episode -> (chunk, file) of its data file and its length (None without that column),
    from every meta/episodes parquet file."""
    files = sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    if not files:
        raise DemoError(f"{root}: a v3.0 dataset without meta/episodes/chunk-*/file-*.parquet")
    found = {}
    for path in files:
        try:
            has_length = "length" in pq.read_schema(path).names
            table = pq.read_table(path, columns=[*V3_LOCATOR, *(["length"] if has_length else [])])
        except (pa.ArrowException, OSError, KeyError) as e:
            raise DemoError(f"{path}: not the episode table of a v3.0 dataset ({', '.join(V3_LOCATOR)}: {e})") \
                from None
        columns = [np.asarray(table.column(c).to_numpy(zero_copy_only=False)) for c in table.column_names]
        for row, located in enumerate(zip(*columns)):
            try:
                episode, chunk, file, *length = (_whole_number(v) for v in located)
            except (TypeError, ValueError, OverflowError):
                raise DemoError(f"{path}: row {row}: {', '.join(table.column_names)} must be whole numbers, got "
                                f"{[str(v)[:20] for v in located]}") from None
            found[episode] = (chunk, file, length[0] if length else None)
    return found


def _whole_number(value) -> int:
    """An index read from a table: 1.7, NaN, a string or a list is none (truncating would pick another)."""
    if isinstance(value, (bool, np.bool_)) or float(value) != int(value):
        raise ValueError(value)
    return int(value)


def _episodes(root: Path) -> dict[int, int | None]:
    """Episode -> its length, of a v2.x dataset: from meta/episodes.jsonl (None where a line has no
    whole-number length), else from the data files' names (lengths unknown)."""
    listed = root / "meta" / "episodes.jsonl"
    if listed.is_file():
        found = {}
        for k, line in enumerate(listed.read_text().splitlines()):
            if not line.strip():
                continue
            try:
                entry = json.loads(line)
                episode = _whole_number(entry["episode_index"])
            except (KeyError, TypeError, ValueError, OverflowError, RecursionError):
                raise DemoError(f"{listed}: line {k + 1} is not a JSON object with an episode_index") from None
            try:
                found[episode] = _whole_number(entry["length"])
            except (KeyError, TypeError, ValueError, OverflowError):
                found[episode] = None
        return found
    names = (p.stem for p in root.glob("data/*/episode_*.parquet"))
    return {int(s[len("episode_"):]): None for s in names if is_number(s[len("episode_"):])}


def _summary(episodes: list[int]) -> str:
    if not episodes:
        return "no episodes"
    if episodes == list(range(episodes[0], episodes[-1] + 1)):
        return f"episodes {episodes[0]}..{episodes[-1]}"
    shown = ", ".join(map(str, episodes[:8])) + (", ..." if len(episodes) > 8 else "")
    return f"episodes {shown}"


TIMESTAMP_SLACK = 0.1      # of a period: timestamps further from frame_index / fps are another rate, or gaps


def _ordered(table: pa.Table, episode: int, dt: float, where: str) -> pa.Table:
    """The episode's frames in order, each once: frames missing, repeated, or timed at another
    rate than fps would train a demo whose time and path are not the recording's."""
    names = table.column_names
    if table.num_rows == 0:
        raise DemoError(f"{where}: the episode has 0 frames")
    if "episode_index" in names:
        found = np.unique(np.asarray(table.column("episode_index").to_numpy(zero_copy_only=False)))
        if found.tolist() != [episode]:
            raise DemoError(f"{where}: the file's episode_index column holds {found.tolist()[:5]}, not {episode}")
    # Frames in the order frame_index counts them; without it, the dataset-wide row `index`
    # (contiguous within an episode); without either, the timestamps below must be in order.
    by = next((c for c in ("frame_index", "index") if c in names), None)
    if by is not None:
        index = np.asarray(table.column(by).to_numpy(zero_copy_only=False))
        if index.dtype.kind not in "iu":
            raise DemoError(f"{where}: {by} must hold integers, it holds {index.dtype}")
        order = np.argsort(index, kind="stable")
        table, index = table.take(pa.array(order)), index[order]
        if not np.array_equal(index, np.arange(index[0], index[0] + len(index))):
            step = np.diff(index)
            bad = int(np.flatnonzero(step != 1)[0])
            raise DemoError(f"{where}: {by} must count up by one; after frame {index[bad]} comes "
                            f"{index[bad + 1]} ({len(index)} rows: frames missing or repeated, or several "
                            "episodes in one file without an episode_index column)")
        if by == "frame_index" and index[0] != 0:         # lerobot counts each episode's frames from 0
            raise DemoError(f"{where}: frame_index starts at {index[0]}, not 0: the episode's first frames are missing")
    if "timestamp" in names:
        t = np.asarray(table.column("timestamp").to_numpy(zero_copy_only=False), dtype=float)
        off = np.abs(np.diff(t) - dt) > TIMESTAMP_SLACK * dt
        if not np.all(np.isfinite(t)) or off.any():
            bad = int(np.flatnonzero(off)[0]) if off.any() else int(np.flatnonzero(~np.isfinite(t))[0])
            raise DemoError(f"{where}: timestamps are not 1 / fps = {dt:g} s apart (frame {bad}: "
                            f"{t[bad]:g} s, then {t[min(bad + 1, len(t) - 1)]:g} s): meta/info.json's fps "
                            "is not the recording's rate, or frames are missing")
    return table


def _field(table: pa.Table, spec: str, what: str, where: str, want=None) -> np.ndarray:
    m = _SPEC.match(spec.strip())
    column = m["column"].strip()
    if column not in table.column_names:
        raise DemoError(f"{where}: {what}: no column {column!r}; columns found: {', '.join(table.column_names)}")
    values = _matrix(table.column(column), column, where)
    k = values.shape[1]
    try:
        if m["one"] is not None:
            sel = slice(int(m["one"]), int(m["one"]) + 1)
        elif m["start"] is not None:
            sel = slice(int(m["start"] or 0), int(m["stop"]) if m["stop"] else k)
        else:
            sel = slice(0, k)
    except ValueError:              # an index of thousands of digits
        raise DemoError(f"{where}: {what}: {spec[:60]} is out of range; {column} has {k} values per frame") from None
    if sel.stop > k or sel.start >= sel.stop:
        raise DemoError(f"{where}: {what}: {spec} is out of range; {column} has {k} values per frame")
    out = values[:, sel]
    allowed = (want,) if isinstance(want, int) else want
    if allowed is not None and out.shape[1] not in allowed:
        raise DemoError(f"{where}: {what}: {spec} gives {out.shape[1]} values per frame, expected "
                        f"{' or '.join(map(str, allowed))}; set it in the field map")
    return out


def _matrix(col: pa.ChunkedArray, name: str, where: str) -> np.ndarray:
    n = len(col)
    arr = pa.concat_arrays(col.chunks) if col.num_chunks != 1 else col.chunk(0)
    try:
        if pa.types.is_list(arr.type) or pa.types.is_large_list(arr.type) or pa.types.is_fixed_size_list(arr.type):
            lengths = np.asarray(arr.value_lengths().to_numpy(zero_copy_only=False)) if n else np.zeros(0)
            if n and (np.any(lengths != lengths[0]) or arr.null_count):
                raise DemoError(f"{where}: column {name} has frames of different lengths or empty frames")
            flat = np.asarray(arr.flatten().to_numpy(zero_copy_only=False), dtype=np.float64)
            return flat.reshape(n, -1 if n else 0)
        return np.asarray(arr.to_numpy(zero_copy_only=False), dtype=np.float64).reshape(n, 1)
    except (pa.ArrowException, TypeError, ValueError) as e:
        raise DemoError(f"{where}: column {name} is not numeric ({e})") from None

"""Demonstrations from lerobot v2.x datasets (meta/info.json + one parquet file per episode),
with the field map that says which columns are what; trained through `cascade train`."""

import hashlib
import json
import re

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from scipy.spatial.transform import Rotation

from skills.demo_io import read_demo, read_demo_with_origin
from skills.demo_lerobot import FieldMap, field_map, load_field_map
from skills.errors import DemoError
from tests.unit.test_demo_datasets import GRIP, POS, N, fingers, rotvecs_down
from tools.cli import main

FPS = 20


def _vectors(a: np.ndarray, fixed: bool) -> pa.Array:
    flat = pa.array(a.astype(np.float32).ravel())
    if fixed:
        return pa.FixedSizeListArray.from_arrays(flat, a.shape[1])
    return pa.ListArray.from_arrays(pa.array(np.arange(0, a.size + 1, a.shape[1], dtype=np.int32)), flat)


def lerobot_dataset(root, episodes=2, state="robomimic", action_sign=1.0, shuffle=True, version="v2.1"):
    """A lerobot v2.1 dataset as `LeRobotDataset` writes it: `state` "robomimic" is eef_pos +
    eef_quat (xyzw) + gripper_qpos (9); "libero" is eef_pos + axis-angle + gripper_qpos (8)."""
    rotvec = rotvecs_down()
    if state == "robomimic":
        obs = np.c_[POS, Rotation.from_rotvec(rotvec).as_quat(), fingers(GRIP)]
    else:
        obs = np.c_[POS, rotvec, fingers(GRIP)]
    act = np.zeros((N, 7))
    act[:, 6] = action_sign * GRIP
    (root / "meta").mkdir(parents=True)
    features = {"observation.state": {"dtype": "float32", "shape": [obs.shape[1]], "names": None},
                "action": {"dtype": "float32", "shape": [7], "names": None},
                **{k: {"dtype": "int64", "shape": [1], "names": None}
                   for k in ("frame_index", "episode_index", "index", "task_index")},
                "timestamp": {"dtype": "float32", "shape": [1], "names": None}}
    info = {"codebase_version": version, "robot_type": "panda", "total_episodes": episodes,
            "total_frames": episodes * N, "total_tasks": 1, "total_videos": 0, "total_chunks": 1,
            "chunks_size": 1000, "fps": FPS, "splits": {"train": f"0:{episodes}"},
            "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
            "video_path": None, "features": features}
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=2))
    (root / "meta" / "episodes.jsonl").write_text("".join(
        json.dumps({"episode_index": e, "tasks": ["lift the can"], "length": N}) + "\n" for e in range(episodes)))
    (root / "meta" / "tasks.jsonl").write_text(json.dumps({"task_index": 0, "task": "lift the can"}) + "\n")
    (root / "data" / "chunk-000").mkdir(parents=True)
    for e in range(episodes):
        order = np.random.default_rng(e).permutation(N) if shuffle and e == 1 else np.arange(N)
        shifted = obs.copy()
        shifted[:, :3] += 0.01 * e
        table = pa.table({
            "observation.state": _vectors(shifted[order], fixed=True),
            "action": _vectors(act[order], fixed=False),
            "timestamp": pa.array((order / FPS).astype(np.float32)),
            "frame_index": pa.array(order.astype(np.int64)),
            "episode_index": pa.array(np.full(N, e, dtype=np.int64)),
            "index": pa.array((e * N + order).astype(np.int64)),
            "task_index": pa.array(np.zeros(N, dtype=np.int64)),
        })
        pq.write_table(table, root / "data" / "chunk-000" / f"episode_{e:06d}.parquet")
    return root


def test_robomimic_on_the_hub_layout_with_the_default_field_map(tmp_path):
    root = lerobot_dataset(tmp_path / "lift")
    demo, origin = read_demo_with_origin(root, 1)           # its rows are stored out of order
    np.testing.assert_allclose(demo.positions, POS + 0.01, atol=1e-6)
    np.testing.assert_array_equal(demo.gripper, GRIP)
    assert demo.dt == pytest.approx(1 / FPS)
    same = Rotation.from_quat(demo.orientations).inv() * Rotation.from_rotvec(rotvecs_down())
    assert np.max(same.magnitude()) < 1e-5
    assert origin.file == root / "data" / "chunk-000" / "episode_000001.parquet" and origin.index == 1
    assert "episode 1" in demo.source


def test_libero_on_the_hub_layout_with_an_axis_angle_field_map(tmp_path):
    root = lerobot_dataset(tmp_path / "libero", state="libero")
    with pytest.raises(DemoError, match=r"fingers: observation.state\[7:9\] is out of range; "
                                        r"observation.state has 8 values per frame"):
        read_demo(root)
    (tmp_path / "fields.yaml").write_text("orientation: observation.state[3:6]\norientation_format: axis_angle\n"
                                          "fingers: observation.state[6:8]\n")
    demo = read_demo(root, fields=load_field_map(tmp_path / "fields.yaml"))
    same = Rotation.from_quat(demo.orientations).inv() * Rotation.from_rotvec(rotvecs_down())
    assert np.max(same.magnitude()) < 1e-5
    assert np.all(np.sum(demo.orientations[1:] * demo.orientations[:-1], axis=1) > 0)
    np.testing.assert_array_equal(demo.gripper, GRIP)


def test_field_map_validation():
    assert field_map({"orientation": "none", "fingers": None}) == FieldMap(orientation=None, fingers=None)
    with pytest.raises(DemoError, match=r"unknown field 'gripper'; known fields: position, orientation"):
        field_map({"gripper": "action[6]"})
    with pytest.raises(DemoError, match=r"orientation_format: 'euler' is not one of quat_xyzw, quat_wxyz, axis_angle"):
        field_map({"orientation_format": "euler"})
    with pytest.raises(DemoError, match=r"position: 'observation.state\[0:3' is not COLUMN"):
        field_map({"position": "observation.state[0:3"})


def test_errors_name_the_columns_and_episodes_there_are(tmp_path):
    root = lerobot_dataset(tmp_path / "lift")
    with pytest.raises(DemoError, match=r"position: no column 'observation.eef_pos'; columns found: "
                                        r"observation.state, action, timestamp"):
        read_demo(root, fields=field_map({"position": "observation.eef_pos"}))
    with pytest.raises(DemoError, match=r"lift: no episode 5; the dataset has episodes 0..1"):
        read_demo(root, 5)
    with pytest.raises(DemoError, match=r"picked by its episode index"):
        read_demo(root, "demo_0")
    v1 = lerobot_dataset(tmp_path / "v1", version="v1.6")
    with pytest.raises(DemoError, match=r"codebase_version 'v1.6': the lerobot v2.x and v3.0 layouts are read"):
        read_demo(v1)
    v3 = lerobot_dataset(tmp_path / "v3", version="v3.0")          # v3.0 without its episode table
    with pytest.raises(DemoError, match=r"a v3.0 dataset without meta/episodes"):
        read_demo(v3)
    (tmp_path / "plain").mkdir()
    with pytest.raises(DemoError, match=r"plain: a directory but not a lerobot dataset \(no meta/info.json\)"):
        read_demo(tmp_path / "plain")


@pytest.mark.parametrize("change, says", [
    ({"chunks_size": 0}, "chunks_size must be a positive integer"),
    ({"chunks_size": "abc"}, "chunks_size must be a positive integer"),
    ({"data_path": 5}, "is not a {episode_chunk}/{episode_index} template"),
    ({"data_path": "/etc/passwd"}, "leads out of the dataset"),
    ({"data_path": "../../{episode_index}.parquet"}, "leads out of the dataset"),
    ("deep", "not valid JSON"),
    ("huge episode", "line 1 is not a JSON object with an episode_index"),
])
def test_an_info_or_episode_list_out_of_shape_is_a_demo_error(tmp_path, change, says):
    root = lerobot_dataset(tmp_path / "lift")
    info = root / "meta" / "info.json"
    if change == "deep":
        info.write_text("[" * 100_000 + "]" * 100_000)
    elif change == "huge episode":
        (root / "meta" / "episodes.jsonl").write_text('{"episode_index": 1e999}\n')
    else:
        info.write_text(json.dumps({**json.loads(info.read_text()), **change}))
    with pytest.raises(DemoError, match=re.escape(says)):
        read_demo(root)


def test_inverted_action_is_refused_in_a_lerobot_episode(tmp_path):
    root = lerobot_dataset(tmp_path / "inv", action_sign=-1.0)
    with pytest.raises(DemoError, match=r"gripper command in action\[:, -1\].*disagrees with the finger opening "
                                        r"fingers"):
        read_demo(root)
    np.testing.assert_array_equal(read_demo(root, gripper_sign="invert").gripper, GRIP)


@pytest.mark.parametrize("change, says", [
    ("gap", "after frame 19 comes 40"),
    ("repeated", "after frame 0 comes 0"),
    ("two episodes, no episode_index", "after frame 0 comes 0"),
    ("another rate", "timestamps are not 1 / fps = 0.05 s apart"),
    ("first frames missing", "frame_index starts at 20, not 0"),             # these three trained: a demo
    ("last frames missing", f"the episode has {N - 10} rows in its file, and meta/ says its length is {N}"),
    ("frame_index of floats", "frame_index must hold integers"),              # these two were tracebacks
    ("timestamps of strings", "its frame_index or timestamp column is not numbers"),
])
def test_frames_missing_repeated_or_at_another_rate_are_refused(tmp_path, change, says):
    # Each used to train: a 31 cm jump, a demo at half speed, two episodes interleaved.
    root = lerobot_dataset(tmp_path / "d", episodes=1, shuffle=False)
    path = root / "data" / "chunk-000" / "episode_000000.parquet"
    table = pq.read_table(path)
    if change == "gap":
        table = table.take(pa.array([i for i in range(N) if not 20 <= i < 40]))
    elif change == "repeated":
        table = table.take(pa.array(np.repeat(np.arange(N), 2)))
    elif change == "two episodes, no episode_index":
        table = pa.concat_tables([table, table]).drop(["episode_index"])
    elif change == "first frames missing":
        table = table.take(pa.array(np.arange(20, N)))
    elif change == "last frames missing":
        table = table.take(pa.array(np.arange(0, N - 10)))
    elif change == "frame_index of floats":
        table = table.set_column(table.column_names.index("frame_index"), "frame_index",
                                 pa.array(np.arange(N, dtype=np.float64)))
    elif change == "timestamps of strings":
        table = table.set_column(table.column_names.index("timestamp"), "timestamp",
                                 pa.array([f"t{i}" for i in range(N)]))
    else:
        table = table.set_column(table.column_names.index("timestamp"), "timestamp",
                                 pa.array((np.arange(N) / (FPS / 2)).astype(np.float32)))
    pq.write_table(table, path)
    with pytest.raises(DemoError, match=re.escape(says)):
        read_demo(root)


def test_cascade_train_from_a_lerobot_episode(tmp_path, capsys):
    root = lerobot_dataset(tmp_path / "libero", state="libero")
    store = tmp_path / "store"
    (tmp_path / "fields.yaml").write_text("orientation: observation.state[3:6]\norientation_format: quat_xyzw\n"
                                          "fingers: observation.state[6:8]\n")
    common = ["--store", str(store), "--epochs", "20", "--quiet"]
    assert main(["train", str(root), "--name", "hub", "--episode", "1", "--fields", str(tmp_path / "fields.yaml"),
                 "--field", "orientation_format=axis_angle", *common]) == 0     # the flag over the YAML
    m = json.loads((store / "hub" / "1" / "manifest.json").read_text())
    episode = root / "data" / "chunk-000" / "episode_000001.parquet"
    assert m["demo"]["index"] == 1 and m["demo"]["file"] == str(episode)
    assert m["demo"]["sha256"] == hashlib.sha256(episode.read_bytes()).hexdigest()
    assert m["demo"]["dt"] == pytest.approx(1 / FPS) and len(m["segments"]) == 3
    # How it was read, to read it again the same way (the manifest kept neither).
    assert m["demo"]["reading"]["gripper_sign"] == "check"
    assert m["demo"]["reading"]["fields"] == {"position": "observation.state[0:3]",
                                              "orientation": "observation.state[3:6]",
                                              "orientation_format": "axis_angle",
                                              "fingers": "observation.state[6:8]", "action": "action"}
    capsys.readouterr()
    assert main(["train", str(root), "--name", "x", "--field", "gripper=action", *common]) == 2
    assert "expected NAME=SPEC" in capsys.readouterr().err
    assert main(["train", str(tmp_path / "libero" / "meta" / "info.json"), "--name", "x", "--episode", "0",
                 *common]) == 2


def as_v3(root):
    """The v2.1 dataset at `root` rewritten as lerobot v3.0 writes it: every episode's rows in one
    data file, and an episode table saying where each is."""
    info = json.loads((root / "meta" / "info.json").read_text())
    files = sorted((root / "data" / "chunk-000").glob("episode_*.parquet"))
    tables = [pq.read_table(f) for f in files]
    for f in files:
        f.unlink()
    (root / "meta" / "episodes.jsonl").unlink()
    pq.write_table(pa.concat_tables(tables), root / "data" / "chunk-000" / "file-000.parquet")
    starts = np.cumsum([0] + [t.num_rows for t in tables])
    (root / "meta" / "episodes" / "chunk-000").mkdir(parents=True)
    pq.write_table(pa.table({"episode_index": pa.array(range(len(tables)), pa.int64()),
                             "tasks": [["lift the can"]] * len(tables),
                             "length": pa.array([t.num_rows for t in tables], pa.int64()),
                             "data/chunk_index": pa.array([0] * len(tables), pa.int64()),
                             "data/file_index": pa.array([0] * len(tables), pa.int64()),
                             "dataset_from_index": pa.array(starts[:-1], pa.int64()),
                             "dataset_to_index": pa.array(starts[1:], pa.int64())}),
                   root / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    info.update(codebase_version="v3.0", data_path="data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet")
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=2))
    return root


def test_a_v3_dataset_reads_each_episode_from_the_shared_file(tmp_path, capsys):
    # Current Hub datasets are v3.0 (many episodes per file); they were refused.
    v2 = lerobot_dataset(tmp_path / "v2", episodes=3)
    v3 = as_v3(lerobot_dataset(tmp_path / "v3", episodes=3))
    for episode in range(3):
        a, b = read_demo(v2, episode), read_demo(v3, episode)
        np.testing.assert_array_equal(a.positions, b.positions)
        np.testing.assert_array_equal(a.gripper, b.gripper)
        assert b.dt == pytest.approx(1 / FPS)
    with pytest.raises(DemoError, match=r"no episode 7; the dataset has episodes 0..2"):
        read_demo(v3, 7)
    store = tmp_path / "store"
    assert main(["train", str(v3), "--name", "hub", "--episode", "2", "--store", str(store), "--epochs", "20",
                 "--quiet"]) == 0
    m = json.loads((store / "hub" / "1" / "manifest.json").read_text())
    assert m["demo"]["file"] == str(v3 / "data" / "chunk-000" / "file-000.parquet") and m["demo"]["index"] == 2


@pytest.mark.parametrize("change, says", [
    ("episode_index 1.7", "must be whole numbers"),        # read as episode 1
    ("a length the file has not", f"the episode has {N} rows in its file, and meta/ says its length is {N + 5}"),
])
def test_a_v3_episode_table_that_disagrees_with_the_data_is_refused(tmp_path, change, says):
    root = as_v3(lerobot_dataset(tmp_path / "d", episodes=2, shuffle=False))
    table_path = root / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    table = pq.read_table(table_path)
    if change == "episode_index 1.7":
        column, values = "episode_index", pa.array([0.0, 1.7])
    else:
        column, values = "length", pa.array([N, N + 5], pa.int64())
    pq.write_table(table.set_column(table.column_names.index(column), column, values), table_path)
    with pytest.raises(DemoError, match=re.escape(says)):
        read_demo(root, 1)


def test_without_frame_index_the_rows_go_in_the_order_of_their_index(tmp_path):
    # They were taken in file order: a shuffled file started mid-path and toggled the gripper 30 times.
    root = lerobot_dataset(tmp_path / "d", episodes=2, shuffle=True)
    path = root / "data" / "chunk-000" / "episode_000001.parquet"
    pq.write_table(pq.read_table(path).drop(["frame_index", "timestamp"]), path)
    demo = read_demo(root, 1)
    np.testing.assert_allclose(demo.positions, POS + 0.01, atol=1e-6)
    np.testing.assert_array_equal(demo.gripper, GRIP)

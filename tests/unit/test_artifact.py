"""Artifacts: round trip, versions, and refusal of anything tampered, truncated or unknown."""

import json
import re

import numpy as np
import pytest

from skills import ArtifactCorrupt, Cascade, NotFound, InvalidArgument, learn
from skills.artifact import MANIFEST, WEIGHTS
from skills.store import list_skills
from tests.conftest import rehashed


@pytest.fixture(scope="module")
def trained():
    from tests.conftest import pick_place_positions
    from skills import Demo, TrainConfig

    positions, gripper = pick_place_positions()
    return learn.train(Demo(positions, None, gripper, 0.05, "small"), TrainConfig(epochs=200))


def test_round_trip_gives_the_same_policies_and_subgoals(tmp_path, trained):
    cascade = learn.save(trained, tmp_path, "pick")
    loaded = Cascade.load(tmp_path / "pick")
    X = np.random.default_rng(0).uniform(0.2, 0.6, size=(50, 3))
    assert len(loaded.policies) == len(trained.policies)
    for a, b in zip(trained.policies, loaded.policies):
        np.testing.assert_array_equal(a.velocity(X), b.velocity(X))
        np.testing.assert_array_equal(a.lyapunov(X), b.lyapunov(X))
    assert [s.end for s in trained.segments] == [s.end_frame for s in loaded.segments]
    for seg, s in zip(loaded.segments, trained.segments):
        np.testing.assert_array_equal(seg.subgoal, s.subgoal)
        assert seg.gripper == s.gripper and seg.epsilon == 0.008
    m = loaded.manifest
    assert m["method"] == "ours" and m["dim"] == 3 and m["config"]["epochs"] == 200
    assert len(m["files"][WEIGHTS]) == 64 and cascade.version == 1


def test_versions_increase_and_the_name_resolves_to_the_newest(tmp_path, trained):
    for _ in range(3):
        learn.save(trained, tmp_path, "pick")
    assert list_skills(tmp_path) == {"pick": [1, 2, 3]}
    assert Cascade.load(tmp_path / "pick").version == 3
    assert Cascade.load(tmp_path / "pick" / "2").version == 2
    with pytest.raises(NotFound):
        Cascade.load(tmp_path / "pick" / "9")
    with pytest.raises(NotFound):
        Cascade.load(tmp_path / "nothing")


def test_a_folder_named_with_other_digits_is_not_a_version(tmp_path, trained):
    learn.save(trained, tmp_path, "pick")
    for odd in ("²", "٣", "1²"):                  # str.isdigit() is true for each; int() refuses '²'
        (tmp_path / "pick" / odd).mkdir()
    assert list_skills(tmp_path) == {"pick": [1]}
    assert learn.save(trained, tmp_path, "pick").version == 2 and Cascade.load(tmp_path / "pick").version == 2


def test_bad_names_are_refused(tmp_path, trained):
    for name in ("../up", "a/b", "", "12"):
        with pytest.raises(InvalidArgument):
            learn.save(trained, tmp_path, name)


def tamper_weights(d):
    data = bytearray((d / WEIGHTS).read_bytes())
    data[-3] ^= 0xFF
    (d / WEIGHTS).write_bytes(bytes(data))


def truncate_weights(d):
    data = (d / WEIGHTS).read_bytes()
    (d / WEIGHTS).write_bytes(data[: len(data) // 2])


def edit_subgoal(d):
    m = json.loads((d / MANIFEST).read_text())
    m["segments"][0]["subgoal"][0] += 0.01
    (d / MANIFEST).write_text(json.dumps(m))


def unknown_schema(d):
    m = json.loads((d / MANIFEST).read_text())
    m["schema"] = "skill-cascade/cascade/99"
    (d / MANIFEST).write_text(json.dumps(m))


def truncate_manifest(d):
    text = (d / MANIFEST).read_text()
    (d / MANIFEST).write_text(text[: len(text) // 2])


def delete_weights(d):
    (d / WEIGHTS).unlink()


@pytest.mark.parametrize("damage, message", [
    (tamper_weights, "sha256 mismatch"), (truncate_weights, "sha256 mismatch"),
    (edit_subgoal, "manifest was edited"), (unknown_schema, "unknown schema"),
    (truncate_manifest, "not valid JSON"), (delete_weights, "missing"),
])
def test_damaged_artifacts_are_refused(tmp_path, trained, damage, message):
    cascade = learn.save(trained, tmp_path, "pick")
    damage(cascade.path)
    with pytest.raises(ArtifactCorrupt, match=message):
        Cascade.load(cascade.path)


def _set(path: str, value):
    def edit(m):
        *parents, last = path.split(".")
        node = m
        for k in parents:
            node = node[int(k)] if isinstance(node, list) else node[k]
        node[int(last) if isinstance(node, list) else last] = value
    return edit


@pytest.mark.parametrize("path, value, message", [
    ("version", -1, "`int` >= 0 - at `$.version`"),
    ("version", "3", "Expected `int | null`, got `str` - at `$.version`"),
    ("segments.0.gripper", 2.0, "at `$.segments[0].gripper`"),
    ("segments.0.gripper", float("nan"), "at `$.segments[0].gripper`"),
    ("segments.0.start_frame", float("inf"), "at `$.segments[0].start_frame`"),
    ("segments.0.epsilon", 0.0, "at `$.segments[0].epsilon`"),
    ("segments.0.subgoal", [0.1, 0.2], "segment 0 has a 2-D subgoal"),
    ("demo", {"dt": 1e400}, "at `$.demo.dt`"),
    ("segments.0.policy", 99, "names policy 99"),
    ("structure.hidden", 1e999, "at `$.structure.hidden`"),
    ("demo", [], "at `$.demo`"),
    ("demo", {"dt": "x"}, "at `$.demo.dt`"),
    ("method", "m" * 65, "length <= 64 - at `$.method`"),
    ("files", {"../../../etc/passwd": "0" * 64, "weights.safetensors": "0" * 64}, "at `key` in `$.files`"),
    ("files", {"a\u0000b": "0" * 64}, "at `key` in `$.files`"),
])
def test_a_consistent_manifest_with_a_value_out_of_range_is_corrupt_not_loaded(tmp_path, trained, path, value, message):
    cascade = learn.save(trained, tmp_path, "pick")
    rehashed(cascade.path / MANIFEST, _set(path, value))
    with pytest.raises(ArtifactCorrupt, match=re.escape(message)):
        Cascade.load(cascade.path)


@pytest.mark.parametrize("text", ["[" * 100_000, '{"schema": ' + "1" * 5000 + "}"])
def test_json_that_python_cannot_take_is_corrupt_not_a_crash(tmp_path, trained, text):
    cascade = learn.save(trained, tmp_path, "pick")
    (cascade.path / MANIFEST).write_text(text)
    with pytest.raises(ArtifactCorrupt, match="not valid JSON"):
        Cascade.load(cascade.path)


def test_weights_are_safetensors_not_pickle(tmp_path, trained):
    cascade = learn.save(trained, tmp_path, "pick")
    raw = (cascade.path / WEIGHTS).read_bytes()
    header_len = int.from_bytes(raw[:8], "little")
    header = json.loads(raw[8:8 + header_len])
    assert header["__metadata__"]["schema"].startswith("skill-cascade/")
    assert all(v["dtype"] == "F64" for k, v in header.items() if k != "__metadata__")


def forged_weights(path, edit) -> None:
    """`edit` the stored tensors (a dict, in place) and give the manifest their hash: a
    consistent version, as a buggy writer or anyone who can write an unsigned store makes one."""
    from safetensors.numpy import load_file, save_file

    from skills.artifact import SCHEMA, sha256_file

    tensors = load_file(str(path / WEIGHTS))
    edit(tensors)
    save_file(tensors, str(path / WEIGHTS), metadata={"schema": SCHEMA})
    rehashed(path / MANIFEST, lambda m: m["files"].update({WEIGHTS: sha256_file(path / WEIGHTS)}))


def _scale(value):
    return lambda t: t.update({"policy0.scale": np.array(value, dtype=np.float64)})


def _nan_parameter(t):
    name = next(k for k in t if k.startswith("policy0.") and k not in ("policy0.goal", "policy0.scale"))
    t[name] = np.full_like(t[name], np.nan)


@pytest.mark.parametrize("edit", [
    _scale([-0.3, -2.0]),        # ran, and drove the arm away from its subgoal until the watchdog stopped it
    _scale([0.0, 0.0]),          # a ZeroDivisionError: the service's invoke got no reply ("no service")
    _scale([0.3, float("inf")]),
    _nan_parameter,              # `skills verify` said ok
    lambda t: t.update({"policy0.goal": np.array([np.inf, 0.0, 0.0])}),
    lambda t: t.update({"policy0.goal": np.zeros(2)}),
], ids=["negative-scale", "zero-scale", "infinite-duration", "nan-parameter", "infinite-goal", "2-D-goal"])
def test_consistent_weights_with_values_no_policy_can_have_are_corrupt_not_loaded(tmp_path, trained, edit):
    cascade = learn.save(trained, tmp_path, "pick")
    forged_weights(cascade.path, edit)
    with pytest.raises(ArtifactCorrupt, match="policy0: its goal, scale"):
        Cascade.load(cascade.path)


def _load_within(path, seconds: float = 10.0):
    """Cascade.load(path) on a thread: what it raised, or a failure if it is still reading."""
    import threading

    outcome = []
    worker = threading.Thread(target=lambda: outcome.append(_raised(lambda: Cascade.load(path))), daemon=True)
    worker.start()
    worker.join(seconds)
    assert outcome, f"Cascade.load({path}) still reading after {seconds} s"
    return outcome[0]


def _raised(fn):
    try:
        fn()
    except Exception as e:
        return e
    return None


@pytest.mark.parametrize("name", [MANIFEST, WEIGHTS])
@pytest.mark.parametrize("kind", ["fifo", "dev-zero"])
def test_a_file_that_is_not_a_regular_file_is_corrupt_at_once(tmp_path, trained, name, kind):
    # A FIFO blocked the reader for good (the service's with the store's lock held for every
    # robot); a link to /dev/zero filled the memory.
    import os

    cascade = learn.save(trained, tmp_path, "pick")
    (cascade.path / name).unlink()
    if kind == "fifo":
        os.mkfifo(cascade.path / name)
    else:
        (cascade.path / name).symlink_to("/dev/zero")
    error = _load_within(cascade.path)
    assert isinstance(error, ArtifactCorrupt) and "not a regular file" in str(error), error


def test_the_weights_are_as_readable_as_the_manifest(tmp_path, trained):
    # safetensors writes 0600 whatever the umask: a service under another account in the
    # trainer's group listed the skill and refused every load of it as corrupt.
    import os

    previous = os.umask(0o027)
    try:
        cascade = learn.save(trained, tmp_path, "pick")
    finally:
        os.umask(previous)
    modes = {name: os.stat(cascade.path / name).st_mode & 0o777 for name in (MANIFEST, WEIGHTS)}
    assert modes == {MANIFEST: 0o640, WEIGHTS: 0o640}, modes


def test_a_dangling_link_in_a_version_folder_does_not_hide_the_version(tmp_path, trained):
    # An editor's lock file (`.#manifest.json -> user@host.pid`) made the service say the version was removed.
    from skills.artifact import fingerprint

    cascade = learn.save(trained, tmp_path, "pick")
    (cascade.path / ".#manifest.json").symlink_to("user@host.1234")
    assert any(entry[0] == ".#manifest.json" for entry in fingerprint(cascade.path))
    assert Cascade.load(cascade.path).version == cascade.version


def test_a_version_copied_under_another_number_is_refused_not_served_as_that_number(tmp_path, trained):
    # `cp -r pick/1 pick/5` was served as version 5 and logged as pick v1.
    import shutil

    cascade = learn.save(trained, tmp_path, "pick")
    shutil.copytree(cascade.path, tmp_path / "pick" / "5")
    with pytest.raises(ArtifactCorrupt, match="its manifest is version 1's, stored as version 5"):
        Cascade.load(tmp_path / "pick" / "5")
    with pytest.raises(ArtifactCorrupt):
        Cascade.load(tmp_path / "pick")                  # the newest is that copy
    assert Cascade.load(cascade.path).version == 1


def test_a_linked_file_replaced_changes_the_fingerprint(tmp_path, trained):
    # The service reuses a verified cascade while the fingerprint stands: it must see through links.
    import os

    from skills.artifact import fingerprint

    cascade = learn.save(trained, tmp_path / "store", "pick")
    kept = tmp_path / "kept.safetensors"
    os.replace(cascade.path / WEIGHTS, kept)
    (cascade.path / WEIGHTS).symlink_to(kept)
    before = fingerprint(cascade.path)
    replacement = tmp_path / "new.safetensors"
    replacement.write_bytes(kept.read_bytes()[:-1] + b" ")
    os.replace(replacement, kept)
    assert fingerprint(cascade.path) != before


def test_a_version_copied_under_another_name_is_refused_not_served_under_that_name(tmp_path, trained):
    # `cp -r store/weak store/square`: verified, listed and served as square when unsigned.
    import shutil

    cascade = learn.save(trained, tmp_path, "weak")
    shutil.copytree(tmp_path / "weak", tmp_path / "square")
    with pytest.raises(ArtifactCorrupt, match="its manifest is skill 'weak''s, stored as 'square'"):
        Cascade.load(tmp_path / "square")
    assert Cascade.load(cascade.path).manifest["name"] == "weak"


def test_a_version_loads_by_a_path_relative_to_its_folder(tmp_path, trained, monkeypatch):
    # From inside store/pick, "1" has no parent name of its own: it was refused as stored under ''.
    cascade = learn.save(trained, tmp_path, "pick")
    monkeypatch.chdir(cascade.path.parent)
    for path in (cascade.path.name, f"./{cascade.path.name}", "."):
        assert Cascade.load(path).manifest["name"] == "pick"
    monkeypatch.chdir(cascade.path)
    assert Cascade.load(".").manifest["version"] == cascade.manifest["version"]

"""`cascade skills` on damaged stores, and signing from the command line (in process)."""

import json

import numpy as np
import pytest

from skills import Demo, TrainConfig, learn
from skills.artifact import MANIFEST
from skills.signature import SIGNATURE, generate, key_id, load_private_key
from tests.conftest import pick_place_positions, rehashed
from tools.cli import main


@pytest.fixture(scope="module")
def trained():
    positions, gripper = pick_place_positions()
    return learn.train(Demo(positions, None, gripper, 0.05, "small"), TrainConfig(epochs=200))


def cascade(capsys, *args) -> tuple[int, str, str]:
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def without_method(path):
    rehashed(path, lambda m: m.pop("method"))


@pytest.mark.parametrize("damage, message", [
    (lambda p: p.write_text(""), "not valid JSON"),
    (lambda p: p.write_text(p.read_text()[:100]), "not valid JSON"),
    (lambda p: p.write_bytes(b"\xff\xfe garbage"), "not valid JSON"),
    (without_method, "missing required field `method`"),
])
def test_list_marks_a_broken_manifest_and_still_lists_the_rest(tmp_path, capsys, trained, damage, message):
    for _ in range(3):
        learn.save(trained, tmp_path, "pick")
    learn.save(trained, tmp_path, "place")
    damage(tmp_path / "pick" / "2" / MANIFEST)
    code, out, err = cascade(capsys, "skills", "list", "--store", tmp_path)
    rows = {line.split()[0]: line.split() for line in out.splitlines()[1:3]}
    assert rows["pick"][1:3] == ["1,2*,3", "ours"] and rows["place"][1:3] == ["1", "ours"]
    assert f"* pick/2: {tmp_path / 'pick' / '2' / MANIFEST}: " in out and message in out
    assert code == 4 and "error [ArtifactCorrupt]" in err and "pick/2" in err


def test_list_marks_a_skill_whose_only_version_is_broken(tmp_path, capsys, trained):
    learn.save(trained, tmp_path, "pick")
    (tmp_path / "pick" / "1" / MANIFEST).write_text("")
    code, out, _ = cascade(capsys, "skills", "list", "--store", tmp_path)
    assert code == 4 and out.splitlines()[1].split()[:4] == ["pick", "1*", "?", "?"]


def test_keygen_sign_and_verify_say_whose_key(tmp_path, capsys, trained):
    store = tmp_path / "store"
    learn.save(trained, store, "pick")
    code, out, _ = cascade(capsys, "skills", "keygen", "--out", tmp_path / "key")
    ident = key_id(load_private_key(tmp_path / "key").public_key())
    assert code == 0 and f"key id:      {ident}" in out
    assert cascade(capsys, "skills", "verify", "pick", "--store", store)[1].startswith("signature: none\n")

    code, out, _ = cascade(capsys, "skills", "sign", "pick/1", "--store", store, "--key", tmp_path / "key")
    assert code == 0 and f"signed, ed25519 key {ident}" in out and (store / "pick" / "1" / SIGNATURE).is_file()
    code, out, _ = cascade(capsys, "skills", "verify", "pick", "--store", store,
                           "--trusted-key", tmp_path / "key.pub")
    assert code == 0 and f"signature: ed25519 key {ident}" in out and f"trusted as {tmp_path / 'key.pub'}" in out
    assert "ok (hashes, schema, signature, 3 certificates)" in out

    generate(tmp_path / "other")
    code, _, err = cascade(capsys, "skills", "verify", "pick", "--store", store, "--trusted-key", tmp_path / "other.pub")
    assert code == 4 and "not a trusted key" in err


def test_verify_exits_4_on_a_forged_signed_manifest(tmp_path, capsys, trained):
    generate(tmp_path / "key")
    cascade_dir = learn.save(trained, tmp_path, "pick", signing_key=load_private_key(tmp_path / "key")).path
    rehashed(cascade_dir / MANIFEST, lambda m: m["segments"][0]["subgoal"].__setitem__(0, 0.0))
    code, _, err = cascade(capsys, "skills", "verify", "pick", "--store", tmp_path)
    assert code == 4 and "does not verify" in err


def test_train_signs_at_publish_and_refuses_a_bad_key_before_training(tmp_path, capsys):
    positions, gripper = pick_place_positions()
    np.savez(tmp_path / "demo.npz", positions=positions, gripper=gripper, dt=0.05)
    (tmp_path / "bad").write_text("not a key")
    code, _, err = cascade(capsys, "train", tmp_path / "demo.npz", "--name", "pick", "--store", tmp_path / "s",
                           "--sign", tmp_path / "bad", "--quiet")
    assert code == 2 and "keygen" in err and not (tmp_path / "s").exists()
    generate(tmp_path / "key")
    code, out, _ = cascade(capsys, "train", tmp_path / "demo.npz", "--name", "pick", "--store", tmp_path / "s",
                           "--epochs", 200, "--sign", tmp_path / "key", "--quiet")
    assert code == 0 and "signed: ed25519 key" in out
    assert json.loads((tmp_path / "s" / "pick" / "1" / SIGNATURE).read_text())["algorithm"] == "ed25519"


def test_skills_verbs_name_what_they_miss(tmp_path, capsys):
    assert cascade(capsys, "skills", "keygen")[0] == 2
    code, _, err = cascade(capsys, "skills", "list")
    assert code == 2 and "--store" in err
    code, _, err = cascade(capsys, "skills", "list", "--store", tmp_path / "typo")   # not an empty store
    assert code == 3 and f"no store at {tmp_path / 'typo'}" in err and not (tmp_path / "typo").exists()
    code, _, err = cascade(capsys, "skills", "sign", "pick", "--store", tmp_path)
    assert code == 2 and "--key" in err

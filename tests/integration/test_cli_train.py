"""`cascade train` and `cascade skills` end to end, as a user runs them (real processes)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from skills.demo_io import example_demo_path

ROOT = Path(__file__).resolve().parents[2]


def cascade(*args, check=True):
    proc = subprocess.run([sys.executable, "-m", "tools", *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True, timeout=600)
    if check and proc.returncode != 0:
        raise AssertionError(f"cascade {' '.join(map(str, args))} exited {proc.returncode}:\n{proc.stderr}")
    return proc


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    store = tmp_path_factory.mktemp("store")
    config = store / "train.yaml"
    config.write_text("epochs: 400\ngamma: 0.5\n")
    cascade("train", example_demo_path(), "--name", "pick", "--store", store, "--config", config,
            "--epochs", 300, "--seed", 1, "--quiet")
    return store


def test_train_prints_a_per_segment_summary_and_the_artifact_path(tmp_path):
    proc = cascade("train", example_demo_path(), "--name", "pick", "--store", tmp_path, "--epochs", 200, "--quiet")
    out = proc.stdout
    assert "3 segments" in out and f"artifact: {tmp_path / 'pick' / '1'}" in out
    rows = [line for line in out.splitlines() if line.strip()[:1].isdigit()]
    assert len(rows) == 3 and all(line.rstrip().endswith("ok") for line in rows)


def test_flags_override_the_yaml_and_the_manifest_records_the_effective_settings(store):
    manifest = json.loads((store / "pick" / "1" / "manifest.json").read_text())
    assert manifest["config"]["epochs"] == 300 and manifest["config"]["gamma"] == 0.5
    assert manifest["config"]["seed"] == 1
    assert manifest["demo"]["sha256"] and manifest["demo"]["index"] == 0


def test_skills_list_show_verify(store):
    assert "pick" in cascade("skills", "list", "--store", store).stdout
    shown = cascade("skills", "show", "pick", "--store", store).stdout
    assert "pick v1" in shown and "certificate" in shown
    assert json.loads(cascade("skills", "show", "pick", "--store", store, "--json").stdout)["method"] == "ours"
    assert "ok" in cascade("skills", "verify", "pick", "--store", store).stdout


def test_verify_fails_on_a_tampered_artifact(tmp_path, store):
    import shutil

    copy = tmp_path / "store"
    shutil.copytree(store, copy)
    weights = copy / "pick" / "1" / "weights.safetensors"
    data = bytearray(weights.read_bytes())
    data[-1] ^= 1
    weights.write_bytes(bytes(data))
    proc = cascade("skills", "verify", "pick", "--store", copy, check=False)
    assert proc.returncode == 4 and "ArtifactCorrupt" in proc.stderr and "sha256" in proc.stderr


def test_bad_input_gets_a_typed_error_and_stores_nothing(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("epoch: 3\n")
    proc = cascade("train", example_demo_path(), "--name", "x", "--store", tmp_path / "s", "--config", bad, check=False)
    assert proc.returncode == 2 and "epoch" in proc.stderr
    proc = cascade("train", tmp_path / "missing.hdf5", "--name", "x", "--store", tmp_path / "s", check=False)
    assert proc.returncode == 2 and "missing.hdf5" in proc.stderr
    proc = cascade("skills", "show", "nothing", "--store", tmp_path / "s", check=False)
    assert proc.returncode == 3 and "NotFound" in proc.stderr
    assert not (tmp_path / "s" / "x").exists()

"""`cascade train` and `cascade skills` end to end, as a user runs them (real processes)."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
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
    config.write_text("epochs: 400\ngamma: 0.5\nfidelity_splits: 0\n")   # one policy per gripper segment
    cascade("train", example_demo_path(), "--name", "pick", "--store", store, "--config", config,
            "--epochs", 300, "--seed", 1, "--quiet")
    return store


def test_train_prints_a_per_segment_summary_and_the_artifact_path(tmp_path):
    proc = cascade("train", example_demo_path(), "--name", "pick", "--store", tmp_path, "--epochs", 200,
                   "--fidelity-splits", 0, "--quiet")    # 200 epochs stray; unsplit, one row per gripper segment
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


def test_a_name_or_store_that_cannot_be_published_is_refused_before_training(tmp_path):
    proc = cascade("train", example_demo_path(), "--name", "../up", "--store", tmp_path / "s", check=False)
    assert proc.returncode == 2 and "skill name '../up'" in proc.stderr
    assert "demo:" not in proc.stdout and not (tmp_path / "s").exists()     # not even read
    (tmp_path / "file").write_text("")
    proc = cascade("train", example_demo_path(), "--name", "x", "--store", tmp_path / "file", check=False)
    assert proc.returncode == 2 and "not a directory" in proc.stderr and "demo:" not in proc.stdout
    proc = cascade("train", example_demo_path(), "--name", "x", "--store", "/proc/skill-store", check=False)
    assert proc.returncode == 2 and "--store /proc/skill-store: cannot write in /proc" in proc.stderr
    assert "demo:" not in proc.stdout    # refused before the demo is read, let alone trained on


def tree(directory: Path) -> dict:
    """Every path under `directory` with its size and mtime: what "untouched" means."""
    return {str(p.relative_to(directory)): (p.stat().st_size, p.stat().st_mtime_ns) for p in directory.rglob("*")}


def test_the_manifest_keeps_each_policys_fidelity_and_show_prints_it(store):
    manifest = json.loads((store / "pick" / "1" / "manifest.json").read_text())
    for p in manifest["policies"]:
        f = p["fidelity"]
        assert f["tolerance_m"] == 0.02 and len(f["at"]) == 3 and 0.0 <= f["at_fraction"] <= 1.0
        assert 0.0 < f["mean_deviation_m"] <= f["max_deviation_m"] and isinstance(f["reached"], bool)
        assert "tracking_error_m" in p["selection"]
    shown = cascade("skills", "show", "pick", "--store", store).stdout
    rows = [line for line in shown.splitlines() if line.strip()[:1].isdigit()]
    first = manifest["policies"][0]["fidelity"]
    assert len(rows) == 3 and f"dev {100 * first['max_deviation_m']:.1f} cm @ " in rows[0]


def test_a_segment_beyond_the_tolerance_is_warned_about_and_still_stored(tmp_path):
    proc = cascade("train", example_demo_path(), "--name", "pick", "--store", tmp_path, "--epochs", 200,
                   "--fidelity-tolerance", 0.0001, "--quiet")
    for k in range(3):
        assert f"WARNING segment {k}: its rollout strays" in proc.stderr
    assert "tolerance 0.01 cm" in proc.stderr and "near (" in proc.stderr
    manifest = json.loads((tmp_path / "pick" / "1" / "manifest.json").read_text())
    assert {p["fidelity"]["tolerance_m"] for p in manifest["policies"]} == {0.0001}


def test_strict_refuses_to_publish_beyond_the_tolerance_and_leaves_the_store_untouched(tmp_path, store):
    import shutil

    copy = tmp_path / "store"
    shutil.copytree(store, copy)
    before = tree(copy)
    for where in (copy, tmp_path / "fresh"):
        proc = cascade("train", example_demo_path(), "--name", "pick", "--store", where, "--epochs", 200,
                       "--fidelity-tolerance", 0.0001, "--strict", "--quiet", check=False)
        assert proc.returncode == 8 and "error [FidelityExceeded]" in proc.stderr
        assert "segment 0, segment 1, segment 2" in proc.stderr and "WARNING segment 0" in proc.stderr
        assert "dev " in proc.stdout and "artifact:" not in proc.stdout
    assert tree(copy) == before and not (tmp_path / "fresh").exists()


def test_strict_publishes_a_cascade_within_the_tolerance(tmp_path):
    from tests.conftest import pick_place_positions

    positions, gripper = pick_place_positions()
    demo = tmp_path / "demo.npz"
    np.savez(demo, positions=positions, gripper=gripper, dt=0.05)
    proc = cascade("train", demo, "--name", "pick", "--store", tmp_path / "s", "--epochs", 800,
                   "--fidelity-tolerance", 0.05, "--strict", "--quiet")
    assert "WARNING" not in proc.stderr and (tmp_path / "s" / "pick" / "1" / "manifest.json").is_file()


@pytest.mark.parametrize("source", ["config", "flag"])
@pytest.mark.parametrize("value", [0, -0.01])
def test_a_tolerance_that_is_not_positive_is_refused(tmp_path, source, value):
    args = ["train", example_demo_path(), "--name", "x", "--store", tmp_path / "s", "--quiet"]
    if source == "config":
        (tmp_path / "train.yaml").write_text(f"fidelity_tolerance: {value}\n")
        args += ["--config", tmp_path / "train.yaml"]
    else:
        args += [f"--fidelity-tolerance={value}"]
    proc = cascade(*args, check=False)
    assert proc.returncode == 2 and "fidelity_tolerance" in proc.stderr and "positive" in proc.stderr
    assert not (tmp_path / "s").exists()


def test_a_cascade_whose_stability_certificate_fails_is_not_published(tmp_path):
    # alpha 1e-12: V barely falls, so no rollout converges within the certificate's horizon.
    # It used to be stored, exit 0, and `skills verify` then called it a defect.
    config = tmp_path / "alpha.yaml"
    config.write_text("alpha: 1.0e-12\n")
    proc = cascade("train", example_demo_path(), "--name", "pick", "--store", tmp_path / "store", "--epochs", 200,
                   "--config", config, "--quiet", check=False)
    assert proc.returncode == 5 and "error [TrainingDiverged]: the stability certificate of" in proc.stderr
    assert "nothing stored" in proc.stderr and not (tmp_path / "store").exists()


def test_a_switch_radius_that_swallows_a_segment_is_warned_about(tmp_path):
    # A switch_radius as large as the demo was accepted without a word; the skill then skips every segment.
    config = tmp_path / "wide.yaml"
    config.write_text("switch_radius: 1.0\nfidelity_splits: 0\n")
    proc = cascade("train", example_demo_path(), "--name", "pick", "--store", tmp_path / "s", "--config", config,
                   "--epochs", 50, "--quiet")
    for k in range(3):
        assert f"WARNING segment {k}: it starts " in proc.stderr
    assert "within the switch radius (100 cm)" in proc.stderr
    default = cascade("train", example_demo_path(), "--name", "pick", "--store", tmp_path / "s", "--epochs", 50,
                      "--fidelity-splits", 0, "--quiet")
    assert "switch radius" not in default.stderr


def test_a_demo_without_a_gripper_event_is_warned_about(tmp_path):
    from tests.conftest import pick_place_positions

    positions, _ = pick_place_positions()
    np.savez(tmp_path / "reach.npz", positions=positions, dt=0.05)        # no gripper: a reach
    proc = cascade("train", tmp_path / "reach.npz", "--name", "reach", "--store", tmp_path / "s", "--epochs", 50,
                   "--quiet")
    assert "WARNING the demo has no gripper event" in proc.stderr
    assert "no gripper event" not in cascade("train", example_demo_path(), "--name", "pick", "--store",
                                             tmp_path / "s", "--epochs", 50, "--quiet").stderr

"""The service's catalog never serves what does not verify now: files changed after loading,
unsigned or forged versions when signatures are required."""

import hashlib
import json
import os
import shutil

import numpy as np
import pytest

from service.catalog import Catalog
from service.config import SkillPolicy
from skills import ArtifactCorrupt, Demo, TrainConfig, learn
from skills.artifact import MANIFEST, WEIGHTS
from skills.errors import SignatureRefused
from skills.signature import generate, load_private_key, public_path, sign
from tests.conftest import pick_place_positions


@pytest.fixture(scope="module")
def trained():
    positions, gripper = pick_place_positions()
    return learn.train(Demo(positions, None, gripper, 0.05, "small"), TrainConfig(epochs=200))


@pytest.fixture
def key(tmp_path):
    generate(tmp_path / "key")
    return tmp_path / "key"


def flip_a_byte(path):
    data = bytearray(path.read_bytes())
    data[-3] ^= 0xFF
    path.write_bytes(bytes(data))


def forge(directory):
    """A manifest edited and given a matching manifest_sha256: what anyone can write."""
    m = json.loads((directory / MANIFEST).read_text())
    m["segments"][0]["subgoal"][0] += 0.01
    body = {k: v for k, v in m.items() if k != "manifest_sha256"}
    m["manifest_sha256"] = hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":")).encode()).hexdigest()
    (directory / MANIFEST).write_text(json.dumps(m))


def same_velocities(a, b):
    X = np.random.default_rng(0).uniform(0.2, 0.6, size=(20, 3))
    return all(np.array_equal(p.velocity(X), q.velocity(X)) for p, q in zip(a.policies, b.policies))


def test_a_version_changed_after_it_was_loaded_is_refused_until_it_is_restored(tmp_path, trained):
    weights = learn.save(trained, tmp_path, "pick").path / WEIGHTS
    catalog = Catalog(tmp_path)
    first = catalog.load("pick")
    assert catalog.load("pick", 1) is first          # unchanged: from the cache
    good = weights.read_bytes()
    flip_a_byte(weights)
    for _ in range(2):
        with pytest.raises(ArtifactCorrupt, match="sha256 mismatch"):
            catalog.load("pick")
    weights.write_bytes(good)
    restored = catalog.load("pick")
    assert restored is not first and same_velocities(restored, first)


def test_a_change_that_keeps_size_and_mtime_is_still_seen(tmp_path, trained):
    weights = learn.save(trained, tmp_path, "pick").path / WEIGHTS
    catalog = Catalog(tmp_path)
    catalog.load("pick")
    before = weights.stat()
    flip_a_byte(weights)
    os.utime(weights, ns=(before.st_atime_ns, before.st_mtime_ns))
    with pytest.raises(ArtifactCorrupt, match="sha256 mismatch"):
        catalog.load("pick")


def test_a_replaced_manifest_is_verified_again(tmp_path, trained):
    directory = learn.save(trained, tmp_path, "pick").path
    catalog = Catalog(tmp_path)
    catalog.load("pick")
    (directory / MANIFEST).write_text("")
    with pytest.raises(ArtifactCorrupt, match="not valid JSON"):
        catalog.load("pick")


def test_without_the_setting_unsigned_versions_load_and_a_present_signature_must_verify(tmp_path, trained, key):
    learn.save(trained, tmp_path, "pick")
    learn.save(trained, tmp_path, "pick", signing_key=load_private_key(key))
    catalog = Catalog(tmp_path, SkillPolicy())
    assert catalog.load("pick", 1).version == 1 and catalog.load("pick", 2).version == 2
    forge(tmp_path / "pick" / "2")
    with pytest.raises(SignatureRefused, match="does not verify"):
        catalog.load("pick", 2)


def require(*keys) -> SkillPolicy:
    return SkillPolicy(require_signature=True, trusted_keys=[str(public_path(k)) for k in keys])


def test_only_versions_signed_by_a_trusted_key_are_served(tmp_path, trained, key):
    unsigned = learn.save(trained, tmp_path, "pick").path
    catalog = Catalog(tmp_path, require(key))
    with pytest.raises(SignatureRefused, match="unsigned") as refused:
        catalog.load("pick")
    assert isinstance(refused.value, ArtifactCorrupt) and refused.value.code == "ArtifactCorrupt"

    other = tmp_path / "other"
    generate(other)
    signed_by_other = learn.save(trained, tmp_path, "pick", signing_key=load_private_key(other)).path
    with pytest.raises(SignatureRefused, match="not a trusted key"):
        catalog.load("pick", 2)

    sign(unsigned, json.loads((unsigned / MANIFEST).read_text()), load_private_key(key))
    assert catalog.load("pick", 1).version == 1        # signed since the refusal: served
    assert Catalog(tmp_path, require(key, other)).load("pick", 2).path == signed_by_other


def test_a_forged_manifest_with_a_copied_signature_is_refused(tmp_path, trained, key):
    directory = learn.save(trained, tmp_path, "pick", signing_key=load_private_key(key)).path
    catalog = Catalog(tmp_path, require(key))
    catalog.load("pick")
    forge(directory)
    with pytest.raises(SignatureRefused, match="does not verify"):
        catalog.load("pick")


def test_a_signed_version_copied_under_another_name_or_number_is_refused(tmp_path, trained, key):
    directory = learn.save(trained, tmp_path, "pick", signing_key=load_private_key(key)).path
    shutil.copytree(directory, tmp_path / "place" / "1")
    shutil.copytree(directory, tmp_path / "pick" / "7")
    catalog = Catalog(tmp_path, require(key))
    assert catalog.load("pick", 1).path == directory
    with pytest.raises(ArtifactCorrupt, match="skill 'pick''s, stored as 'place'"):         # signed or not
        catalog.load("place")
    with pytest.raises(ArtifactCorrupt, match="version 1's, stored as version 7"):   # signed or not
        catalog.load("pick", 7)


def test_the_service_built_from_its_config_refuses_unsigned_skills(tmp_path, trained, key):
    from service.config import from_mapping
    from service.refusals import Refused
    from service.server import Service
    from tests.processes import free_endpoint

    learn.save(trained, tmp_path / "store", "unsigned")
    learn.save(trained, tmp_path / "store", "signed", signing_key=load_private_key(key))
    config = from_mapping({"robots": ["panda0"], "store": str(tmp_path / "store"),
                           "zenoh": {"listen": [free_endpoint()]},
                           "skills": {"require_signature": True, "trusted_keys": [str(public_path(key))]}})
    with Service(config) as service:
        robot = service.robots["panda0"]
        with pytest.raises(Refused) as refused:
            robot.invoke("unsigned")
        assert refused.value.code == "ARTIFACT_CORRUPT" and "unsigned" in str(refused.value)
        with pytest.raises(Refused) as refused:
            robot.invoke("signed")            # past the catalog; no driver is running
        assert refused.value.code == "DRIVER_UNAVAILABLE"


def test_a_skill_folder_removed_and_copied_back_while_it_is_read_gives_typed_answers_only(tmp_path, trained):
    # A store is shared: a user's rm -r raced the service's reads, and a FileNotFoundError
    # escaped into Zenoh's callback (a traceback; the client got no answer at all).
    import threading
    import time

    from skills.errors import NotFound

    learn.save(trained, tmp_path / "source", "pick")
    source = tmp_path / "source" / "pick"
    store = tmp_path / "store"
    store.mkdir()
    catalog, stop, untyped, typed = Catalog(store), threading.Event(), [], 0

    def churn():
        while not stop.is_set():
            shutil.rmtree(store / "pick", ignore_errors=True)
            shutil.copytree(source, store / "pick")

    churner = threading.Thread(target=churn, daemon=True)
    churner.start()
    try:
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:
            try:
                catalog.list()
                catalog.load("pick")
            except (NotFound, ArtifactCorrupt):
                typed += 1
            except Exception as e:      # anything else would have left the client unanswered
                untyped.append(e)
    finally:
        stop.set()
        churner.join(5)
    assert not untyped, untyped[:3]
    assert typed > 0                     # the race was there to be lost

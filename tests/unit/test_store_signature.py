"""Signing keys, signature files and the service's skill policy, on their own."""

import base64
import json
import stat

import pytest

from service.config import from_mapping
from skills.errors import ConfigError, InvalidArgument, SignatureRefused
from skills.signature import (SIGNATURE, check, encode, generate, key_id, load_private_key, public_key, public_path,
                              sign, trusted_keys)

MANIFEST = {"name": "pick", "version": 1, "manifest_sha256": "ab" * 32}


@pytest.fixture
def version_dir(tmp_path):
    directory = tmp_path / "store" / "pick" / "1"
    directory.mkdir(parents=True)
    return directory


def test_keygen_writes_a_private_key_only_its_owner_reads_and_never_over_another(tmp_path):
    public = generate(tmp_path / "key")
    assert stat.S_IMODE((tmp_path / "key").stat().st_mode) == 0o600
    assert public_path(tmp_path / "key").read_text() == encode(public) + "\n"
    assert key_id(load_private_key(tmp_path / "key").public_key()) == key_id(public)
    with pytest.raises(InvalidArgument, match="already exists"):
        generate(tmp_path / "key")


def test_a_trusted_key_is_base64_a_pub_file_or_a_pem_file(tmp_path):
    from cryptography.hazmat.primitives import serialization

    public = generate(tmp_path / "key")
    pem = tmp_path / "key.pem"
    pem.write_bytes(public.public_bytes(serialization.Encoding.PEM, serialization.PublicFormat.SubjectPublicKeyInfo))
    for entry in (encode(public), str(tmp_path / "key.pub"), str(pem)):
        assert key_id(public_key(entry)) == key_id(public)
    for entry in ("not-a-key", str(tmp_path / "missing.pub"), str(tmp_path / "key")):
        with pytest.raises(InvalidArgument):
            public_key(entry)


def _pem(kind: str, der_hex: str) -> str:
    """A PEM of a key whose algorithm OID (1.2.3.4) no library knows: cryptography's UnsupportedAlgorithm."""
    import base64

    return f"-----BEGIN {kind}-----\n{base64.b64encode(bytes.fromhex(der_hex)).decode()}\n-----END {kind}-----\n"


def test_a_private_key_that_is_not_ed25519_pem_is_refused(tmp_path):
    (tmp_path / "key").write_text("hello")
    with pytest.raises(InvalidArgument, match="keygen"):
        load_private_key(tmp_path / "key")
    (tmp_path / "unknown").write_text(_pem("PRIVATE KEY", "300e020100300506032a03040402 0000".replace(" ", "")))
    with pytest.raises(InvalidArgument, match="keygen"):
        load_private_key(tmp_path / "unknown")
    (tmp_path / "unknown.pub").write_text(_pem("PUBLIC KEY", "300b300506032a03040302000a"))
    with pytest.raises(InvalidArgument, match="holds no ed25519 public key"):
        public_key(str(tmp_path / "unknown.pub"))
    with pytest.raises(InvalidArgument, match="cannot read"):
        load_private_key(tmp_path / "missing")


def test_a_signature_names_its_key_and_binds_the_manifest_hash(tmp_path, version_dir):
    public = generate(tmp_path / "key")
    assert check(version_dir, MANIFEST) is None
    sign(version_dir, MANIFEST, load_private_key(tmp_path / "key"))
    record = json.loads((version_dir / SIGNATURE).read_text())
    assert record["schema"] == "skill-cascade/signature/1" and record["key_id"] == key_id(public)
    signer = check(version_dir, MANIFEST, trusted_keys([str(tmp_path / "key.pub")]))
    assert signer.key_id == key_id(public) and signer.trusted_as == str(tmp_path / "key.pub")
    with pytest.raises(SignatureRefused, match="does not verify"):
        check(version_dir, dict(MANIFEST, manifest_sha256="cd" * 32))


@pytest.mark.parametrize("damage", ["", "{", '{"schema": "x"}', "[]"])
def test_a_damaged_signature_file_is_refused(tmp_path, version_dir, damage):
    generate(tmp_path / "key")
    sign(version_dir, MANIFEST, load_private_key(tmp_path / "key"))
    (version_dir / SIGNATURE).write_text(damage)
    with pytest.raises(SignatureRefused, match=f"{SIGNATURE}: cannot be read"):
        check(version_dir, MANIFEST)


def test_signing_a_version_stored_where_its_manifest_does_not_say_is_refused(tmp_path, version_dir):
    generate(tmp_path / "key")
    with pytest.raises(SignatureRefused, match="names pick/2 but it is stored as pick/1"):
        sign(version_dir, dict(MANIFEST, version=2), load_private_key(tmp_path / "key"))
    assert not (version_dir / SIGNATURE).exists()


def test_the_skill_policy_defaults_off_and_names_a_bad_key(tmp_path):
    assert from_mapping({"robots": ["panda0"]}).skills.require_signature is False
    public = generate(tmp_path / "key")
    config = from_mapping({"robots": ["panda0"], "skills": {"require_signature": True,
                                                            "trusted_keys": [encode(public), str(tmp_path / "key.pub")]}})
    assert config.skills.trusted_keys[0] == encode(public)
    with pytest.raises(ConfigError, match="skills.trusted_keys: require_signature"):
        from_mapping({"robots": ["panda0"], "skills": {"require_signature": True}})
    with pytest.raises(ConfigError, match=r"skills.trusted_keys\[1\]"):
        from_mapping({"robots": ["panda0"], "skills": {"trusted_keys": [encode(public), "nope"]}})
    with pytest.raises(ConfigError, match="skills"):
        from_mapping({"robots": ["panda0"], "skills": {"require_signatures": True}})


SMALL_ORDER = ["AQAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAA=",    # the identity (order 1)
               "AAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAA=",    # order 4
               base64.b64encode(bytes.fromhex("26e8958fc2b227b045c3f489f2ef98f0d5dfac05d3c63339b13802886d53fc05")).decode()]


@pytest.mark.parametrize("entry", SMALL_ORDER)
def test_a_trusted_key_of_small_order_is_refused_for_anything_would_verify_for_it(entry):
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey

    identity = Ed25519PublicKey.from_public_bytes(base64.b64decode(SMALL_ORDER[0]))
    identity.verify(base64.b64decode(SMALL_ORDER[0]) + bytes(32), b"any manifest")   # forged, with no private key
    with pytest.raises(InvalidArgument, match="small order"):
        public_key(entry)


def test_a_signature_file_naming_a_key_of_small_order_is_refused(tmp_path, version_dir):
    generate(tmp_path / "key")
    sign(version_dir, MANIFEST, load_private_key(tmp_path / "key"))
    record = json.loads((version_dir / SIGNATURE).read_text())
    record["public_key"], record["signature"] = SMALL_ORDER[0], base64.b64encode(
        base64.b64decode(SMALL_ORDER[0]) + bytes(32)).decode()
    (version_dir / SIGNATURE).write_text(json.dumps(record))
    with pytest.raises(SignatureRefused, match="small order"):
        check(version_dir, MANIFEST)


def test_no_key_keygen_makes_is_of_small_order(tmp_path):
    from skills.signature import raw, small_order

    assert not any(small_order(raw(generate(tmp_path / f"k{i}"))) for i in range(50))


def test_a_trusted_key_file_that_is_no_regular_file_is_refused_not_read_for_ever():
    with pytest.raises(InvalidArgument, match="not a regular file"):
        public_key("/dev/zero")


def test_keygen_creates_the_folder_of_its_key(tmp_path, capsys):
    # `cascade skills keygen --out keys/k` with no keys/ was a raw "[Errno 2] No such file" (exit 11).
    from tools.cli import main

    assert main(["skills", "keygen", "--out", str(tmp_path / "keys" / "k")]) == 0
    assert (tmp_path / "keys" / "k").is_file() and (tmp_path / "keys" / "k.pub").is_file()

"""Ed25519 signatures of stored skills: who published a version, not only that it is intact.

`manifest_sha256` (skills/artifact.py) catches accidents, but anyone who can write the store
can write a consistent manifest too. A signature over that hash can only come from the holder
of the private key, and since the manifest lists the hash of every other file, it covers the
whole version. It lives beside the manifest, so a store without signatures reads as before
and an existing version can be signed later (`cascade skills sign`):

    <store>/<name>/<version>/signature.json
    {"schema": "skill-cascade/signature/1", "algorithm": "ed25519",
     "manifest_sha256": "<hex: the manifest's own hash>",
     "public_key": "<base64 of the key's 32 raw bytes>", "key_id": "<sha256 of those bytes, 16 hex>",
     "signature": "<base64 of the 64-byte signature of PREFIX + manifest_sha256>"}

A signature vouches for one name and version: the signed manifest names them, and a copy
stored under another name or number is refused.

Keys: the private key is a PKCS#8 PEM file (mode 0600) and its public key a `KEY.pub` file
holding the base64 of the raw 32 bytes, which is also how a config names a trusted key inline.
"""

import base64
import binascii
import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

from cryptography.exceptions import InvalidSignature, UnsupportedAlgorithm
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from skills.errors import InvalidArgument, SignatureRefused
from skills.files import is_number, read_regular, whole

SCHEMA = "skill-cascade/signature/1"
SIGNATURE = "signature.json"
PREFIX = SCHEMA.encode() + b"\n"   # so that a signature made for anything else never passes here


@dataclass(frozen=True)
class Signer:
    key_id: str
    public_key: str             # base64 of the raw 32 bytes
    trusted_as: str | None      # the trusted-key entry it matched, when trusted keys were given

    def describe(self) -> str:
        trusted = f", trusted as {self.trusted_as}" if self.trusted_as else ""
        return f"ed25519 key {self.key_id} (public key {self.public_key}){trusted}"


def raw(public: Ed25519PublicKey) -> bytes:
    return public.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)


def encode(public: Ed25519PublicKey) -> str:
    return base64.b64encode(raw(public)).decode()


def key_id(public: Ed25519PublicKey) -> str:
    return hashlib.sha256(raw(public)).hexdigest()[:16]


def public_path(private_key: Path) -> Path:
    return private_key.with_name(private_key.name + ".pub")


def generate(out: Path) -> Ed25519PublicKey:
    """A new key pair: the private key in `out` (0600, never over an existing file), the
    public key in `out`.pub."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True, mode=0o700)     # as record and log export create theirs
    private = Ed25519PrivateKey.generate()
    pem = private.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                serialization.NoEncryption())
    try:
        fd = os.open(out, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise InvalidArgument(f"{out}: already exists; remove it or choose another --out") from None
    with os.fdopen(fd, "wb") as f:
        f.write(pem)
    public = private.public_key()
    public_path(out).write_text(encode(public) + "\n")
    return public


def load_private_key(path: Path) -> Ed25519PrivateKey:
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise InvalidArgument(f"{path}: cannot read the signing key ({e.strerror})") from None
    try:
        key = serialization.load_pem_private_key(data, password=None)
    except (ValueError, TypeError, UnsupportedAlgorithm):
        key = None
    if not isinstance(key, Ed25519PrivateKey):
        raise InvalidArgument(f"{path}: not an unencrypted ed25519 private key in PEM; "
                              "make one with `cascade skills keygen --out KEY`")
    return key


def public_key(entry: str) -> Ed25519PublicKey:
    """A trusted key as a config names it: the base64 of its 32 raw bytes, or the path of a
    file holding that (the KEY.pub of keygen) or a PEM public key."""
    key = _from_base64(entry.strip()) or _key_in_file(entry)
    if small_order(raw(key)):
        raise InvalidArgument(f"{entry}: a point of small order, not a key: a signature made without any "
                              "private key verifies for it")
    return key


def _key_in_file(entry: str) -> Ed25519PublicKey:
    path = Path(entry)
    try:
        if not path.is_file():       # /dev/zero or a pipe would be read for ever
            raise OSError(f"{'not a regular file' if path.exists() else 'no such file'}")
        with open(path, "rb") as f:
            text = f.read(KEY_FILE_BYTES).decode().strip()
    except (OSError, ValueError) as e:
        raise InvalidArgument(f"{entry!r}: neither a base64 ed25519 public key nor a readable key file "
                              f"({getattr(e, 'strerror', None) or e})") from None
    key = _from_base64(text)
    if key is None and text.startswith("-----BEGIN"):
        try:
            key = serialization.load_pem_public_key(text.encode())
        except (ValueError, UnsupportedAlgorithm):
            key = None
    if not isinstance(key, Ed25519PublicKey):
        raise InvalidArgument(f"{entry}: holds no ed25519 public key (expected the base64 line that "
                              "`cascade skills keygen` writes to KEY.pub)")
    return key


KEY_FILE_BYTES = 64 * 1024     # a public key file is a line or a PEM block


_P = 2**255 - 19                                  # ed25519's field and curve -x^2 + y^2 = 1 + d x^2 y^2
_D = -121665 * pow(121666, _P - 2, _P) % _P


def small_order(public: bytes) -> bool:
    """Whether a 32-byte ed25519 public key is a point of order 1, 2, 4 or 8. For such a key a
    signature forged from the same small subgroup verifies on any message (OpenSSL does not
    refuse them). [8]P is computed from y and x^2 alone (x's sign does not change the order):
    the key is small order when x of [8]P is 0."""
    y = (int.from_bytes(public, "little") & ((1 << 255) - 1)) % _P
    yy = y * y % _P
    xx = (yy - 1) * pow(_D * yy + 1, _P - 2, _P) % _P
    for _ in range(3):                            # doubling: x' = 2xy / (1 + d x^2 y^2), y' = (y^2 + x^2) / (1 - d x^2 y^2)
        t = _D * xx * yy % _P
        y2 = (yy + xx) * pow(1 - t, _P - 2, _P) % _P
        xx = 4 * xx * yy * pow((1 + t) * (1 + t), _P - 2, _P) % _P
        yy = y2 * y2 % _P
    return xx == 0


def _from_base64(text: str) -> Ed25519PublicKey | None:
    try:
        data = base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError):
        return None
    return Ed25519PublicKey.from_public_bytes(data) if len(data) == 32 else None


def trusted_keys(entries) -> dict[bytes, str]:
    """{raw public key: the entry that named it}; InvalidArgument names a bad entry."""
    return {raw(public_key(entry)): entry for entry in entries}


def sign(directory: Path, manifest: dict, private: Ed25519PrivateKey) -> str:
    """Write `signature.json` for `manifest`, the verified manifest of `directory` (replacing
    any signature there); returns the key id."""
    _check_place(Path(directory), manifest)
    public = private.public_key()
    digest = manifest["manifest_sha256"]
    record = {"schema": SCHEMA, "algorithm": "ed25519", "manifest_sha256": digest,
              "public_key": encode(public), "key_id": key_id(public),
              "signature": base64.b64encode(private.sign(PREFIX + digest.encode())).decode()}
    with whole(directory / SIGNATURE) as partial:
        partial.write_text(json.dumps(record, indent=2) + "\n")
    return record["key_id"]


def check(directory: Path, manifest: dict, trusted: dict[bytes, str] | None = None) -> Signer | None:
    """Who signed `manifest`, the verified manifest of `directory`; None if unsigned.

    A signature that is there must verify and match the directory's name and version. With
    `trusted` (trusted_keys), a signature is required and its key must be one of them."""
    path = Path(directory) / SIGNATURE
    try:
        text = read_regular(path).decode()
    except FileNotFoundError:
        if trusted is None:
            return None
        raise SignatureRefused(f"{directory}: unsigned, and only signed skills are accepted; sign it with "
                               "`cascade skills sign NAME/VERSION --key KEY --store DIR`") from None
    except (OSError, ValueError) as e:      # a folder or a FIFO in its place, not UTF-8
        raise SignatureRefused(f"{path}: cannot be read ({getattr(e, 'strerror', None) or e})") from None
    public, signature = _parse(path, text)
    digest = manifest["manifest_sha256"]
    try:
        public.verify(signature, PREFIX + digest.encode())
    except InvalidSignature:
        raise SignatureRefused(f"{path}: the signature does not verify with key {key_id(public)} for this "
                               "manifest; the manifest was changed after signing, or the signature forged") from None
    _check_place(Path(directory), manifest)
    trusted_as = None
    if trusted is not None:
        trusted_as = trusted.get(raw(public))
        if trusted_as is None:
            known = ", ".join(hashlib.sha256(k).hexdigest()[:16] for k in trusted)
            raise SignatureRefused(f"{path}: signed by key {key_id(public)}, which is not a trusted key "
                                   f"(trusted: {known})")
    return Signer(key_id(public), encode(public), trusted_as)


def _parse(path: Path, text: str) -> tuple[Ed25519PublicKey, bytes]:
    try:
        record = json.loads(text)
        if record["schema"] != SCHEMA or record["algorithm"] != "ed25519":
            raise ValueError(f"schema {record['schema']!r}, algorithm {record['algorithm']!r}; "
                             f"this version reads {SCHEMA!r} with ed25519")
        public = Ed25519PublicKey.from_public_bytes(base64.b64decode(record["public_key"], validate=True))
        signature = base64.b64decode(record["signature"], validate=True)
        if small_order(raw(public)):
            raise ValueError("its public key is a point of small order, for which anything verifies")
    except (ValueError, KeyError, TypeError, binascii.Error, RecursionError) as e:
        raise SignatureRefused(f"{path}: cannot be read as a signature ({e}); sign the version again") from None
    return public, signature


def _check_place(directory: Path, manifest: dict) -> None:
    """A version directory (not yet an incoming one) must be where its manifest says."""
    named = (manifest.get("name"), manifest.get("version"))
    stored = (directory.parent.name, int(directory.name)) if is_number(directory.name) else named
    if named != stored:
        raise SignatureRefused(f"{directory}: its manifest names {named[0]}/{named[1]} but it is stored as "
                               f"{stored[0]}/{stored[1]}; a signature vouches for one name and version")

"""Cascade artifacts on disk: `manifest.json` + `weights.safetensors`, verified on load.

The manifest lists the sha256 of every other file and carries `manifest_sha256`, the hash
of its own canonical JSON without that field, so an edit anywhere is detected; a signature
of that hash (skills/signature.py) says who published it. Weights are safetensors (float64);
nothing is ever unpickled.
"""

import hashlib
import json
import os
import sys
from pathlib import Path
from typing import Annotated

import msgspec
import numpy as np
from safetensors import SafetensorError
from safetensors.numpy import load, save_file

from skills import snds
from skills.cascade import Cascade, CascadeSegment
from skills.errors import ArtifactCorrupt
from skills.files import is_number, read_regular
from skills.policy import Policy
from skills.signature import sign
from skills.store import resolve_version

SCHEMA = "skill-cascade/cascade/1"
MANIFEST, WEIGHTS = "manifest.json", "weights.safetensors"

# What the loader, the executor and the service read from a manifest, with the ranges they
# rely on (the rest is the record of how it was made). A hash says a file is the one
# published, not that its publisher wrote sense: a value out of range here is refused as
# ArtifactCorrupt before anything is built from it. The bounds reject NaN and infinity.
_Count = Annotated[int, msgspec.Meta(ge=0)]
_Name = Annotated[str, msgspec.Meta(max_length=64)]       # as the wire carries names (SkillInfo)
_Finite = Annotated[float, msgspec.Meta(ge=-sys.float_info.max, le=sys.float_info.max)]
_Positive = Annotated[float, msgspec.Meta(gt=0, le=sys.float_info.max)]
_FileName = Annotated[str, msgspec.Meta(pattern=r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}\Z")]   # in the version's folder


class _Structure(msgspec.Struct):
    hidden: Annotated[int, msgspec.Meta(ge=1)]
    stable: bool
    alpha: _Positive
    eps: Annotated[float, msgspec.Meta(ge=0, le=sys.float_info.max)]


class _Segment(msgspec.Struct):
    subgoal: Annotated[list[_Finite], msgspec.Meta(min_length=2, max_length=3)]
    orientation: Annotated[list[Annotated[float, msgspec.Meta(ge=-1, le=1)]], msgspec.Meta(min_length=4, max_length=4)] | None
    gripper: Annotated[float, msgspec.Meta(ge=-1, le=1)]
    epsilon: _Positive
    policy: _Count
    start_frame: _Count
    end_frame: _Count
    waypoints: _Count
    held_width: Annotated[float, msgspec.Meta(ge=0, le=1)] | None = None    # m; older artifacts have none


class _Demo(msgspec.Struct):
    dt: _Positive | None = None


class _Manifest(msgspec.Struct):
    method: _Name
    dim: Annotated[int, msgspec.Meta(ge=2, le=3)]
    structure: _Structure
    segments: list[_Segment]
    policies: list[dict]
    files: dict[_FileName, str]
    name: _Name | None = None
    version: _Count | None = None
    demo: _Demo = msgspec.field(default_factory=_Demo)


def sha256_file(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _canonical(manifest: dict) -> bytes:
    body = {k: v for k, v in manifest.items() if k != "manifest_sha256"}
    return json.dumps(body, sort_keys=True, separators=(",", ":")).encode()


def write_artifact(directory: Path, manifest: dict, policies: list[Policy],
                   demo_positions: np.ndarray, demo_gripper: np.ndarray, signing_key=None) -> None:
    """Write both files into an existing, empty directory, and `signature.json` too when a
    signing key (an Ed25519PrivateKey) is given."""
    tensors = {"demo.positions": demo_positions, "demo.gripper": demo_gripper.astype(np.float64)}
    for i, p in enumerate(policies):
        for name, value in p.params.items():
            tensors[f"policy{i}.{name}"] = value[0]
        tensors[f"policy{i}.goal"] = p.goal
        tensors[f"policy{i}.scale"] = np.array([p.length, p.duration])
    save_file({k: np.ascontiguousarray(v, dtype=np.float64) for k, v in tensors.items()},
              str(directory / WEIGHTS), metadata={"schema": SCHEMA})
    manifest = dict(manifest, schema=SCHEMA, files={WEIGHTS: sha256_file(directory / WEIGHTS)})
    manifest["manifest_sha256"] = hashlib.sha256(_canonical(manifest)).hexdigest()
    _checked(manifest, directory / MANIFEST)     # what the reader would refuse is never written
    (directory / MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n")
    # safetensors writes 0600 whatever the umask: a service under another account in the
    # trainer's group listed the skill and refused every load of it. The manifest's mode is the umask's.
    os.chmod(directory / WEIGHTS, os.stat(directory / MANIFEST).st_mode & 0o777)
    if signing_key is not None:
        sign(directory, manifest, signing_key)


def read_manifest(directory: Path) -> dict:
    """The manifest of a version directory, after checking its schema and its own hash."""
    path = directory / MANIFEST
    try:
        manifest = json.loads(read_regular(path).decode())
    except FileNotFoundError:
        raise ArtifactCorrupt(f"{path}: missing") from None
    except OSError as e:                         # unreadable (permissions), a folder or a FIFO in its place
        raise ArtifactCorrupt(f"{path}: cannot be read ({e.strerror or e})") from None
    except (ValueError, RecursionError) as e:    # JSONDecodeError, UnicodeDecodeError, an int too long, nesting
        raise ArtifactCorrupt(f"{path}: not valid JSON ({e}); the file is truncated or damaged") from None
    if not isinstance(manifest, dict) or manifest.get("schema") != SCHEMA:
        found = manifest.get("schema") if isinstance(manifest, dict) else None
        raise ArtifactCorrupt(f"{path}: unknown schema {found!r}; this version reads {SCHEMA!r}")
    if manifest.get("manifest_sha256") != hashlib.sha256(_canonical(manifest)).hexdigest():
        raise ArtifactCorrupt(f"{path}: manifest_sha256 does not match its content; the manifest was edited")
    _checked(manifest, path)
    return manifest


def _checked(manifest: dict, path: Path) -> None:
    try:
        read = msgspec.convert(manifest, _Manifest)
    except msgspec.ValidationError as e:
        raise ArtifactCorrupt(f"{path}: {e}; the manifest is incomplete or out of range") from None
    for i, segment in enumerate(read.segments):
        if len(segment.subgoal) != read.dim or segment.policy >= len(read.policies):
            raise ArtifactCorrupt(f"{path}: segment {i} has a {len(segment.subgoal)}-D subgoal (dim {read.dim}) "
                                  f"or names policy {segment.policy} of {len(read.policies)}")


def verify(directory: Path) -> dict:
    """Check the schema and every hash; returns the manifest."""
    return _verified(directory)[0]


def _verified(directory: Path) -> tuple[dict, bytes]:
    """The manifest and the weights' bytes, each file hashed from the bytes read, so what is
    loaded is what was checked even if a file changes meanwhile."""
    manifest = read_manifest(directory)
    if WEIGHTS not in manifest["files"]:
        raise ArtifactCorrupt(f"{directory / MANIFEST}: lists no hash for {WEIGHTS}")
    contents = {}
    for name, digest in manifest["files"].items():
        path = directory / name
        try:
            contents[name] = read_regular(path)
        except (FileNotFoundError, IsADirectoryError):
            raise ArtifactCorrupt(f"{path}: missing") from None
        except OSError as e:
            raise ArtifactCorrupt(f"{path}: cannot be read ({e.strerror or e})") from None
        if hashlib.sha256(contents[name]).hexdigest() != digest:
            raise ArtifactCorrupt(f"{path}: sha256 mismatch; the file was modified or truncated")
    return manifest, contents[WEIGHTS]


def fingerprint(directory: Path) -> tuple:
    """Name, size, mtime, ctime and inode of every file of a version directory: a cheap check
    that nothing changed since it was verified. Writing or replacing a file changes its ctime,
    which cannot be set back; only a change within the filesystem's clock tick of the
    previous one could go unseen."""
    found = []
    with os.scandir(directory) as entries:
        for entry in entries:
            try:
                s = entry.stat()          # a linked file replaced changes what is read: its target's stat
            except FileNotFoundError:     # a dangling link (an editor's lock file) is a file too
                s = entry.stat(follow_symlinks=False)
            found.append((entry.name, s.st_size, s.st_mtime_ns, s.st_ctime_ns, s.st_ino, s.st_dev))
    return tuple(sorted(found))


def load_cascade(path) -> Cascade:
    directory = resolve_version(Path(path))
    manifest, weights = _verified(directory)
    stored, where = manifest.get("version"), directory.absolute()    # "." and "1" name their folders too
    if is_number(where.name) and stored is not None and stored != int(where.name):
        # `cp -r pick/1 pick/5` was served and logged as pick v1: a rerun then met another v1
        raise ArtifactCorrupt(f"{directory}: its manifest is version {stored}'s, stored as version {where.name} "
                              f"(copied?); publish it again with `cascade train`")
    named = manifest.get("name")
    if is_number(where.name) and named is not None and named != where.parent.name:
        # `cp -r store/weak store/square` verified, listed and was served as square
        raise ArtifactCorrupt(f"{directory}: its manifest is skill {named!r}'s, stored as {where.parent.name!r} "
                              f"(copied or renamed?); publish it again under this name with `cascade train`")
    try:
        tensors = load(weights)
    except (SafetensorError, ValueError) as e:
        raise ArtifactCorrupt(f"{directory / WEIGHTS}: cannot be read as safetensors ({e})") from None
    try:
        return _build(manifest, tensors, directory)
    except (KeyError, TypeError, ValueError, IndexError, ArithmeticError) as e:
        raise ArtifactCorrupt(f"{directory}: manifest and weights disagree ({e!r})") from None


def _build(manifest: dict, tensors: dict, directory: Path) -> Cascade:
    s = manifest["structure"]
    structure = snds.Structure(dim=int(manifest["dim"]), hidden=int(s["hidden"]), stable=bool(s["stable"]),
                               alpha=float(s["alpha"]), eps=float(s["eps"]))
    policies = []
    for i in range(len(manifest["policies"])):
        params = {name: tensors[f"policy{i}.{name}"] for name in structure.param_names()}
        for name, shape in structure.param_shapes(1).items():
            if params[name].shape != shape[1:]:
                raise ValueError(f"policy{i}.{name} has shape {params[name].shape}, expected {shape[1:]}")
        length, duration = tensors[f"policy{i}.scale"]
        goal = tensors[f"policy{i}.goal"]
        # Hashes prove a file unchanged, not sane: a negative length drove the arm away from its
        # subgoal until the divergence watchdog stopped it, a zero one failed the loader untyped.
        if not (length > 0 and duration > 0 and goal.shape == (structure.dim,)
                and all(np.isfinite(v).all() for v in (length, duration, goal, *params.values()))):
            raise ValueError(f"policy{i}: its goal, scale (length {length}, duration {duration}) and parameters "
                             f"must be finite, the scale > 0, the goal {structure.dim}-D")
        policies.append(Policy(structure, {k: v[None] for k, v in params.items()},
                               goal, length, duration))
    segments = []
    for seg in manifest["segments"]:
        q = seg["orientation"]
        segments.append(CascadeSegment(
            subgoal=np.array(seg["subgoal"], dtype=np.float64),
            orientation=None if q is None else np.array(q, dtype=np.float64),
            gripper=float(seg["gripper"]), epsilon=float(seg["epsilon"]),
            policy=policies[seg["policy"]], policy_index=int(seg["policy"]),
            start_frame=int(seg["start_frame"]), end_frame=int(seg["end_frame"]),
            waypoints=int(seg["waypoints"]), held_width=seg.get("held_width")))
    return Cascade(segments, policies, manifest, tensors["demo.positions"], tensors["demo.gripper"], directory)

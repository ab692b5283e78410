"""One demonstration in, a certified skill cascade out: segment, waypoints, train, certify, store."""

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from skills import snds
from skills.artifact import load_cascade, sha256_file, write_artifact
from skills.cascade import Cascade
from skills.certificate import certify
from skills.config import TrainConfig
from skills.demo import Demo
from skills.fidelity import Fidelity, fidelity
from skills.loops import split_loops, split_strayed
from skills.policy import Policy
from skills.segment import Segment, held_width, segment, summary
from skills.store import publish
from skills.train import FitResult, fit_many, training_set


@dataclass
class Trained:
    """Everything training produced, before it is written to the store."""

    config: TrainConfig
    demo: Demo
    segments: list[Segment]
    policies: list[Policy]
    fit: FitResult
    waypoints: list[np.ndarray]   # per policy, frame indices within its piece
    certificates: list[dict]
    seconds: float
    summary: str
    fidelity: list[Fidelity]      # per policy, its rollout against its piece of demo (skills/fidelity.py)


def structure_for(cfg: TrainConfig, dim: int) -> snds.Structure:
    return snds.Structure(dim=dim, hidden=cfg.hidden, stable=cfg.stable, alpha=cfg.alpha, eps=cfg.lyapunov_eps)


def pieces(demo: Demo, segments: list[Segment], cfg: TrainConfig) -> list[np.ndarray]:
    """The demo frames each policy learns from: one piece per segment, or the whole demo."""
    if cfg.segmented:
        return [demo.positions[s.start:s.end + 1] for s in segments]
    return [demo.positions]


def train(demo: Demo, cfg: TrainConfig, progress=None) -> Trained:
    return train_many(demo, [cfg], progress)[0]


def train_many(demo: Demo, configs: list[TrainConfig], progress=None) -> list[Trained]:
    """One cascade per configuration (settings that differ in the seed alone, e.g. an
    evaluation's training seeds), trained in one batch (train.fit_many); each is what
    train() gives it alone. A cascade of `ours` with a segment its flow did not follow is split
    there and trained again (skills/loops.py split_strayed), up to `fidelity_splits` times.
    `seconds` is the whole batch's training time."""
    start = time.perf_counter()
    cfg = configs[0]
    found = segment(demo, cfg.min_hold)
    segments = split_loops(demo.positions, demo.orientations, found, cfg.loop_margin) \
        if cfg.segmented and cfg.loop_margin > 0 else found
    structure = structure_for(cfg, demo.dim)
    plans, fitted, strayed = [segments] * len(configs), [None] * len(configs), [[] for _ in configs]
    todo, rounds = list(range(len(configs))), cfg.fidelity_splits if cfg.segmented and cfg.stable else 0
    for round_ in range(rounds + 1):
        groups = [([training_set(p, demo.dt, configs[i]) for p in pieces(demo, plans[i], cfg)], configs[i])
                  for i in todo]
        for i, (sets, _), result in zip(todo, groups, fit_many(groups, structure, progress)):
            fitted[i] = (sets, result, _fidelities(demo, plans[i], _policies(structure, sets, result), cfg))
        if round_ == rounds:
            break
        for i in list(todo):
            split = split_strayed(demo.positions, demo.orientations, plans[i], fitted[i][2], cfg.fidelity_tolerance,
                                  cfg.switch_radius)
            if len(split) == len(plans[i]):
                todo.remove(i)
                continue
            ends = {s.end for s in plans[i]}
            strayed[i] += [(t.end, f.max_deviation_m) for s, f in zip(plans[i], fitted[i][2])
                           for t in split if t.end not in ends and s.start < t.end < s.end]
            plans[i] = split
        if not todo:
            break
    seconds = time.perf_counter() - start
    return [_trained(demo, plan, sets, c, result, fidelities, seconds,
                     summary(demo, plan) + _splits(found, segments) + _strays(extra))
            for plan, (sets, result, fidelities), c, extra in zip(plans, fitted, configs, strayed)]


def _policies(structure: snds.Structure, sets, result: FitResult) -> list[Policy]:
    return [Policy(structure, {n: a[k:k + 1] for n, a in result.params.items()}, t.goal, t.length, t.duration)
            for k, t in enumerate(sets)]


def _fidelities(demo: Demo, segments: list[Segment], policies: list[Policy], cfg: TrainConfig) -> list[Fidelity]:
    starts = [s.start for s in segments] if cfg.segmented else [0]
    return [fidelity(p, part, demo.dt, cfg.switch_radius, start * demo.dt)
            for p, part, start in zip(policies, pieces(demo, segments, cfg), starts)]


def _trained(demo, segments, sets, cfg, result, fidelities, seconds, text) -> Trained:
    """Policies and certificates of one fitted cascade."""
    policies = _policies(structure_for(cfg, demo.dim), sets, result)
    certificates = [certify(p, part, cfg.certificate_points, cfg.certificate_starts, cfg.seed + k, demo.dt)
                    for k, (p, part) in enumerate(zip(policies, pieces(demo, segments, cfg)))]
    return Trained(cfg, demo, segments, policies, result, [t.waypoints for t in sets], certificates,
                   seconds, text, fidelity=fidelities)


def _splits(found: list[Segment], segments: list[Segment]) -> str:
    """What split_loops added, said in the segmentation summary."""
    gripper_ends = {s.end for s in found}
    extra = [s.end for s in segments if s.end not in gripper_ends]
    if not extra:
        return ""
    return (f"; extra subgoals at frames {extra}: the demo loops there, which no convex Lyapunov "
            "function can follow as a decreasing path (skills/loops.py)")


def _strays(extra: list[tuple[int, float]]) -> str:
    """What split_strayed added, said in the segmentation summary."""
    if not extra:
        return ""
    where = ", ".join(f"{frame} ({deviation * 100:.1f} cm)" for frame, deviation in extra)
    return (f"; extra subgoals at frames {where}: the flow trained first strayed that far from the demo "
            "there, so the segment was split and trained again (skills/loops.py)")


def manifest_of(t: Trained, name: str, version: int, demo_file: Path | None, demo_index: int,
                reading: dict | None = None) -> dict:
    """The manifest of `t`; `reading`: how the demo file was read (gripper sign, field map), kept
    so that the same demo can be read again the same way."""
    cfg = t.config
    segs = []
    for k, s in enumerate(t.segments):
        p = k if cfg.segmented else 0
        count = len(t.waypoints[p]) if cfg.segmented else int(np.sum(
            (t.waypoints[0] > s.start) & (t.waypoints[0] <= s.end)))
        segs.append({"start_frame": s.start, "end_frame": s.end, "frames": s.frames,
                     "subgoal": s.subgoal.tolist(),
                     "orientation": None if s.orientation is None else s.orientation.tolist(),
                     "gripper": s.gripper, "epsilon": cfg.switch_radius, "waypoints": count, "policy": p,
                     "held_width": held_width(t.demo, t.segments, k)})
    policies = []
    for k, p in enumerate(t.policies):
        policies.append({"goal": p.goal.tolist(), "length": p.length, "duration": p.duration,
                         "waypoints": len(t.waypoints[k]),
                         "final_loss": float(t.fit.final_loss[k]),
                         "final_velocity_loss": float(t.fit.final_velocity_loss[k]),
                         "final_rollout_loss": float(t.fit.final_rollout_loss[k]),
                         "loss_curve": [float(x) for x in t.fit.curve[:, k]],
                         "selection": {"restart": int(t.fit.restart[k]), "epoch": int(t.fit.epoch[k]),
                                       "tracking_error_m": float(t.fit.tracking[k]),
                                       "last_epoch_tracking_error_m": float(t.fit.candidates[-1, :, k].min())},
                         "certificate": t.certificates[k],
                         "fidelity": dict(t.fidelity[k].to_dict(), tolerance_m=cfg.fidelity_tolerance)})
    s = structure_for(cfg, t.demo.dim)
    return {
        "name": name, "version": version, "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "method": cfg.method, "dim": t.demo.dim,
        "structure": {"hidden": s.hidden, "stable": s.stable, "alpha": s.alpha, "eps": s.eps},
        "config": cfg.to_dict(),
        "demo": {"source": t.demo.source, "file": None if demo_file is None else str(demo_file),
                 "index": demo_index, "sha256": None if demo_file is None else sha256_file(demo_file),
                 "frames": t.demo.frames, "dt": t.demo.dt, "segmentation": t.summary, "reading": reading or {}},
        "training": {"seconds": t.seconds, "epochs": cfg.epochs},
        "segments": segs,
        "policies": policies,
    }


def save(t: Trained, store, name: str, demo_file=None, demo_index: int = 0, signing_key=None,
         reading: dict | None = None) -> Cascade:
    """Write a new version of `name` into `store` (signed with `signing_key`, an
    Ed25519PrivateKey, if given) and load it back (verified)."""
    demo_file = None if demo_file is None else Path(demo_file)

    def write(directory: Path, version: int):
        write_artifact(directory, manifest_of(t, name, version, demo_file, demo_index, reading), t.policies,
                       t.demo.positions, t.demo.gripper, signing_key)

    return load_cascade(publish(Path(store), name, write))

"""Training data from waypoints, and batched training of all policies of a cascade at once.

Training data (per segment, or per whole demo for the unsegmented baselines):
  1. AWE waypoints of the segment (tolerance eta); the polyline through the start frame and the
     waypoints, timed by the frames' own time stamps, is the denoised demonstration.
  2. It is resampled at `samples` uniform times from the segment's start to its subgoal. The
     target velocity at a sample is the slope of the polyline span that contains it (the last
     sample, the subgoal, has velocity 0). The rollout targets of a sample are the polyline's
     positions `horizon` sample-steps later (clamped at the subgoal, where the demo stays).
  3. Scaling: positions z = (x - g) / L with g the subgoal and L the largest distance of a
     segment frame from g (at least `min_length`); time s = t / T with T the segment duration.
     Velocities are dz/ds = xdot * T / L. Every segment thus spans about the unit ball and unit
     time, so one architecture and one learning rate serve all; the world-frame policy is
     xdot = (L / T) pi((x - g) / L).

Loss of policy k (the hybrid loss, paper Eq. 3):
  gamma * mean_j |pi(z_j) - v_j|^2 + (1 - gamma) * mean_{j,h} |z^pi_{j,h} - z^D_{j,h}|^2 / (h ds)^2
where z^pi_{j,h} is the h-step forward-Euler rollout (step ds = one sample) from z_j. Dividing
the position error by the elapsed time squared puts both terms in velocity units, so gamma
weighs like with like. The K policies share no weights; their losses are summed and optimised
together with Adam, every array carrying the policy index first (one numpy op serves all K).
"""

from dataclasses import dataclass

import numpy as np

from skills import snds
from skills.config import TrainConfig
from skills.errors import SkillError
from skills.waypoints import waypoints


class TrainingDiverged(SkillError):
    code = "TrainingDiverged"


@dataclass(frozen=True)
class TrainingSet:
    """One policy's data in its normalised coordinates."""

    goal: np.ndarray        # (d,) subgoal, world frame
    length: float           # L, metres
    duration: float         # T, seconds
    waypoints: np.ndarray   # waypoint frame indices within the piece
    z: np.ndarray           # (M, d) samples
    v: np.ndarray           # (M, d) target velocities dz/ds
    rollout: np.ndarray     # (M, H, d) positions 1..H sample-steps later


def training_set(positions: np.ndarray, dt: float, cfg: TrainConfig) -> TrainingSet:
    """The training data of one piece of demo (frames start..subgoal)."""
    goal = positions[-1]
    wp = waypoints(positions, cfg.eta)
    vertices = np.concatenate([[0], wp])
    t_v = vertices * dt
    p_v = positions[vertices]
    duration = max(t_v[-1], dt)
    length = max(float(np.max(np.linalg.norm(positions - goal, axis=1))), cfg.min_length)
    s = np.linspace(0.0, 1.0, cfg.samples)
    ds = s[1] - s[0]
    steps = s[:, None] + ds * np.arange(1, cfg.horizon + 1)[None, :]
    x = _polyline(t_v, p_v, s * duration)
    xr = _polyline(t_v, p_v, np.minimum(steps, 1.0) * duration)
    v = _slope(t_v, p_v, s * duration) * duration / length
    return TrainingSet(goal, length, duration, wp, (x - goal) / length, v, (xr - goal) / length)


def _polyline(t_v, p_v, t):
    return np.stack([np.interp(t, t_v, p_v[:, i]) for i in range(p_v.shape[1])], axis=-1)


def _slope(t_v, p_v, t):
    if len(t_v) < 2 or t_v[-1] <= t_v[0]:
        return np.zeros((len(t), p_v.shape[1]))
    span = np.clip(np.searchsorted(t_v, t, side="right") - 1, 0, len(t_v) - 2)
    slope = (p_v[span + 1] - p_v[span]) / (t_v[span + 1] - t_v[span])[:, None]
    slope[t >= t_v[-1]] = 0.0
    return slope


class _Flat:
    """Named parameter arrays that are views into one flat vector (for one-shot Adam)."""

    def __init__(self, shapes: dict):
        total = sum(int(np.prod(s)) for s in shapes.values())
        self.flat = np.zeros(total)
        self.views, offset = {}, 0
        for name, shape in shapes.items():
            size = int(np.prod(shape))
            self.views[name] = self.flat[offset:offset + size].reshape(shape)
            offset += size


@dataclass
class FitResult:
    params: dict               # name -> (K, ...) arrays
    final_loss: np.ndarray     # (K,) hybrid loss at the end
    final_velocity_loss: np.ndarray
    final_rollout_loss: np.ndarray
    curve: np.ndarray          # (checkpoints, K) loss every `epochs / 100` epochs


def fit(sets: list[TrainingSet], structure: snds.Structure, cfg: TrainConfig, progress=None) -> FitResult:
    """Train one policy per training set, all at once. `progress(epoch, losses)` is called
    every 1% of the epochs."""
    k = len(sets)
    z0 = np.stack([t.z for t in sets])[:, :, :]
    v = np.stack([t.v for t in sets])
    target = np.stack([t.rollout for t in sets])
    m, h = cfg.samples, cfg.horizon
    ds = 1.0 / (m - 1)
    weight_h = 1.0 / (ds * np.arange(1, h + 1)) ** 2
    wv, wr = cfg.gamma / m, (1.0 - cfg.gamma) / (m * h)
    rng = np.random.default_rng(cfg.seed)
    shapes = structure.param_shapes(k)
    params, grads = _Flat(shapes), _Flat(shapes)
    for name, value in snds.init_params(structure, k, rng).items():
        params.views[name][...] = value
    P, G = params.views, grads.views
    adam_m, adam_v = np.zeros_like(params.flat), np.zeros_like(params.flat)
    owner = np.concatenate([np.repeat(np.arange(k), int(np.prod(s[1:]))) for s in shapes.values()])
    every = max(cfg.epochs // 100, 1)
    curve = []
    for epoch in range(1, cfg.epochs + 1):
        grads.flat.fill(0.0)
        C = snds.constants(P, structure)
        GC = snds.new_constant_grads(C, structure)
        z, tapes, err = z0, [], []
        for step in range(h):
            pi, tape = snds.forward(P, C, structure, z, keep=True)
            if step == 0:
                dv = pi - v
            z = z + ds * pi
            tapes.append(tape)
            err.append(z - target[:, :, step])
        g_z = 2.0 * wr * weight_h[-1] * err[-1]
        for step in range(h - 1, -1, -1):
            g_pi = ds * g_z
            if step == 0:
                g_pi = g_pi + 2.0 * wv * dv
            g_z = g_z + snds.backward(P, C, structure, tapes[step], g_pi, G, GC)
            if step > 0:
                g_z = g_z + 2.0 * wr * weight_h[step - 1] * err[step - 1]
        snds.backward_constants(P, C, structure, GC, G)
        if epoch % every == 0 or epoch == cfg.epochs:
            lv = (dv * dv).sum(-1).mean(-1)
            lr_ = sum(w * (e * e).sum(-1).mean(-1) for w, e in zip(weight_h, err)) / h
            loss = cfg.gamma * lv + (1.0 - cfg.gamma) * lr_
            if not np.all(np.isfinite(loss)):
                raise TrainingDiverged(f"training diverged at epoch {epoch} (loss {loss}); "
                                       f"try a smaller lr than {cfg.lr}")
            curve.append(loss)
            if progress is not None:
                progress(epoch, loss)
        norms = np.sqrt(np.bincount(owner, grads.flat * grads.flat, minlength=k))
        scale = np.minimum(1.0, cfg.grad_clip / np.maximum(norms, 1e-12))
        _adam(params.flat, grads.flat * scale[owner], adam_m, adam_v, epoch, _lr(cfg, epoch))
    return FitResult({n: a.copy() for n, a in P.items()}, curve[-1], lv, lr_, np.array(curve))


def _lr(cfg: TrainConfig, epoch: int) -> float:
    cos = 0.5 * (1.0 + np.cos(np.pi * (epoch - 1) / max(cfg.epochs - 1, 1)))
    return cfg.lr_final + (cfg.lr - cfg.lr_final) * cos


def _adam(x, g, m, v, t, lr, b1=0.9, b2=0.999, eps=1e-8):
    m *= b1
    m += (1.0 - b1) * g
    v *= b2
    v += (1.0 - b2) * g * g
    x -= lr * (m / (1.0 - b1 ** t)) / (np.sqrt(v / (1.0 - b2 ** t)) + eps)

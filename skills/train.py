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

Two additions, both explained where they live: the tube (_tube: velocity-only points beside the
demo that pull back onto it, so a shoved arm rejoins the demo instead of cutting across), and
restarts with snapshot selection (fit, select_snapshot, skills/selection.py: the kept policy is
the one whose rollout tracks the demo, which the loss alone does not see).
"""

from dataclasses import dataclass, replace

import numpy as np

from skills import snds, snds_kernels
from skills.config import TrainConfig
from skills.errors import SkillError
from skills.selection import tracking_errors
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
    z: np.ndarray           # (M + A, d) samples: M on the demo, then A off it (the tube)
    v: np.ndarray           # (M + A, d) target velocities dz/ds
    rollout: np.ndarray     # (M + A, H, d) positions 1..H sample-steps later (tube rows unused)
    dt: float               # the demo's time step (s), the rate of the selection rollouts
    on_demo: int            # M

    @property
    def demo(self) -> np.ndarray:
        """(M, d) the samples on the demo (its denoised polyline), in time order."""
        return self.z[:self.on_demo]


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
    z, zr = (x - goal) / length, (xr - goal) / length
    if cfg.tube:
        zt, vt = _tube(z, v, cfg.tube_radius / length, cfg)
        z, v = np.concatenate([z, zt]), np.concatenate([v, vt])
        zr = np.concatenate([zr, np.zeros((len(zt),) + zr.shape[1:])])
    return TrainingSet(goal, length, duration, wp, z, v, zr, dt, cfg.samples)


def _tube(z: np.ndarray, v: np.ndarray, radius: float, cfg: TrainConfig):
    """Points off the demo, uniform in balls of `radius` (normalised) around its samples, each
    with the velocity of the nearest demo sample z_j plus a pull towards the demo *upstream* of
    it: v_j + gain (z_u - p), z_u the sample `tube_lookback` x |p - z_j| of arc length before z_j.

    Why: the demo alone says nothing about the flow beside it, and after a shove (the perturbed
    condition, ~10 cm) the stable flow went for the subgoal in a straight line, so the carried
    object met its fixture from the side. Pulled towards the nearest sample instead, a bottle
    shoved beside its rack slot went sideways at the slot's height and jammed its foot on the
    rack's wall; pulled upstream, the flow backs up along the way the demo came (here: up) and
    rejoins it there, then arrives as the demo does. The velocity term of the loss sees these
    points; the rollout term does not (their rollouts have no demo to follow)."""
    points, nearest = tube_points(z, radius, cfg)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(z, axis=0), axis=1))])
    behind = arc[nearest] - cfg.tube_lookback * np.linalg.norm(points - z[nearest], axis=1)
    upstream = np.maximum(np.searchsorted(arc, behind, side="right") - 1, 0)
    return points, v[nearest] + cfg.tube_gain * (z[upstream] - points)


def tube_points(z: np.ndarray, radius: float, cfg: TrainConfig) -> tuple[np.ndarray, np.ndarray]:
    """cfg.tube points uniform in balls of `radius` around random demo samples (seeded by
    cfg.seed), and the index of each one's nearest demo sample."""
    rng = np.random.default_rng([cfg.seed, 0x7b])
    n, d = cfg.tube, z.shape[1]
    direction = rng.normal(size=(n, d))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    points = z[rng.integers(0, len(z), n)] + direction * radius * rng.uniform(0, 1, (n, 1)) ** (1 / d)
    return points, np.argmin(np.linalg.norm(points[:, None] - z[None], axis=-1), axis=1)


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

    def __init__(self, shapes: dict, dtype=np.float64):
        total = sum(int(np.prod(s)) for s in shapes.values())
        self.flat = np.zeros(total, dtype)
        self.views, offset = {}, 0
        for name, shape in shapes.items():
            size = int(np.prod(shape))
            self.views[name] = self.flat[offset:offset + size].reshape(shape)
            offset += size


@dataclass
class FitResult:
    params: dict               # name -> (K, ...) float64 arrays
    final_loss: np.ndarray     # (K,) hybrid loss of the kept snapshot
    final_velocity_loss: np.ndarray
    final_rollout_loss: np.ndarray
    curve: np.ndarray          # (checkpoints, K) loss every `epochs / 100` epochs, of the kept restart
    tracking: np.ndarray       # (K,) the kept policies' tracking error (m, skills/selection.py)
    restart: np.ndarray        # (K,) which restart was kept
    epoch: np.ndarray          # (K,) at which epoch its snapshot was taken
    candidates: np.ndarray     # (snapshots, restarts, K) the tracking error of every snapshot (m)


def fit(sets: list[TrainingSet], structure: snds.Structure, cfg: TrainConfig, progress=None) -> FitResult:
    """Train one policy per training set, all at once; `progress(epoch, losses)` is called
    every 1% of the epochs.

    Every set is trained from cfg.restarts initialisations in the same batch (restarts x K rows);
    at `select_snapshots` evenly spaced epochs (the last included) each row is snapshotted with
    its loss and its tracking error; per set the kept policy is select_snapshot()'s choice."""
    return fit_many([(sets, cfg)], structure, progress)[0]


def fit_many(groups: list[tuple[list[TrainingSet], TrainConfig]], structure: snds.Structure,
             progress=None) -> list[FitResult]:
    """fit() for several cascades at once: groups of (training sets, settings) whose settings
    differ in the seed alone (an evaluation's training seeds). Each group gets what fit() would
    give it alone — its own initialisation from its seed, rows that never mix (per-row clipping,
    elementwise Adam) — in one batch, which costs ~1.8x one cascade for three (an epoch is
    bound by per-op overhead and tanh, not by the rows)."""
    cfg = groups[0][1]
    if any(replace(c, seed=cfg.seed) != cfg for _, c in groups):
        raise ValueError("fit_many: the groups' settings may differ in the seed only")
    rows, inits = [], []
    for sets, c in groups:
        inits.append((c.seed, len(sets) * c.restarts))
        rows += sets * c.restarts                       # restart-major: row = restart * k + set
    trainer = _Trainer(rows, structure, cfg, inits)
    ends = np.unique(np.linspace(0, cfg.epochs, cfg.select_snapshots + 1).round().astype(int)[1:])
    ends = ends[ends >= 1]                              # more snapshots than epochs: one per epoch
    snaps, tracking, losses, first = [], [], [], 1
    for end in ends:
        trainer.run(first, end, progress)
        first = end + 1
        snaps.append(({n: a.copy() for n, a in trainer.params.views.items()}, trainer.lv, trainer.lr_))
        in_float64 = {n: a.astype(np.float64) for n, a in trainer.params.views.items()}
        tracking.append(tracking_errors(in_float64, structure, rows, cfg.switch_radius))
        losses.append(cfg.gamma * trainer.lv + (1.0 - cfg.gamma) * trainer.lr_)
    tracking, losses, curve = np.array(tracking), np.array(losses), np.array(trainer.curve)
    results, start = [], 0
    for sets, _ in groups:
        rows_g = slice(start, start + len(sets) * cfg.restarts)
        start = rows_g.stop
        results.append(_kept(len(sets), cfg, ends, [({n: a[rows_g] for n, a in p.items()}, v[rows_g], x[rows_g])
                                                    for p, v, x in snaps],
                             tracking[:, rows_g], losses[:, rows_g], curve[:, rows_g]))
    return results


def _kept(k: int, cfg: TrainConfig, ends, snaps, tracking, losses, curve) -> FitResult:
    """One group's result from its rows of every snapshot."""
    r = cfg.restarts
    tracking = tracking.reshape(len(ends), r, k)
    snap, restart = select_snapshot(tracking, losses.reshape(len(ends), r, k), cfg.select_slack)
    row = restart * k + np.arange(k)

    def pick(per_snapshot):         # row `row[i]` of snapshot `snap[i]`, for every set i
        return np.stack([per_snapshot[s][j] for j, s in zip(row, snap)])

    params = {n: pick([p[n] for p, _, _ in snaps]).astype(np.float64) for n in snaps[0][0]}
    lv, lr_ = pick([v for _, v, _ in snaps]), pick([x for _, _, x in snaps])
    return FitResult(params, cfg.gamma * lv + (1.0 - cfg.gamma) * lr_, lv, lr_, curve[:, row],
                     tracking[snap, restart, np.arange(k)], restart, ends[snap], tracking)


def select_snapshot(tracking: np.ndarray, losses: np.ndarray, slack: float) -> tuple[np.ndarray, np.ndarray]:
    """Per set k, the (snapshot, restart) with the lowest loss among those whose tracking error
    is within `slack` of the best one's. Tracking decides the geometry (the loss cannot see a cut
    corner, skills/selection.py); among policies that track alike, the loss picks the best fit of
    the demo's velocities. tracking, losses: (snapshots, restarts, K)."""
    n, r, k = tracking.shape
    flat_t, flat_l = tracking.reshape(n * r, k), losses.reshape(n * r, k)
    ok = flat_t <= flat_t.min(axis=0) + slack
    best = np.argmin(np.where(ok, flat_l, np.inf), axis=0)
    return best // r, best % r


class _Trainer:
    """Adam on the hybrid loss of a bank of policies, one row per training set, run in pieces
    (run(first, last)) so that fit() can snapshot the rows in between; the losses of the last
    epoch of a piece are in lv (velocity term) and lr_ (rollout term).

    The forward and reverse passes are fused numba kernels in float32 (skills/snds_kernels.py),
    as torch trains by default; the kept policies are stored and run in float64."""

    DTYPE = snds_kernels.F32

    def __init__(self, sets: list[TrainingSet], structure: snds.Structure, cfg: TrainConfig,
                 inits: list[tuple[int, int]] | None = None):
        """`inits`: (seed, rows) per block of consecutive rows, each initialised as its seed
        alone would be; default: every row from cfg.seed."""
        self.structure, self.cfg = structure, cfg
        self.z0 = np.stack([t.z for t in sets]).astype(self.DTYPE)
        self.v = np.stack([t.v for t in sets]).astype(self.DTYPE)
        self.target = np.stack([t.rollout for t in sets]).astype(self.DTYPE)
        self.on_demo = sets[0].on_demo          # the rollout term covers the demo's samples only
        shapes = structure.param_shapes(len(sets))
        self.params, self.grads = _Flat(shapes, self.DTYPE), _Flat(shapes, self.DTYPE)
        blocks = [snds.init_params(structure, n, np.random.default_rng(seed))
                  for seed, n in (inits or [(cfg.seed, len(sets))])]
        for name, view in self.params.views.items():
            view[...] = np.concatenate([block[name] for block in blocks])
        self.m, self.s = _Flat(shapes, self.DTYPE), _Flat(shapes, self.DTYPE)  # Adam's moments
        self.curve: list[np.ndarray] = []
        self.k = len(sets)
        self.owner = np.concatenate([np.repeat(np.arange(self.k), int(np.prod(s[1:]))) for s in shapes.values()])
        stable_demo = structure.stable and cfg.demo_decrease_weight > 0
        self.decrease = _DemoDecrease(self.v, self.on_demo, structure, cfg) if stable_demo else None

    def run(self, first: int, last: int, progress=None) -> None:
        cfg, structure = self.cfg, self.structure
        m, h = cfg.samples, cfg.horizon
        ds = 1.0 / (m - 1)
        weight_h = (1.0 / (ds * np.arange(1, h + 1)) ** 2).astype(self.DTYPE)
        wv, wr = cfg.gamma / self.v.shape[1], (1.0 - cfg.gamma) / (m * h)
        P, G = self.params.views, self.grads.views
        v, on_demo = self.v, self.on_demo
        target = self.target[:, :on_demo]       # rollouts start from the demo's samples only
        every = max(cfg.epochs // 100, 1)
        for epoch in range(first, last + 1):
            self.grads.flat.fill(0.0)
            C = snds.constants(P, structure)
            GC = snds.new_constant_grads(C, structure)
            pi, tape = snds_kernels.forward(P, C, structure, self.z0)
            dv = pi - v
            z, tapes, err = self.z0[:, :on_demo], [tape], []
            for step in range(h):
                if step > 0:
                    pi, tape = snds_kernels.forward(P, C, structure, z)
                    tapes.append(tape)
                z = z + ds * pi[:, :on_demo]
                err.append(z - target[:, :, step])
            g_z = 2.0 * wr * weight_h[-1] * err[-1]
            for step in range(h - 1, 0, -1):
                g_z = g_z + snds_kernels.backward(P, C, structure, tapes[step], ds * g_z, G, GC)
                g_z = g_z + 2.0 * wr * weight_h[step - 1] * err[step - 1]
            g_pi = 2.0 * wv * dv
            g_pi[:, :on_demo] += ds * g_z
            extra = self.decrease(tapes[0]) if self.decrease is not None else (None, None)
            snds_kernels.backward(P, C, structure, tapes[0], g_pi, G, GC, *extra)
            snds.backward_constants(P, C, structure, GC, G)
            logged = epoch % every == 0 or epoch == cfg.epochs
            if logged or epoch == last:
                self.lv = (dv * dv).sum(-1).mean(-1)
                self.lr_ = sum(w * (e * e).sum(-1).sum(-1) for w, e in zip(weight_h, err)) / (m * h)
                loss = cfg.gamma * self.lv + (1.0 - cfg.gamma) * self.lr_
                if not np.all(np.isfinite(loss)):
                    raise TrainingDiverged(f"training diverged at epoch {epoch} (loss {loss}); "
                                           f"try a smaller lr than {cfg.lr}")
            if logged:
                self.curve.append(loss)
                if progress is not None:
                    progress(epoch, loss)
            norms = np.sqrt(np.bincount(self.owner, self.grads.flat * self.grads.flat, minlength=self.k))
            scale = np.minimum(1.0, cfg.grad_clip / np.maximum(norms, 1e-12))
            _adam(self.params.flat, self.grads.flat * scale[self.owner], self.m.flat, self.s.flat, epoch,
                  _lr(cfg, epoch))


class _DemoDecrease:
    """The demo-consistency term: weight * mean_j relu(grad V(z_j) . v_j + rate alpha V(z_j))^2
    / |grad V(z_j)|^2 over the demo's samples, the squared length of the correction the
    projection would make to the demo's own velocity (|grad V|^2 held constant in the gradient).

    Why: the velocity term reaches V only through the projection, so where the demo runs
    against V's slope the cheapest fit bends the flow, not V. This term shapes V itself so that
    the demo is a V-decreasing path (at `rate` times the guaranteed rate, so the projection stays
    off along it), and the nominal flow is free to follow the demo there. It moves no guarantee:
    V stays positive definite and the projection still enforces dV/dt <= -alpha V everywhere."""

    def __init__(self, v, on_demo: int, structure: snds.Structure, cfg: TrainConfig):
        self.v, self.on_demo = v[:, :on_demo], on_demo
        self.scale = 2.0 * cfg.demo_decrease_weight / on_demo
        self.rate = cfg.demo_decrease_rate * structure.alpha

    def __call__(self, tape: dict) -> tuple[np.ndarray, np.ndarray]:
        """Gradients in V and grad V at the points of `tape` (forward() at the training samples,
        the demo's first): the tube rows get none."""
        V, gV = tape["V"][:, :self.on_demo], tape["gV"][:, :self.on_demo]
        r = np.maximum(np.vecdot(gV, self.v) + self.rate * V, 0.0)
        g_q = self.scale * r / np.maximum(np.vecdot(gV, gV), snds.floor(gV))
        g_V, g_gV = np.zeros_like(tape["V"]), np.zeros_like(tape["gV"])
        g_V[:, :self.on_demo], g_gV[:, :self.on_demo] = self.rate * g_q, g_q[..., None] * self.v
        return g_V, g_gV


def _lr(cfg: TrainConfig, epoch: int) -> float:
    cos = 0.5 * (1.0 + np.cos(np.pi * (epoch - 1) / max(cfg.epochs - 1, 1)))
    return cfg.lr_final + (cfg.lr - cfg.lr_final) * cos


def _adam(x, g, m, v, t, lr, b1=0.9, b2=0.999, eps=1e-8):
    m *= b1
    m += (1.0 - b1) * g
    v *= b2
    v += (1.0 - b2) * g * g
    x -= lr * (m / (1.0 - b1 ** t)) / (np.sqrt(v / (1.0 - b2 ** t)) + eps)

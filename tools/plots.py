"""Plots of a stored cascade (matplotlib, Agg canvas, no display needed).

plot_rollouts:       the demo (blue), the subgoals (black crosses) and cascade rollouts (red)
                     from the demo start and from seeded perturbed starts, in the xy, xz and yz
                     projections (one xy panel for 2-D demos).
plot_segment_fields: per segment, the policy's streamlines on the plane through the subgoal
                     spanned by the two principal directions of the segment's demo frames (the
                     xy plane for 2-D), velocities projected into that plane, with contours of V
                     on the plane for stable policies.
"""

import textwrap
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from skills.cascade import Cascade
from skills.errors import InvalidArgument
from skills.files import whole
from skills.policy import Policy
from skills.rollout import rollout_cascade

DEMO, ROLLOUT, SUBGOAL, STREAM = "tab:blue", "tab:red", "black", "0.45"
PROJECTIONS = {2: [(0, 1)], 3: [(0, 1), (0, 2), (1, 2)]}
AXES = "xyz"
GRIPPER = {1.0: "close", -1.0: "open", 0.0: "none"}
PERTURBATION = 0.05      # perturbed starts: Gaussian, this share of the demo's extent per axis
GRID = 40                # streamplot grid points per side
MARGIN = 0.25            # field plots: share of the segment's extent added on every side
CONTOURS = 12
ASPECT = 0.6           # field plots: shortest side of the grid vs its longest


def new_figure(panels: int, size: float = 4.5) -> Figure:
    fig = Figure(figsize=(size * panels, size), dpi=100)
    FigureCanvasAgg(fig)
    return fig


def default_starts(cascade: Cascade, perturbed: int = 4, seed: int = 0) -> np.ndarray:
    """The demo's first frame and `perturbed` seeded Gaussian perturbations of it."""
    demo = cascade.demo_positions
    scale = PERTURBATION * np.maximum(np.ptp(demo, axis=0), 1e-6)
    noise = np.random.default_rng(seed).normal(0.0, 1.0, size=(perturbed, demo.shape[1])) * scale
    return np.vstack([demo[0], demo[0] + noise])


def plot_rollouts(cascade: Cascade, out_dir, starts: np.ndarray | None = None,
                  max_steps: int | None = None) -> list[Path]:
    """`rollouts.png`: demo, subgoals and cascade rollouts from `starts` (n, d) (default: the
    demo start and 4 seeded perturbed starts), forward Euler at the demo's dt."""
    dim = cascade.dim
    starts = default_starts(cascade) if starts is None else np.asarray(starts, dtype=np.float64)
    if starts.ndim != 2 or starts.shape[1] != dim:
        raise InvalidArgument(f"starts must have shape (n, {dim}), got {starts.shape}")
    dt = float(cascade.manifest["demo"]["dt"])
    longest = max(s.end_frame - s.start_frame + 1 for s in cascade.segments)
    steps = max_steps or 5 * longest
    rollouts = [rollout_cascade(cascade, x0, dt, steps) for x0 in starts]
    paths = [np.vstack(r.paths) for r in rollouts]
    subgoals = np.array([s.subgoal for s in cascade.segments])
    verdict = "all subgoals reached" if all(rollouts[0].reached) else "NOT all subgoals reached"
    title = (f"{cascade.method}: {len(cascade.segments)} segments, rollouts from "
             f"{len(starts)} starts (from the demo start: {verdict})")
    return [plot_paths(cascade.demo_positions, paths, subgoals, title, Path(out_dir) / "rollouts.png")]


def plot_paths(demo: np.ndarray | None, paths: list[np.ndarray], subgoals: np.ndarray, title: str, file: Path,
               label: str = "rollouts", faint: np.ndarray | None = None) -> Path:
    """Demo (blue, if any), subgoals (crosses) and paths (red, named `label`) in the xy/xz/yz
    projections (xy for 2-D); `faint`: the measured positions, thin and grey beside them."""
    projections = PROJECTIONS[(paths[0] if demo is None else demo).shape[1]]
    fig = new_figure(len(projections))
    for k, (i, j) in enumerate(projections):
        ax = fig.add_subplot(1, len(projections), k + 1)
        if faint is not None:
            ax.plot(faint[:, i], faint[:, j], color=STREAM, lw=0.5, alpha=0.6, label="measured")
        for n, path in enumerate(paths):
            ax.plot(path[:, i], path[:, j], color=ROLLOUT, lw=1.0, alpha=0.8,
                    label=label if n == 0 else None)
            ax.plot(path[0, i], path[0, j], "o", color=ROLLOUT, ms=3)
        if demo is not None:
            ax.plot(demo[:, i], demo[:, j], color=DEMO, lw=2.0, label="demo")
        ax.plot(subgoals[:, i], subgoals[:, j], "x", color=SUBGOAL, ms=9, mew=2, label="subgoals")
        ax.set_xlabel(f"{AXES[i]} (m)")
        ax.set_ylabel(f"{AXES[j]} (m)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    fig.axes[0].legend(loc="best", fontsize=8)
    suptitle(fig, title)
    fig.tight_layout()
    return _save(fig, file)


def plane_basis(frames: np.ndarray) -> np.ndarray:
    """(2, d) orthonormal rows: the xy axes for 2-D, else the two principal directions of
    `frames` (PCA; a degenerate segment falls back to the axes it spans least badly)."""
    dim = frames.shape[1]
    if dim == 2:
        return np.eye(2)
    centred = frames - frames.mean(axis=0)
    _, _, vt = np.linalg.svd(centred if len(frames) > 1 else np.eye(dim), full_matrices=True)
    return vt[:2]


def field_grid(origin: np.ndarray, basis: np.ndarray, lo, hi, n: int = GRID):
    """Plane coordinates U, W (n, n) over [lo, hi] and the world points X (n*n, d) there."""
    u = np.linspace(lo[0], hi[0], n)
    w = np.linspace(lo[1], hi[1], n)
    U, W = np.meshgrid(u, w)
    X = origin + U.reshape(-1, 1) * basis[0] + W.reshape(-1, 1) * basis[1]
    return U, W, X


def draw_field(ax, policy: Policy, origin: np.ndarray, basis: np.ndarray, lo, hi,
               contours: bool = True) -> None:
    """Streamlines of `policy` projected into the plane origin + span(basis) over the plane
    box [lo, hi], and (stable policies, contours=True) contours of V on that plane."""
    U, W, X = field_grid(origin, basis, lo, hi)
    vel = policy.velocity(X) @ basis.T
    ax.streamplot(U, W, vel[:, 0].reshape(U.shape), vel[:, 1].reshape(U.shape), color=STREAM,
                  density=1.2, linewidth=0.7, arrowsize=0.8)
    if contours and policy.stable:
        V = policy.lyapunov(X).reshape(U.shape)
        levels = np.unique(np.quantile(V, np.linspace(0.02, 0.98, CONTOURS)))
        if len(levels) > 1:
            ax.contour(U, W, V, levels=levels, cmap="viridis", linewidths=0.8, alpha=0.8)


def plane_box(points: np.ndarray, margin: float = MARGIN) -> tuple[np.ndarray, np.ndarray]:
    """The bounding box of 2-D `points` grown by `margin` of its longest side on every side,
    its shorter side widened to at least ASPECT of the longer (a straight segment still gets
    a 2-D field)."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    pad = margin * max(float(np.max(hi - lo)), 1e-6)
    lo, hi = lo - pad, hi + pad
    half = 0.5 * np.maximum(hi - lo, ASPECT * np.max(hi - lo))
    centre = 0.5 * (lo + hi)
    return centre - half, centre + half


def plot_segment_fields(cascade: Cascade, out_dir) -> list[Path]:
    """`segment_<k>_field.png` per segment (see the module docstring)."""
    paths = []
    for k, seg in enumerate(cascade.segments):
        frames = cascade.demo_positions[seg.start_frame:seg.end_frame + 1]
        basis = plane_basis(frames)
        projected = (frames - seg.subgoal) @ basis.T
        lo, hi = plane_box(np.vstack([projected, np.zeros((1, 2))]))
        fig = new_figure(1, size=6.0)
        ax = fig.add_subplot(1, 1, 1)
        draw_field(ax, seg.policy, seg.subgoal, basis, lo, hi)
        ax.plot(projected[:, 0], projected[:, 1], color=DEMO, lw=2.0, label="demo frames")
        ax.plot(0.0, 0.0, "x", color=SUBGOAL, ms=10, mew=2, label="subgoal")
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        labels = ("x (m)", "y (m)") if cascade.dim == 2 else ("principal direction 1 (m)",
                                                             "principal direction 2 (m)")
        ax.set_xlabel(labels[0])
        ax.set_ylabel(labels[1])
        ax.legend(loc="best", fontsize=8)
        what = "contours of V" if seg.policy.stable else "behaviour cloning: no V, no contours"
        ax.set_title(f"{cascade.method}: segment {k}, gripper {GRIPPER.get(seg.gripper, seg.gripper)}"
                     f"\nstreamlines of the policy ({what})", fontsize=10)
        fig.tight_layout()
        paths.append(_save(fig, Path(out_dir) / f"segment_{k}_field.png"))
    return paths


def suptitle(fig: Figure, title: str) -> None:
    """The figure's title, wrapped to its width: an abort reason is long, and its end says why."""
    width_px = fig.get_figwidth() * fig.dpi
    fig.suptitle(textwrap.fill(title, max(40, int(width_px / 10))), fontsize=11)


def _save(fig: Figure, path: Path) -> Path:
    """Written whole or not at all: a Ctrl-C half way left a truncated PNG under its name."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with whole(path) as partial:
        fig.savefig(partial)
    return path

"""The stability certificate computed at train time and stored in the manifest.

The box: the axis-aligned bounding box of the segment's demo frames (subgoal included),
grown on every side by half its extent along that axis, and by at least 5 cm.
On `points` uniform samples in the box:
  * max_decrease_violation: max of dV/dt + alpha V (normalised time, per segment duration);
    the projection makes it <= 0, so anything above `tolerance` (float round-off) fails;
  * min_lyapunov_away: min of V over samples farther than 1 mm from the subgoal (must be > 0).
From `starts` uniform starts in the box, rollouts of the continuous-time system for up to 100
segment durations: converged_fraction = share ending within 1 mm of the subgoal. The integrator
is forward Euler with a per-start step (at most 1/200 of the duration) that is halved whenever a
step would not decrease V, the quantity the continuous flow must decrease: this follows the
flow faithfully through stiff regions instead of certifying the integrator. Plain behaviour
cloning has no V and rolls out at the fixed step.
Separately, control_rate_converged_fraction rolls out at the fixed step dt (the demo's own
time step, the rate the executor runs at), with no adaptation: it shows whether a controller
at that rate reaches the subgoal, which the continuous-time guarantee alone does not promise.
"""

import numpy as np

from skills import snds
from skills.policy import Policy

CONVERGED_M = 1e-3
STEP = 1.0 / 200
MAX_DURATIONS = 100
MAX_STEPS = 40_000


def certificate_box(positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = positions.min(axis=0), positions.max(axis=0)
    margin = np.maximum(0.5 * (hi - lo), 0.05)
    return lo - margin, hi + margin


def certify(policy: Policy, positions: np.ndarray, points: int, starts: int, seed: int, dt: float) -> dict:
    rng = np.random.default_rng(seed)
    lo, hi = certificate_box(positions)
    cert = {"box_low": lo.tolist(), "box_high": hi.tolist(), "points": points, "starts": starts}
    if policy.stable:
        X = rng.uniform(lo, hi, size=(points, policy.dim))
        V, dV = policy.decrease(X)
        bound = dV + policy.structure.alpha * V
        away = np.linalg.norm(X - policy.goal, axis=1) > CONVERGED_M
        tolerance = 1e-9 * max(1.0, float(np.max(np.abs(dV))))
        cert.update(max_decrease_violation=float(bound.max()), tolerance=tolerance,
                    min_lyapunov_away=float(V[away].min()))
    begin = rng.uniform(lo, hi, size=(starts, policy.dim))
    final, seconds = flow_distances(policy, begin, adaptive=True)
    converged = final <= CONVERGED_M
    fixed, _ = flow_distances(policy, begin, adaptive=False, step=dt / policy.duration)
    cert.update(converged_fraction=float(converged.mean()), max_final_distance=float(final.max()),
                median_time_to_converge=float(np.median(seconds[converged])) if converged.any() else None,
                control_rate_converged_fraction=float(np.mean(fixed <= CONVERGED_M)), control_dt=dt)
    return cert


def passed(cert: dict, stable: bool) -> bool:
    """What `cascade skills verify` and the training summary call a valid certificate."""
    if not stable:
        return True
    return (cert["max_decrease_violation"] <= cert["tolerance"] and cert["min_lyapunov_away"] > 0.0
            and cert["converged_fraction"] == 1.0)


def flow_distances(policy: Policy, starts: np.ndarray, adaptive: bool, step: float = STEP):
    """Final distance to the goal (m) of each rollout, and the time (s) at which it first came
    within 1 mm (the end of the run if it never did)."""
    P, C, s = policy.params, policy.constants, policy.structure
    z = policy.normalise(starts)
    adaptive = adaptive and s.stable
    h = np.full((1, len(starts), 1), min(step, STEP) if adaptive else step)
    radius = CONVERGED_M / policy.length
    t = np.zeros(len(starts))
    first = np.full(len(starts), np.nan)
    V = snds.lyapunov(P, C, s, z)[0] if adaptive else None
    for i in range(MAX_STEPS):
        z_new = z + h * snds.forward(P, C, s, z)
        if adaptive:
            V_new = snds.lyapunov(P, C, s, z_new)[0]
            ok = V_new <= V
            z = np.where(ok[..., None], z_new, z)
            V = np.where(ok, V_new, V)
            t += np.where(ok[0], h[0, :, 0], 0.0)
            h = np.where(ok[..., None], np.minimum(h * 1.5, STEP), h * 0.5)
        else:
            z, t = z_new, t + h[0, :, 0]
        if i % 25 == 0:
            inside = np.linalg.norm(z[0], axis=1) <= radius
            first[np.isnan(first) & inside] = t[np.isnan(first) & inside]
            if inside.all() or np.all(t >= MAX_DURATIONS):
                break
    final = np.linalg.norm(z[0], axis=1) * policy.length
    first[np.isnan(first)] = t[np.isnan(first)]
    return final, first * policy.duration

"""The stability certificate computed at train time and stored in the manifest.

The box: the axis-aligned bounding box of the segment's demo frames (subgoal included),
grown on every side by half its extent along that axis, and by at least 5 cm.
On `points` uniform samples in the box:
  * max_decrease_violation: max of dV/dt + alpha V (normalised time, per segment duration);
    the projection makes it <= 0, so anything above `tolerance` (float round-off) fails;
  * min_lyapunov_away: min of V over samples farther than 1 mm from the subgoal (must be > 0).
From `starts` uniform starts in the box, rollouts of the continuous-time system for up to 100
segment durations (or until it comes to rest, or, for plain BC, escapes beyond ESCAPED):
converged_fraction = share ending within 1 mm of the subgoal. The integrator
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
SETTLED = 1e-12                # normalised units a step: a fixed-step rollout has come to rest
ESCAPED = 10.0                 # segment lengths from the subgoal (5x the box's reach): a tanh
                               # network is in its saturated, constant far field there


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
    within 1 mm (the end of its run if it never did). adaptive: the V-guarded integration of a
    stable policy (a plain BC policy has no V and always takes fixed steps)."""
    P, C, s = policy.params, policy.constants, policy.structure
    z = policy.normalise(starts)[0]
    radius = CONVERGED_M / policy.length
    if adaptive and s.stable:
        final, first = _guarded_distances(policy, z, radius)
    else:
        steps = min(MAX_STEPS, int(np.ceil(MAX_DURATIONS / step)))
        final, first = fixed_step_distances(lambda x: snds.forward(P, C, s, x[None])[0], z, step, steps, radius,
                                            escaped=np.inf if s.stable else ESCAPED)
    return final * policy.length, first * policy.duration


def fixed_step_distances(velocity, z: np.ndarray, step: float, steps: int, radius: float,
                         escaped: float = np.inf):
    """Forward Euler at a fixed step from each start z (N, d), in coordinates centred on the
    goal: the final distances |z| and the times at which each first came within `radius`.
    `velocity` maps (n, d) positions to velocities in units of z per unit time; any field will
    do (tools/lasa_reference.py rolls out the authors' SNDS with it). Only the rollouts still
    running are stepped: one stops at the step budget, where it has come to rest (moving
    less than SETTLED a step) or where it is farther than `escaped` (a plain BC flow often
    leaves a few starts circling or drifting for the whole run)."""
    z = np.array(z, dtype=np.float64)
    t = np.zeros(len(z))
    first = np.full(len(z), np.nan)
    run = np.arange(len(z))
    for i in range(steps):
        move = step * velocity(z[run])
        z[run] += move
        t[run] += step
        if i % 25 == 0:
            distance = np.linalg.norm(z[run], axis=1)
            new = np.isnan(first[run]) & (distance <= radius)
            first[run[new]] = t[run[new]]
            going = (np.abs(move).max(-1) > SETTLED) & (distance < escaped)
            if np.all(np.linalg.norm(z, axis=1) <= radius) or not going.any():
                break
            run = run[going]
    first[np.isnan(first)] = t[np.isnan(first)]
    return np.linalg.norm(z, axis=1), first


def _guarded_distances(policy: Policy, z: np.ndarray, radius: float):
    """The certificate's integration of a stable policy in normalised coordinates: forward
    Euler with a per-start step, halved whenever it would not decrease V and grown by 1.5
    (up to STEP) when it does; each rollout stops at MAX_DURATIONS."""
    P, C, s = policy.params, policy.constants, policy.structure
    z = z[None].copy()
    h = np.full((1, z.shape[1], 1), STEP)
    t = np.zeros(z.shape[1])
    first = np.full(z.shape[1], np.nan)
    V = snds.lyapunov(P, C, s, z)[0]
    run = np.arange(z.shape[1])
    for i in range(MAX_STEPS):
        zr = z[:, run]
        z_new = zr + h[:, run] * snds.forward(P, C, s, zr)
        V_new = snds.lyapunov(P, C, s, z_new)[0]
        ok = V_new <= V[:, run]
        z[:, run] = np.where(ok[..., None], z_new, zr)
        V[:, run] = np.where(ok, V_new, V[:, run])
        t[run] += np.where(ok[0], h[0, run, 0], 0.0)
        h[:, run] = np.where(ok[..., None], np.minimum(h[:, run] * 1.5, STEP), h[:, run] * 0.5)
        if i % 25 == 0:
            new = np.isnan(first[run]) & (np.linalg.norm(z[0, run], axis=1) <= radius)
            first[run[new]] = t[run[new]]
            going = t[run] < MAX_DURATIONS
            if np.all(np.linalg.norm(z[0], axis=1) <= radius) or not going.any():
                break
            run = run[going]
    first[np.isnan(first)] = t[np.isnan(first)]
    return np.linalg.norm(z[0], axis=1), first

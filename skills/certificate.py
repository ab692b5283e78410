"""The stability certificate computed at train time and stored in the manifest.

The box: the axis-aligned bounding box of the segment's demo frames (subgoal included),
grown on every side by half its extent along that axis, and by at least 5 cm.
On `points` uniform samples in the box:
  * max_decrease_violation: max of dV/dt + alpha V (normalised time, per segment duration);
    the projection makes it <= 0, so anything above `tolerance` (float round-off) fails;
  * min_lyapunov_away: min of V over samples farther than 1 mm from the subgoal (must be > 0).
From `starts` uniform starts in the box, forward-Euler rollouts (step 1/200 of the segment
duration, up to 100 durations): converged_fraction = share ending within 1 mm of the subgoal.
"""

import numpy as np

from skills import snds
from skills.policy import Policy

CONVERGED_M = 1e-3
STEP = 1.0 / 200
MAX_DURATIONS = 100


def certificate_box(positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = positions.min(axis=0), positions.max(axis=0)
    margin = np.maximum(0.5 * (hi - lo), 0.05)
    return lo - margin, hi + margin


def certify(policy: Policy, positions: np.ndarray, points: int, starts: int, seed: int) -> dict:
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
    final, steps = rollout_distances(policy, rng.uniform(lo, hi, size=(starts, policy.dim)))
    converged = final <= CONVERGED_M
    cert.update(converged_fraction=float(converged.mean()), max_final_distance=float(final.max()),
                median_time_to_converge=float(np.median(steps[converged]) * STEP * policy.duration)
                if converged.any() else None)
    return cert


def passed(cert: dict, stable: bool) -> bool:
    """What `cascade skills verify` and the training summary call a valid certificate."""
    if not stable:
        return True
    return (cert["max_decrease_violation"] <= cert["tolerance"] and cert["min_lyapunov_away"] > 0.0
            and cert["converged_fraction"] == 1.0)


def rollout_distances(policy: Policy, starts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Final distance to the goal (m) of each rollout and the step at which it first got within
    1 mm (or the last step)."""
    z = policy.normalise(starts)
    radius = CONVERGED_M / policy.length
    first = np.full(len(starts), -1)
    for step in range(int(MAX_DURATIONS / STEP)):
        z = z + STEP * snds.forward(policy.params, policy.constants, policy.structure, z)
        if step % 50 == 0:
            inside = np.linalg.norm(z[0], axis=1) <= radius
            first[(first < 0) & inside] = step
            if inside.all():
                break
    final = np.linalg.norm(z[0], axis=1) * policy.length
    first[first < 0] = step
    return final, first

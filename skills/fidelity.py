"""Demo fidelity: how far each learned flow strays from the demonstration it was trained on, in
metres and in the world frame, so that a user can see where a policy cuts a corner before it
runs on a robot.

The flow is rolled out as the executor runs it: forward Euler at the demo's time step from the
piece's first frame, for at most ROLLOUT_DURATIONS piece durations (the horizon of the model
selection's score, skills/selection.py), stopping where the executor would switch (within the
switch radius of the subgoal, the piece's last frame). The deviation is symmetric: the farthest
rollout point from the demo's polyline, and the farthest demo frame from the rollout's path.
Once the rollout has reached the switch ball, the demo frames inside it are left out of the
second term: the executor switches at the ball's edge, so no rollout ever follows the demo in
there, and counting them would charge a perfect policy the switch radius.

The model selection scores the same rollout in normalised coordinates, with an overshoot term
and a penalty for not arriving, to rank snapshots; this is the plain geometric report of the
policy that was kept. Pure numpy: it works for any policy with the world-frame `velocity(X)`
and `goal` of skills/policy.py, trained just now or loaded from the store.
"""

from dataclasses import asdict, dataclass, fields

import numpy as np

from skills import polyline
from skills.errors import InvalidArgument
from skills.rollout import rollout
from skills.selection import ROLLOUT_DURATIONS


@dataclass(frozen=True)
class Fidelity:
    """One policy's rollout against its demo piece (metres, seconds)."""

    max_deviation_m: float     # the symmetric largest deviation (module docstring)
    mean_deviation_m: float    # mean of the two directions' mean distances
    at: tuple                  # (d,) the point on the demo nearest the largest deviation
    at_time_s: float           # demo time at `at` (from the demo's start when given start_time)
    at_fraction: float         # the same as a fraction of the piece's duration, 0..1
    reached: bool              # whether the rollout got within the switch radius of the subgoal
    final_distance_m: float    # distance from the subgoal where the rollout stopped

    def within(self, tolerance: float) -> bool:
        """Whether this policy may be published under `tolerance` (m): it arrives, and never
        strays farther than that from its demo."""
        return self.reached and self.max_deviation_m <= tolerance

    def to_dict(self) -> dict:
        return dict(asdict(self), at=list(self.at))

    @classmethod
    def from_dict(cls, record: dict) -> "Fidelity":
        """From a manifest's `policies[k]["fidelity"]` (extra keys such as `tolerance_m` ignored)."""
        values = {f.name: record[f.name] for f in fields(cls)}
        return cls(**dict(values, at=tuple(values["at"])))


def fidelity(policy, positions, dt: float, switch_radius: float, start_time: float = 0.0) -> Fidelity:
    """The fidelity of `policy` to the demo piece `positions` (N, d), frames `dt` apart, whose
    first frame is at `start_time` in the demo; the piece's last frame is the subgoal, the
    policy's `goal`."""
    demo = np.asarray(positions, dtype=np.float64)
    if demo.ndim != 2 or len(demo) < 2 or not np.all(np.isfinite(demo)):
        raise InvalidArgument(f"positions must be finite with shape (N >= 2, d), got {demo.shape}")
    for name, value in (("dt", dt), ("switch_radius", switch_radius)):
        if not (np.isfinite(value) and value > 0):
            raise InvalidArgument(f"{name} must be a positive finite number, got {value!r}")
    subgoal = demo[-1]
    goal = np.asarray(policy.goal, dtype=np.float64)
    if goal.shape != subgoal.shape or np.linalg.norm(goal - subgoal) > 1e-9:
        # a policy's equilibrium is its piece's last frame: anything else is the wrong piece
        raise InvalidArgument(f"the policy's goal {goal.tolist()} is not the piece's last frame {subgoal.tolist()}")
    path = _rollout(policy, demo[0], dt, int(np.ceil(ROLLOUT_DURATIONS * (len(demo) - 1))), switch_radius)
    final = float(np.linalg.norm(path[-1] - subgoal))
    reached = final <= switch_radius

    # rollout points against the demo polyline; demo frames against the rollout path
    away, where = (a[0] for a in polyline.nearest(path[None], demo[None]))
    compared = np.linalg.norm(demo - subgoal, axis=1) > switch_radius if reached else np.ones(len(demo), bool)
    missed = polyline.distance(demo[None], path[None])[0] * compared

    worst_away, worst_missed = int(away.argmax()), int(missed.argmax())
    if away[worst_away] >= missed[worst_missed]:
        deviation, frame = away[worst_away], where[worst_away]
    else:
        deviation, frame = missed[worst_missed], float(worst_missed)
    mean = 0.5 * (away.mean() + (missed[compared].mean() if compared.any() else 0.0))
    return Fidelity(max_deviation_m=float(deviation), mean_deviation_m=float(mean),
                    at=tuple(float(c) for c in polyline.point_at(demo, frame)),
                    at_time_s=float(start_time + frame * dt), at_fraction=float(frame / (len(demo) - 1)),
                    reached=bool(reached), final_distance_m=final)


def cascade_fidelity(cascade) -> list[Fidelity]:
    """Per policy of a stored cascade, its fidelity to the frames of the segments it drives
    (one segment, or the whole demo for an unsegmented method)."""
    dt = float(cascade.manifest["demo"]["dt"])
    out = []
    for k, policy in enumerate(cascade.policies):
        driven = [s for s in cascade.segments if s.policy_index == k]
        first, last = driven[0].start_frame, driven[-1].end_frame
        out.append(fidelity(policy, cascade.demo_positions[first:last + 1], dt, driven[-1].epsilon, first * dt))
    return out


def _rollout(policy, start: np.ndarray, dt: float, steps: int, radius: float) -> np.ndarray:
    """The executor's path from `start`: nothing to run when it starts inside the switch ball."""
    if np.linalg.norm(start - policy.goal) <= radius:
        return start[None].copy()
    return rollout(policy, start, dt, steps, radius)

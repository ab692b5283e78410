"""Whether a stable policy is diverging, from the Lyapunov value V of the position estimate.

The tube and the projection guarantee dV/dt <= -alpha V for the flow, yet V of the estimate
may rise for a while without anything being wrong: sensor noise moves the estimate, and a shove
moves the arm (V jumps, then the flow brings it down). So V is compared only from the start to
the end of windows of `window_s`, against a margin of `sigmas` x the noise of that difference
(|grad V| x the standard deviation of the estimate, for two estimates), and the policy counts as
diverging when V rose beyond it in `windows` consecutive windows. A shove of 0.5 s (the
evaluator's, 10 or 20 cm) raises V in at most two windows of 0.5 s; the default asks for four.
V is evaluated once a window, so the test costs ~30 µs every window_s, nothing in between.
"""

import math
from dataclasses import dataclass

import numpy as np

from skills import snds
from skills.errors import InvalidArgument
from skills.policy import Policy


@dataclass(frozen=True)
class Divergence:
    """The test's settings; 0 windows: never diverging."""

    window_s: float = 0.5
    windows: int = 4
    sigmas: float = 3.0

    def __post_init__(self):
        if not (math.isfinite(self.window_s) and self.window_s > 0 and self.windows >= 0
                and math.isfinite(self.sigmas) and self.sigmas >= 0):
            raise InvalidArgument(f"divergence: need window_s > 0, windows >= 0, sigmas >= 0; got {self}")


@dataclass(frozen=True)
class Watch:
    """The current window."""

    t: float          # when it began
    value: float      # V of the estimate then
    slope: float      # |grad V| there (1/m)
    rising: int       # consecutive windows before it in which V rose beyond the noise


def watch(cfg: Divergence, current: Watch | None, policy: Policy, x: np.ndarray, variance: float,
          t: float) -> tuple[Watch | None, str]:
    """The window at robot time t, with the estimate x (per-axis variance `variance`) of a
    segment driven by the stable `policy`; and a reason when the policy is diverging.
    `current` None: the segment has just begun (its first window starts now)."""
    if current is not None and t - current.t < cfg.window_s:
        return current, ""
    V, grad = snds.lyapunov(policy.params, policy.constants, policy.structure, policy.normalise(x[None]))
    value, slope = float(V[0, 0]), math.hypot(*grad[0, 0].tolist()) / policy.length
    if current is None:
        return Watch(t, value, slope, 0), ""
    margin = cfg.sigmas * max(slope, current.slope) * math.sqrt(2.0 * variance)
    rising = current.rising + 1 if value - current.value > margin else 0
    if rising < cfg.windows:
        return Watch(t, value, slope, rising), ""
    return Watch(t, value, slope, rising), (
        f"V rose in each of the last {rising} windows of {cfg.window_s:g} s by more than the sensor noise "
        f"explains ({margin:.3g}); in the last from {current.value:.4g} to {value:.4g}")

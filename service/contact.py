"""Whether the hand has arrived at a gripper subgoal by contact: what it carries rests on its support.

The executor switches at |x_hat - g| <= eps. An object that sits lower in the hand than it did in
the demonstration (it slid in the grasp after a shove, or was grasped a little off) meets its
support with the hand still short of g; the flow, which knows nothing of the object, keeps
pressing, and the segment times out with the object where it should be released. So near a
subgoal with a gripper action (within `radius_factor` x its eps), a hand that is held back counts
as arrived: over a window of `window_s`, it moved less than `ratio` of the way its policy asked.

Both are vector sums over the window, so noise on the position, which scatters the asked
direction tick by tick, cancels in both alike: the moved way is the joint encoders' J(q) qd (no
position sensor in it), the asked way the policy's velocity at the estimate. Asked ways shorter
than `min_asked` (a hand at rest at its equilibrium) say nothing either way and never count.
On the development scenes (5 tasks x 6 scenes, noisy and perturbed, 145 windows within the
radius) the median ratio was 0.77; the 6 windows below 0.25 were hands that truly moved 0.1-1.4
mm while asked for 0.7-6.3 mm, i.e. pressed against something. The settings are the first
tried (measured against the executor without the test: BENCHMARKS.md, "Arrival by contact").
"""

import math
from dataclasses import dataclass

from skills.errors import InvalidArgument


@dataclass(frozen=True)
class Contact:
    """The test's settings; radius_factor 0: arrival only within eps, as the paper switches."""

    radius_factor: float = 3.0    # x the subgoal's eps: how near a held-back hand counts as arrived
    window_s: float = 0.5
    ratio: float = 0.25           # moved / asked below which the hand is held back
    min_asked: float = 5e-4       # m over a window

    def __post_init__(self):
        values = (self.radius_factor, self.window_s, self.ratio, self.min_asked)
        if not (all(math.isfinite(v) for v in values) and self.radius_factor >= 0 and self.window_s > 0
                and 0 < self.ratio < 1 and self.min_asked > 0):
            raise InvalidArgument(f"contact: need radius_factor >= 0, window_s > 0, 0 < ratio < 1, "
                                  f"min_asked > 0; got {self}")


@dataclass(frozen=True)
class Window:
    """The way moved and the way asked since `t` (m, world frame)."""

    t: float
    moved: tuple[float, float, float]
    asked: tuple[float, float, float]


def held_back(cfg: Contact, current: Window | None, moved, asked, dt: float, t: float) -> tuple[Window, bool]:
    """The window at robot time t after a period dt in which the hand moved at `moved` (m/s,
    J qd) and its policy asked for `asked` (m/s), and whether the hand is held back. A window
    ends after window_s; the next begins where it ended. `current` None: the hand has just come
    within the radius."""
    if current is None:
        current = Window(t, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    (m0, m1, m2), (a0, a1, a2) = current.moved, current.asked
    (v0, v1, v2), (w0, w1, w2) = moved, asked
    window = Window(current.t, (m0 + v0 * dt, m1 + v1 * dt, m2 + v2 * dt), (a0 + w0 * dt, a1 + w1 * dt, a2 + w2 * dt))
    if t - window.t < cfg.window_s:
        return window, False
    way = math.hypot(*window.asked)
    held = way >= cfg.min_asked and math.hypot(*window.moved) < cfg.ratio * way
    return Window(t, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), held


def arrived_short(subgoal, epsilon: float, estimate) -> float:
    """At the tick a segment began gripping: how far (m) its estimate was from `subgoal` when that
    was beyond `epsilon`, i.e. the hand arrived by contact; 0.0 when it arrived within epsilon.
    The evaluator counts such arrivals and the service logs them, so neither passes for the
    paper's switch."""
    distance = math.dist(list(estimate), list(subgoal))
    return distance if distance > epsilon else 0.0

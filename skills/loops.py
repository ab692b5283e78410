"""Extra subgoals where a demo segment cannot be a V-decreasing path, or was not followed.

V is convex (skills/snds.py), so its sublevel sets are convex and nested: a path along which V
decreases has every point on the boundary of a convex set that holds all of the path after it.
A point deep inside the convex hull of the rest of its segment (a loop, a back-and-forth) can
therefore not be passed with V decreasing, by any weights; the projection would bend the flow
there, away from the demo. Such a segment is split at extra subgoals (gripper action 0: the
executor passes them without stopping) so that every piece is hull-monotone: no point lies
deeper than `margin` inside the hull of the points after it.

The test is a necessary condition for a V-decreasing path, not a sufficient one: V's roundness
bound and decay rate can still bend a path it allows (a demo that swings out before it turns in
to its subgoal). So after training, `split_strayed` splits each segment whose flow strayed beyond
the fidelity tolerance (skills/fidelity.py) at the demo frame where it strayed most, and the
pieces are trained again (skills/learn.py): a piece ending at that frame approaches it, and so
does the piece after it.
"""

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from skills.segment import Segment

POINTS = 40          # a piece is checked on this many frames at most, evenly spaced, its last kept
END_SHARE = 0.1      # split_strayed: each part keeps at least this share of its segment's frames


def hull_depth(point: np.ndarray, later: np.ndarray, flat: float) -> float:
    """How far `point` lies inside the convex hull of `later` (negative: outside), measured in
    the span of `later`: a flat loop (a circle in a plane) encloses its start as surely as a
    round one, though its 3-D hull has no inside. Directions along which `later` extends less
    than `flat` do not count as span; a point farther than `flat` off the span is outside."""
    centre = later.mean(axis=0)
    _, _, axes = np.linalg.svd(later - centre, full_matrices=False)
    coords = (later - centre) @ axes.T
    span = np.ptp(coords, axis=0) > flat
    offset = (point - centre) @ axes.T
    off = float(np.linalg.norm(offset[~span])) if (~span).any() else 0.0
    if off > flat or not span.any():
        return -max(off, flat)
    inside, p = coords[:, span], offset[span]
    if inside.shape[1] == 1:
        return float(min(p[0] - inside.min(), inside.max() - p[0]))
    try:
        hull = ConvexHull(inside, qhull_options="QJ")
    except QhullError:
        return -np.inf
    return float(-(hull.equations[:, :-1] @ p + hull.equations[:, -1]).max())


def monotone(positions: np.ndarray, margin: float) -> bool:
    """Whether no frame of `positions` lies deeper than `margin` inside the hull of the later ones."""
    step = max(1, int(np.ceil((len(positions) - 1) / (POINTS - 1))))
    x = positions[::-1][::step][::-1]                   # evenly spaced, ending at the last frame
    return all(hull_depth(x[j], x[j + 1:], margin) <= margin for j in range(len(x) - 1))


def split_loops(positions: np.ndarray, orientations, segments: list[Segment], margin: float) -> list[Segment]:
    """`segments` with every piece that is not monotone split at extra subgoals: greedily, each
    piece runs as far as it stays monotone (found by bisection: a prefix that is not monotone
    stays so when extended, since later points only enlarge the hulls)."""
    out = []
    for seg in segments:
        start = seg.start
        while not monotone(positions[start:seg.end + 1], margin):
            good, bad = start + 1, seg.end          # [start..good] monotone, [start..bad] not
            while bad - good > 1:
                mid = (good + bad) // 2
                good, bad = (mid, bad) if monotone(positions[start:mid + 1], margin) else (good, mid)
            end = good
            q = None if orientations is None else orientations[end].copy()
            out.append(Segment(start, end, positions[end].copy(), q, 0.0))
            start = end
        out.append(Segment(start, seg.end, seg.subgoal, seg.orientation, seg.gripper))
    return out


def split_strayed(positions: np.ndarray, orientations, segments: list[Segment], fidelities, tolerance: float,
                  switch_radius: float) -> list[Segment]:
    """`segments` with each one whose fidelity is not within `tolerance` split at the frame of its
    largest deviation. A split that would leave a part shorter than END_SHARE of the segment, or
    a subgoal within `switch_radius` of the part's start (the executor would switch at once), is
    not made."""
    out = []
    for seg, found in zip(segments, fidelities):
        cut = seg.start + int(round(found.at_fraction * (seg.end - seg.start)))
        shortest = max(2, int(np.ceil(END_SHARE * (seg.end - seg.start))))
        if (found.within(tolerance) or not seg.start + shortest <= cut <= seg.end - shortest
                or np.linalg.norm(positions[cut] - positions[seg.start]) <= switch_radius
                or np.linalg.norm(positions[cut] - seg.subgoal) <= switch_radius):
            out.append(seg)
            continue
        q = None if orientations is None else orientations[cut].copy()
        out += [Segment(seg.start, cut, positions[cut].copy(), q, 0.0),
                Segment(cut, seg.end, seg.subgoal, seg.orientation, seg.gripper)]
    return out

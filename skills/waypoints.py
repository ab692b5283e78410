"""Automatic Waypoint Extraction (AWE): the fewest waypoints whose polyline stays within eta.

A segment of a demonstration p_0 .. p_{N-1} is replaced by the polyline through p_0 and the
waypoints p_{w_1} .. p_{w_m} (w_m = N - 1, the subgoal). The span (i, j) is *feasible* when every
frame strictly between i and j is within eta (Euclidean point-to-segment distance) of the
segment [p_i, p_j]; (i, i + 1) always is. `waypoints` returns a shortest path 0 -> N - 1 in the
DAG of feasible spans, found by breadth-first search, so its length is minimal and its spans
are exactly verified. (The reference AWE dynamic programme scores a span from the wrong start
frame and can exceed eta; this module does not reproduce it.)

Only some spans are checked exactly. For every frame i a vectorised sweep over j = i+1, i+2, ...
keeps, per coordinate plane, the set W of directions a segment from p_i may still take, and
proposes j only if the direction of p_j - p_i lies in W; it stops at the first j where some W is
empty. Each rule is a necessary condition for feasibility, so no feasible span is dropped:

* Projection onto a coordinate plane is 1-Lipschitz and maps a segment onto a segment, so a
  frame within eta of [p_i, p_j] projects within eta of the projected segment.
* Cone: a projected frame k at distance rho > 2 eta from the projected p_i that is within eta of
  the projected segment is within eta of the ray from p_i through p_j, so the ray's direction is
  within asin(eta / rho) <= 30 degrees of the direction of p_k - p_i. Hence the direction of
  p_j - p_i lies in W = the intersection of these arcs over all such k in (i, j), and once the
  arcs of the frames in (i, l] have an empty intersection, every j > l is infeasible. (Including
  the arc of j itself changes nothing: p_j - p_i lies in it.) An undefined direction (p_j
  projecting onto p_i) evaluates to NaN and never prunes.
* Representation: angles are taken from the first frame with rho > 2 eta, whose own arc is at
  most +-30 degrees wide, so W lies within +-30 degrees of it; there tan is monotone and no arc
  wraps around. Slopes are clipped to [-1, 1] (monotone, so a clipped interval that is empty or
  misses a direction means the true one does too), and every comparison allows a 1e-9 margin,
  far above the ~1e-14 rounding of these well-conditioned slopes.

Cost: O(d * sum_i (U_i - i)) for the sweep, where U_i is the stopping frame (about 1.2 times the
longest feasible span from i on smooth curves), plus exact checks O(d * |C| * span) for the few
frames the search expands, each against its still-unreached candidates C. Worst cases: a
dead-straight segment is one O(N) check; long straight or collinear stretches that are not one
span (an L-shape, out and back along a line) keep W open, so the sweep and the candidate list
grow to O(N^2) in time and memory; noise that keeps W open while spans keep failing pushes the
exact checks towards O(N^3). Measured medians for 1000 frames, eta = 1 cm (tools/bench_waypoints):
realistic 3-D demo (Bezier arcs, mm tremor, 12-17 waypoints) 17-28 ms, straight line 0.1 ms,
tight spiral 8 ms, L-shape 50 ms, noisy line (sigma = eta / 2) 60 ms, out and back 100 ms.
"""

import numpy as np

from skills.errors import InvalidArgument

_MARGIN = 1e-9
_CELLS = 1 << 17


def waypoints(positions, eta) -> np.ndarray:
    """Indices [w_1, ..., N - 1] of the fewest waypoints keeping every frame within eta."""
    p = _positions(positions)
    eta = _tolerance(eta)
    n = p.shape[0]
    if n <= 2:
        return np.array([n - 1], dtype=np.int64)
    eta2 = eta * eta
    last = np.array([n - 1])
    if _d2(p, 0, last).max(initial=0.0) <= eta2:
        return last.astype(np.int64)
    starts, cand = _candidates(p, eta)
    visited = np.zeros(n, bool)
    visited[0] = True
    parent = np.full(n, -1, dtype=np.int64)
    frontier = np.array([0])
    while not visited[-1]:
        reached = []
        for i in frontier[::-1]:
            js = cand[starts[i]:starts[i + 1]]
            js = js[~visited[js]]
            if js.size == 0:
                continue
            ok = js[_d2(p, i, js).max(axis=0, initial=0.0) <= eta2]
            visited[ok] = True
            parent[ok] = i
            reached.append(ok)
            if visited[-1]:
                break
        frontier = np.sort(np.concatenate(reached))
    path = [n - 1]
    while parent[path[-1]] > 0:
        path.append(int(parent[path[-1]]))
    return np.array(path[::-1], dtype=np.int64)


def reconstruction_error(positions, indices) -> np.ndarray:
    """Per-frame distance to the polyline through frame 0 and `indices` (0 at the vertices)."""
    p = _positions(positions)
    n = p.shape[0]
    idx = np.asarray(indices)
    if idx.ndim != 1 or idx.size == 0 or not np.issubdtype(idx.dtype, np.integer):
        raise InvalidArgument(f"indices must be a non-empty 1-D integer array, got {idx!r}")
    if n == 1 and idx.tolist() == [0]:
        return np.zeros(1)
    if idx[0] < 1 or idx[-1] != n - 1 or np.any(np.diff(idx) <= 0):
        raise InvalidArgument(f"indices must increase strictly from >= 1 to the last frame {n - 1}")
    err = np.zeros(n)
    verts = np.concatenate([[0], idx])
    for a, b in zip(verts[:-1], verts[1:]):
        if b - a > 1:
            err[a + 1:b] = np.sqrt(_d2(p, int(a), np.array([b]))[:, 0])
    return err


def _positions(positions) -> np.ndarray:
    try:
        p = np.asarray(positions, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidArgument(f"positions must be a numeric (N, d) array: {exc}") from None
    if p.ndim != 2 or p.shape[0] < 1 or p.shape[1] < 1:
        raise InvalidArgument(f"positions must have shape (N, d) with N, d >= 1, got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise InvalidArgument("positions contain NaN or Inf")
    return p


def _tolerance(eta) -> float:
    try:
        value = float(eta)
    except (TypeError, ValueError):
        raise InvalidArgument(f"eta must be a number, got {eta!r}") from None
    if isinstance(eta, bool) or not np.isfinite(value) or value <= 0:
        raise InvalidArgument(f"eta must be a finite number > 0, got {eta!r}")
    return value


def _d2(p, i, js):
    """Squared distance of frame i+1+r (rows) to segment [p_i, p_j] (columns), 0 once i+1+r >= j."""
    a = p[i + 1:js[-1]] - p[i]
    e = p[js] - p[i]
    ee = np.sum(e * e, axis=1)
    dot = sum(a[:, c, None] * e[None, :, c] for c in range(p.shape[1]))
    t = np.clip(np.divide(dot, ee, out=np.zeros_like(dot), where=ee > 0), 0.0, 1.0)
    d2 = sum((a[:, c, None] - t * e[None, :, c]) ** 2 for c in range(p.shape[1]))
    return d2 * (np.arange(i + 1, js[-1])[:, None] < js[None, :])


def _slope(x, y):
    """tan of the angle of (x, y) clipped to [-1, 1]: -1 below -45 degrees, +1 above 45."""
    return y / np.maximum(x, np.abs(y))


def _candidates(p, eta):
    """CSR (starts, js): for frame i the frames j > i that survive the cone rules, ascending."""
    n, d = p.shape
    q = np.ascontiguousarray((p if d > 1 else np.hstack([p, np.zeros_like(p)])).T)
    planes = [(0, 1)] if q.shape[0] == 2 else [(c, (c + 1) % d) for c in range(d)]
    eta2 = eta * eta
    pend = np.arange(n - 1)
    ref = np.zeros((len(planes), 2, n - 1))
    lo = np.full((len(planes), n - 1), -np.inf)
    up = np.full((len(planes), n - 1), np.inf)
    start, width = 1, 32
    found_i, found_j = [], []
    while pend.size:
        width = max(32, min(width, _CELLS // pend.size))
        offs = np.arange(start, start + width)
        jj = pend + offs[:, None]
        idx = np.minimum(jj, n - 1)
        diff = [row[idx] - row[pend] for row in q]
        bad = jj > n - 1
        stopped = np.zeros(pend.size, bool)
        with np.errstate(invalid="ignore", divide="ignore"):
            for k, (x, y) in enumerate(planes):
                dx, dy = diff[x], diff[y]
                r2 = dx * dx + dy * dy
                con = r2 > 4 * eta2
                new = np.flatnonzero(np.isinf(lo[k]) & con.any(axis=0))
                row = con[:, new].argmax(axis=0)
                ref[k, 0, new], ref[k, 1, new] = dx[row, new], dy[row, new]
                rx, ry = ref[k]
                X, Y = dx * rx + dy * ry, dy * rx - dx * ry
                s = np.sqrt(np.maximum(r2 - eta2, 0.0)) * np.where(con, 1.0, np.nan)
                Xs, Ys, Xe, Ye = X * s, Y * s, X * eta, Y * eta
                low, high = _slope(Xs + Ye, Ys - Xe), _slope(Xs - Ye, Ys + Xe)
                np.fmax(low[0], lo[k], out=low[0])
                np.fmin(high[0], up[k], out=high[0])
                np.fmax.accumulate(low, axis=0, out=low)
                np.fmin.accumulate(high, axis=0, out=high)
                lo[k], up[k] = low[-1], high[-1]
                m = _slope(X, Y)
                bad |= (m < low - _MARGIN) | (m > high + _MARGIN)
                empty = low > high + _MARGIN
                bad[1:] |= empty[:-1]
                stopped |= empty[-1]
        col, r = np.nonzero(~bad.T)
        found_i.append(pend[col])
        found_j.append(pend[col] + offs[r])
        keep = ~stopped & (pend + offs[-1] < n - 1)
        pend, ref, lo, up = pend[keep], ref[:, :, keep], lo[:, keep], up[:, keep]
        start += width
        width = 32 if start < 256 else 2 * width
    fi = np.concatenate(found_i)
    order = np.argsort(fi, kind="stable")
    return np.searchsorted(fi[order], np.arange(n + 1)), np.concatenate(found_j)[order]

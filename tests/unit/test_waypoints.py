import importlib
import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from skills.errors import InvalidArgument
from skills.waypoints import reconstruction_error, waypoints

wp_module = importlib.import_module("skills.waypoints")


def seg_dist(x, a, b):
    """Distance from point x to segment [a, b], written independently of the module."""
    v = b - a
    vv = float(v @ v)
    t = 0.0 if vv == 0.0 else min(1.0, max(0.0, float((x - a) @ v) / vv))
    return float(np.linalg.norm(x - (a + t * v)))


def span_errors(p):
    """e[i, j]: largest distance of a frame strictly between i and j to segment [p_i, p_j]."""
    n = len(p)
    e = np.zeros((n, n))
    for i in range(n - 1):
        rel = p[i + 1:] - p[i]
        vv = np.sum(rel * rel, axis=1)
        t = np.divide(rel @ rel.T, vv, out=np.zeros((n - 1 - i, n - 1 - i)), where=vv > 0)
        dist = np.linalg.norm(rel[:, None, :] - np.clip(t, 0, 1)[:, :, None] * rel[None, :, :], axis=2)
        between = np.arange(n - 1 - i)[:, None] < np.arange(n - 1 - i)[None, :]
        e[i, i + 1:] = np.max(np.where(between, dist, 0.0), axis=0)
    return e


def feasible_matrix(p, eta):
    return np.triu(span_errors(p) <= eta, k=1)


def brute_force_count(p, eta):
    """Fewest waypoints by exhaustive search over subsets of the inner frames, smallest first."""
    n = len(p)
    f = feasible_matrix(p, eta)
    for size in range(n - 1):
        for inner in itertools.combinations(range(1, n - 1), size):
            verts = (0,) + inner + (n - 1,)
            if all(f[a, b] for a, b in zip(verts[:-1], verts[1:])):
                return size + 1
    raise AssertionError("unreachable: consecutive frames are always feasible")


def bfs_count(f):
    n = len(f)
    dist = np.full(n, n)
    dist[0] = 0
    for j in range(1, n):
        dist[j] = 1 + dist[:j][f[:j, j]].min()
    return int(dist[-1])


def make_curve(seed, n, d, kind):
    rng = np.random.default_rng(seed)
    if kind == "walk":
        return np.cumsum(rng.normal(size=(n, d)), axis=0)
    t = np.linspace(0.0, 1.0, n)[:, None]
    freq, phase, amp = rng.uniform(0.3, 3.0, d), rng.uniform(0, 2 * np.pi, d), rng.uniform(1, 10, d)
    return amp * np.sin(2 * np.pi * freq * t + phase) + rng.normal(0, 0.05, (n, d))


def tremor_demo(n, seed=0):
    """Two cubic Bezier arcs (~0.5 m) with a few mm of tremor, like a human demonstration."""
    rng = np.random.default_rng(seed)
    ctrl = rng.uniform(0, 0.5, (7, 3))
    u = np.linspace(0, 1, n)[:, None]
    out = []
    for c, s in ((ctrl[:4], u[: n // 2] * 2), (ctrl[3:], u[n // 2:] * 2 - 1)):
        out.append((1 - s) ** 3 * c[0] + 3 * s * (1 - s) ** 2 * c[1] + 3 * s ** 2 * (1 - s) * c[2] + s ** 3 * c[3])
    p = np.vstack(out)
    return p + 0.002 * np.sin(np.arange(n)[:, None] * rng.uniform(0.3, 0.8, 3) + rng.uniform(0, 6, 3))


curves = st.tuples(
    st.integers(0, 2**32 - 1), st.sampled_from([2, 3]), st.sampled_from(["walk", "smooth"]),
    st.floats(0.02, 2.5),
)


@settings(max_examples=150, deadline=None)
@given(curves, st.integers(1, 60))
def test_every_frame_within_eta(curve, n):
    seed, d, kind, eta = curve
    p = make_curve(seed, n, d, kind)
    w = waypoints(p, eta)
    assert w.dtype == np.int64
    assert w[-1] == n - 1
    assert np.all(np.diff(w) > 0) and w[0] >= min(1, n - 1)
    err = reconstruction_error(p, w)
    assert err.shape == (n,)
    assert err.max() <= eta + 1e-12
    assert np.all(err[w] == 0.0)


@settings(max_examples=120, deadline=None)
@given(curves, st.integers(2, 14), st.sampled_from([None, 1, 5]))
def test_minimal_against_brute_force(curve, n, other_dim):
    seed, d, kind, eta = curve
    p = make_curve(seed, n, other_dim or d, kind)
    assert len(waypoints(p, eta)) == brute_force_count(p, eta)


@pytest.mark.parametrize("name", ["tremor", "spiral", "noisy line", "out and back", "zigzag", "walk", "grid ties"])
def test_minimal_on_longer_curves(name):
    """Cross-checked with a 1e-12 relative slack on eta, so that exact ties cannot flake."""
    rng = np.random.default_rng(7)
    n, eta = 240, 0.01
    x = np.linspace(0, 0.5, n)
    if name == "tremor":
        p = tremor_demo(n)
    elif name == "spiral":
        t = np.linspace(0, 8 * np.pi, n)
        p = np.stack([0.03 * np.cos(t), 0.03 * np.sin(t), 0.002 * t], axis=1)
    elif name == "noisy line":
        p = np.stack([x, rng.normal(0, eta / 2, n), rng.normal(0, eta / 2, n)], axis=1)
    elif name == "out and back":
        p = np.stack([np.concatenate([x[::2], x[::-2]]), np.zeros(n), np.zeros(n)], axis=1)
    elif name == "zigzag":
        p = np.stack([x, 0.012 * np.abs((x * 40) % 2 - 1), 0.1 * x], axis=1)
    elif name == "walk":
        p = np.cumsum(rng.normal(0, 0.003, (n, 2)), axis=0)
    else:
        p, eta = np.round(np.cumsum(rng.normal(0, 1, (n, 2)), axis=0)), 1.0
    err = span_errors(p)
    f_lo, f_hi = np.triu(err <= eta * (1 - 1e-12), 1), np.triu(err <= eta * (1 + 1e-12), 1)
    w = waypoints(p, eta)
    verts = np.concatenate([[0], w])
    assert all(f_hi[a, b] for a, b in zip(verts[:-1], verts[1:]))
    assert bfs_count(f_hi) <= len(w) <= bfs_count(f_lo)
    starts, cand = wp_module._candidates(p, eta)
    proposed = np.zeros_like(f_lo)
    proposed[np.repeat(np.arange(n), np.diff(starts)), cand] = True
    assert not np.any(f_lo & ~proposed), "a pruning rule dropped a feasible span"


def test_tolerance_boundary_is_inclusive_and_sharp():
    eta = 0.01
    for dev, one_span, corner in ((eta * (1 - 1e-9), [2], [2, 4]), (eta, [2], [2, 4]),
                                  (eta * (1 + 1e-9), [1, 2], [1, 2, 3, 4])):
        bump = np.array([[0.0, 0.0, 0.0], [0.5, dev, 0.0], [1.0, 0.0, 0.0]])
        assert waypoints(bump, eta).tolist() == one_span
        turn = np.array([[-1.0, 0.0], [-0.5, dev], [0.0, 0.0], [dev, 0.5], [0.0, 1.0]])
        assert waypoints(turn, eta).tolist() == corner


def reference_awe(p, eta):
    """The reference AWE recursion: span k..i is scored from frame k but chained after k - 1."""
    n = len(p)
    memo = {0: [], 1: [1]}
    for i in range(2, n):
        best = None
        for k in range(1, i):
            err = max(seg_dist(p[m], p[k], p[i]) for m in range(k, i + 1))
            if err < eta and (best is None or len(memo[k - 1]) + 1 < len(best)):
                best = memo[k - 1] + [i]
        memo[i] = best
    return memo[n - 1]


def test_reference_recursion_can_exceed_eta_but_ours_does_not():
    p = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 0.0], [3.0, 1.0], [4.0, 0.0]])
    eta = 0.5
    ref = reference_awe(p, eta)
    assert reconstruction_error(p, ref).max() > eta
    ours = waypoints(p, eta)
    assert ours.tolist() == [1, 2, 3, 4]
    assert reconstruction_error(p, ours).max() <= eta


@pytest.mark.parametrize("d", [1, 2, 3, 5])
def test_straight_line_is_one_span(d):
    direction = np.arange(1.0, d + 1.0)
    p = np.linspace(0, 3, 40)[:, None] * direction + 0.5
    assert waypoints(p, 1e-6).tolist() == [39]


def test_tiny_inputs():
    assert waypoints(np.zeros((1, 3)), 0.1).tolist() == [0]
    assert waypoints(np.array([[0.0, 0.0], [5.0, 5.0]]), 0.1).tolist() == [1]
    assert reconstruction_error(np.zeros((1, 2)), [0]).tolist() == [0.0]


def test_duplicate_points_and_zero_length_segments():
    base = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [2.0, 1.0]])
    p = np.repeat(base, 3, axis=0)
    w = waypoints(p, 0.1)
    assert reconstruction_error(p, w).max() <= 0.1
    assert len(w) == brute_force_count(p, 0.1) == 3
    assert waypoints(np.ones((20, 3)), 0.01).tolist() == [19]
    back = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 0.0]])
    assert waypoints(back, 0.5).tolist() == [1, 2]


def test_deterministic_and_input_untouched():
    p = make_curve(3, 200, 3, "walk")
    before = p.copy()
    assert np.array_equal(waypoints(p, 0.7), waypoints(p, 0.7))
    assert np.array_equal(p, before)
    assert np.array_equal(waypoints(p.tolist(), 0.7), waypoints(p, 0.7))


@pytest.mark.parametrize("positions", [
    np.zeros(5), np.zeros((2, 3, 3)), np.zeros((0, 3)), np.zeros((5, 0)),
    np.array([[0.0, 1.0], [np.nan, 0.0]]), np.array([[0.0, np.inf], [1.0, 0.0]]), [["a", "b"]], None,
])
def test_bad_positions(positions):
    with pytest.raises(InvalidArgument):
        waypoints(positions, 0.1)


@pytest.mark.parametrize("eta", [0.0, -1.0, float("nan"), float("inf"), "0.1x", None, True])
def test_bad_eta(eta):
    with pytest.raises(InvalidArgument):
        waypoints(np.zeros((4, 2)), eta)


@pytest.mark.parametrize("indices", [[], [2, 1, 3], [0, 3], [1, 2], [1, 5], [[3]], [1.0, 3.0]])
def test_bad_indices(indices):
    with pytest.raises(InvalidArgument):
        reconstruction_error(np.arange(8.0).reshape(4, 2), indices)

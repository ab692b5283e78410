"""Timing of skills.waypoints on a realistic demo segment and on its documented worst cases.

    PYTHONPATH=. python -m tools.bench_waypoints
"""

import time

import numpy as np

from skills.waypoints import reconstruction_error, waypoints

ETA = 0.01


def realistic_demo(frames=1000, seed=0, arcs=3, extent=0.5, tremor=0.003):
    """Cubic Bezier arcs in a 0.5 m cube, minimum-jerk timing, 100 Hz, a few mm of 6-12 Hz tremor."""
    rng = np.random.default_rng(seed)
    start = rng.uniform(0, extent, 3)
    cuts = np.linspace(0, frames, arcs + 1).astype(int)
    parts = []
    for a in range(arcs):
        ctrl = np.vstack([start, rng.uniform(0, extent, (3, 3))])
        tau = np.linspace(0, 1, cuts[a + 1] - cuts[a], endpoint=a == arcs - 1)[:, None]
        u = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
        parts.append((1 - u) ** 3 * ctrl[0] + 3 * u * (1 - u) ** 2 * ctrl[1]
                     + 3 * u**2 * (1 - u) * ctrl[2] + u**3 * ctrl[3])
        start = ctrl[3]
    p = np.vstack(parts)
    t = np.arange(frames)[:, None] / 100.0
    for _ in range(3):
        p += tremor / 3 * np.sin(2 * np.pi * rng.uniform(6, 12) * t + rng.uniform(0, 2 * np.pi, 3))
    return p + rng.normal(0, 2e-4, p.shape)


def worst_cases(frames=1000, seed=0):
    """The curves named in the skills.waypoints docstring, each `frames` long, extent ~0.5 m."""
    rng = np.random.default_rng(seed)
    x = np.linspace(0, 0.5, frames)
    half = frames // 2
    zero = np.zeros(frames)
    leg = np.linspace(0, 0.5, frames - half)
    t = np.linspace(0, 40 * np.pi, frames)
    return {
        "straight line": np.stack([x, 0.5 * x, 0.2 * x], axis=1),
        "L-shape": np.vstack([np.stack([np.linspace(0, 0.5, half), zero[:half], zero[:half]], axis=1),
                              np.stack([np.full(frames - half, 0.5), leg, zero[half:]], axis=1)]),
        "out and back": np.stack([np.concatenate([x[::2], x[::-2]])[:frames], zero, zero], axis=1),
        "tight spiral": np.stack([0.03 * np.cos(t), 0.03 * np.sin(t), 0.0005 * t], axis=1),
        "noisy line": np.stack([x, rng.normal(0, ETA / 2, frames), rng.normal(0, ETA / 2, frames)], axis=1),
    }


def _time(p, repeats):
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        w = waypoints(p, ETA)
        times.append((time.perf_counter() - start) * 1e3)
    return {
        "median_ms": float(np.median(times)),
        "p90_ms": float(np.percentile(times, 90)),
        "waypoints": int(len(w)),
        "max_error": float(reconstruction_error(p, w).max()),
    }


def bench_waypoints(frames=1000, repeats=21) -> dict:
    """Median and p90 time of waypoints() (eta = 1 cm) per curve, with its waypoint count and error."""
    curves = {"realistic": realistic_demo(frames)} | worst_cases(frames)
    return {"frames": frames, "eta": ETA, "repeats": repeats,
            "curves": {name: _time(p, repeats) for name, p in curves.items()}}


def main() -> None:
    result = bench_waypoints()
    print(f"waypoints(): {result['frames']} frames, eta = {result['eta']} m, {result['repeats']} repeats")
    print(f"{'curve':<15} {'median ms':>10} {'p90 ms':>8} {'waypoints':>10} {'max error':>10}")
    for name, r in result["curves"].items():
        print(f"{name:<15} {r['median_ms']:>10.1f} {r['p90_ms']:>8.1f} {r['waypoints']:>10d} {r['max_error']:>10.4f}")


if __name__ == "__main__":
    main()

"""Timing of robots.kinematics (fk, jacobian) and robots.ik.solve on the Panda.

    PYTHONPATH=. python -m tools.bench_kinematics

Inputs are workspace-like: joint positions within 0.5 rad of the rest posture (clipped into the
limits), end-effector speeds up to 0.25 m/s and 1 rad/s. Every call is timed on its own; each
figure is the median over `calls` calls, taken from the least disturbed of `rounds` rounds (on a
shared 2-core machine a neighbour's process can slow a whole round by 50 %).
"""

import time

import numpy as np

from robots.ik import IKConfig, solve
from robots.kinematics import ArmModel


def _inputs(model: ArmModel, calls: int, seed: int):
    rng = np.random.default_rng(seed)
    q = np.clip(model.q_rest + rng.uniform(-0.5, 0.5, (calls, model.nq)), model.q_min, model.q_max)
    linear = rng.uniform(-1, 1, (calls, 3)) * 0.25 / np.sqrt(3)
    angular = rng.uniform(-1, 1, (calls, 3)) / np.sqrt(3)
    return list(q), list(linear), list(angular)


def _median_us(call, args, rounds: int) -> tuple[float, float]:
    """(median, p90) microseconds per call of the round with the lowest median."""
    clock = time.perf_counter_ns
    best = None
    for _ in range(rounds):
        times = np.empty(len(args))
        for i, a in enumerate(args):
            start = clock()
            call(*a)
            times[i] = clock() - start
        figures = float(np.median(times)) / 1e3, float(np.percentile(times, 90)) / 1e3
        best = figures if best is None or figures[0] < best[0] else best
    return best


def bench_ik(calls: int = 10_000, rounds: int = 3, seed: int = 0) -> dict:
    """Median (and p90) microseconds per call of solve, fk and jacobian over `calls` inputs."""
    model, config = ArmModel.panda(), IKConfig()
    qs, linear, angular = _inputs(model, calls, seed)
    for q in qs[:200]:  # warm-up
        solve(model, q, linear[0], angular[0], config)
    solve_args = [(model, q, v, w, config) for q, v, w in zip(qs, linear, angular)]
    results = [solve(*a) for a in solve_args]
    solve_us, solve_p90 = _median_us(solve, solve_args, rounds)
    stretched = np.array([0.0, 0.0, 0.0, -0.06, 0.0, 0.3, 0.0])  # elbow nearly straight: damped branch
    near = [stretched + 0.02 * (q - model.q_rest) for q in qs]
    damped_us, damped_p90 = _median_us(solve, [(model, q, v, w, config) for q, v, w in zip(near, linear, angular)],
                                       rounds)
    fk_us, fk_p90 = _median_us(model.fk, [(q,) for q in qs], rounds)
    jacobian_us, jacobian_p90 = _median_us(model.jacobian, [(q,) for q in qs], rounds)
    return {
        "calls": calls, "rounds": rounds,
        "solve_us": solve_us, "solve_p90_us": solve_p90,
        "solve_near_singular_us": damped_us, "solve_near_singular_p90_us": damped_p90,
        "fk_us": fk_us, "fk_p90_us": fk_p90,
        "jacobian_us": jacobian_us, "jacobian_p90_us": jacobian_p90,
        "damped_fraction": float(np.mean([r.damping > config.damping for r in results])),
        "limited_fraction": float(np.mean([r.limited for r in results])),
    }


def main() -> None:
    r = bench_ik()
    print(f"robots kinematics, Panda, {r['calls']} calls x {r['rounds']} rounds each (median / p90 microseconds)")
    for name in ("solve", "solve_near_singular", "fk", "jacobian"):
        print(f"  {name:<20} {r[name + '_us']:7.2f} / {r[name + '_p90_us']:7.2f}")
    print(f"  solves with singularity damping: {r['damped_fraction']:.1%}, limited: {r['limited_fraction']:.1%}")


if __name__ == "__main__":
    main()

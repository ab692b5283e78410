"""Benchmarks behind BENCHMARKS.md (learning core, IK, executor, sim, the service across processes);
each returns what it measured."""

import platform
import tempfile
import time
from dataclasses import replace

import numpy as np

from skills import TrainConfig, learn, read_demo
from skills.demo_io import example_demo_path


def machine() -> str:
    import os

    return f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, numpy {np.__version__}"


def bench_training(repeats: int = 3, epochs: int = 10_000) -> dict:
    """`ours` on the shipped 3-segment, 200-frame example demo, hybrid loss, all segments batched."""
    demo = read_demo(example_demo_path())
    cfg = replace(TrainConfig(), epochs=epochs)
    fits, totals, last = [], [], None
    for _ in range(repeats):
        start = time.perf_counter()
        last = learn.train(demo, cfg)
        totals.append(time.perf_counter() - start)
        fits.append(last.seconds)
    return {"frames": demo.frames, "segments": len(last.segments), "epochs": epochs, "gamma": cfg.gamma,
            "horizon": cfg.horizon, "fit_seconds_median": float(np.median(fits)),
            "with_certificate_seconds_median": float(np.median(totals)),
            "final_loss": [float(x) for x in last.fit.final_loss],
            "converged_fraction": [c["converged_fraction"] for c in last.certificates]}


def bench_inference(calls: int = 20_000, repeats: int = 7) -> dict:
    """One-point velocity and Lyapunov queries of a trained policy (the control path)."""
    import timeit

    import torch

    from skills import snds_torch

    demo = read_demo(example_demo_path())
    policy = learn.train(demo, TrainConfig(epochs=300)).policies[0]
    x = demo.positions[:1] + 0.01
    velocity = [timeit.timeit(lambda: policy.velocity(x), number=calls) / calls * 1e6 for _ in range(repeats)]
    lyapunov = [timeit.timeit(lambda: policy.lyapunov(x), number=calls) / calls * 1e6 for _ in range(repeats)]
    X = np.random.default_rng(0).uniform(demo.positions.min(0) - 0.1, demo.positions.max(0) + 0.1, (2000, 3))
    z = torch.tensor(((X - policy.goal) / policy.length)[None])
    ref = snds_torch.velocity(snds_torch.as_torch(policy.params), policy.structure, z).detach().numpy()[0]
    one = np.array([policy.velocity(X[i:i + 1])[0] for i in range(200)])
    diff = max(np.abs(policy.velocity(X) - ref * policy.length / policy.duration).max(),
               np.abs(one - ref[:200] * policy.length / policy.duration).max())
    return {"velocity_us_median": float(np.median(velocity)), "lyapunov_us_median": float(np.median(lyapunov)),
            "max_abs_diff_vs_torch": float(diff)}


def bench_waypoints() -> dict:
    from tools.bench_waypoints import bench_waypoints as run

    return run()


def bench_ik() -> dict:
    from tools.bench_kinematics import bench_ik as run

    return run()


def bench_executor(steps: int = 5000) -> dict:
    """One executor tick (estimator + policy + SLERP + IK + limits) on real kinematics."""
    import timeit

    from robots.kinematics import ArmModel
    from service.executor import Executor, Observation

    demo = read_demo(example_demo_path())
    trained = learn.train(demo, TrainConfig(epochs=300))
    with tempfile.TemporaryDirectory() as store:
        cascade = learn.save(trained, store, "bench")
    model = ArmModel.panda()
    executor = Executor(cascade, model)
    pos, quat = model.fk(model.q_rest)
    obs = Observation(0.0, model.q_rest.copy(), np.zeros(model.nq), pos, quat, 0.08)
    executor.step(obs)
    ticks = [timeit.timeit(lambda: executor.step(obs), number=steps) / steps * 1e6 for _ in range(5)]
    return {"tick_us_median": float(np.median(ticks))}


def bench_sim() -> dict:
    from tools.bench_sim import bench_sim as run

    return run()


def bench_round_trip() -> dict:
    from tools.bench_service import bench_round_trip as run

    return run()


def bench_robots() -> dict:
    from tools.bench_service import bench_robots as run

    return run()


def bench_log_stall() -> dict:
    from tools.bench_service import bench_log_stall as run

    return run()


def bench_fidelity(demo_seeds=range(10), settings=None) -> dict:
    from tools.bench_fidelity import bench_fidelity as run

    return run(demo_seeds, settings)


def bench_faults(repeats: int = 10) -> dict:
    from tools.bench_faults import bench_faults as run

    return run(repeats)


def bench_fuzz(inputs: int = 100_000) -> dict:
    from tools.bench_fuzz import bench_fuzz as run

    return run(inputs)


def bench_soak(robots: int = 2, minutes: float = 2.0) -> dict:
    from tools.bench_faults import bench_soak as run

    return run(robots, minutes)


def bench_franka(trials: int = 10) -> dict:
    from tools.bench_franka import bench_franka as run

    return run(trials)


def bench_query_flood(queries: int = 20_000) -> dict:
    from tools.bench_queries import bench_query_flood as run

    return run(queries)


def bench_log_read(messages: int = 100_000) -> dict:
    from tools.bench_logs import bench_log_read as run

    return run(messages)


def bench_hops(delay_ms: float = 0.0) -> dict:
    from tools.bench_hops import bench_hops as run

    return run(delay_ms=delay_ms)


BENCHES = {"training": bench_training, "inference": bench_inference, "waypoints": bench_waypoints,
           "ik": bench_ik, "executor": bench_executor, "sim": bench_sim, "round-trip": bench_round_trip,
           "robots": bench_robots, "log-stall": bench_log_stall, "fidelity": bench_fidelity,
           "faults": bench_faults, "fuzz": bench_fuzz, "soak": bench_soak, "franka": bench_franka,
           "hops": bench_hops, "query-flood": bench_query_flood, "log-read": bench_log_read}    # hops: root, network namespaces, the driver 0/1/2 routers from the service
SCENE_BENCHES = ("fidelity",)     # these take --demo-seeds and --config
BY_NAME_ONLY = ("fidelity", "faults", "fuzz", "soak", "franka", "hops", "query-flood")   # minutes each, real processes: not in `all`
OPTIONS = {"fuzz": ("inputs",), "soak": ("robots", "minutes"), "franka": ("trials",), "hops": ("delay_ms",),
           "query-flood": ("queries",)}   # the flags each takes

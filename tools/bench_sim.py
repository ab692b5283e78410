"""Real-time factor of the PyBullet world while the scripted expert records a demonstration.

    PYTHONPATH=. python -m tools.bench_sim
"""

import time

from robots.pybullet_panda.expert import record_demo
from robots.pybullet_panda.tasks import TASKS
from robots.pybullet_panda.world import PandaWorld


def bench_sim(tasks=tuple(TASKS), seeds=(0,)) -> dict:
    """Sim seconds per wall second for a whole demo (reset, IK, physics, recording, the final
    settle), per task and overall; one world reused, as the evaluator does."""
    world = PandaWorld()
    try:
        record_demo(tasks[0], seeds[0], world)       # warm-up: first loads of the URDF and meshes
        out, sim_total, wall_total = {}, 0.0, 0.0
        for task in tasks:
            sim = wall = 0.0
            for seed in seeds:
                t0 = time.perf_counter()
                record_demo(task, seed, world)
                wall += time.perf_counter() - t0
                sim += world.steps * world.config.time_step
            out[f"{task} real-time factor"] = round(sim / wall, 1)
            sim_total, wall_total = sim_total + sim, wall_total + wall
        out["sim seconds"] = round(sim_total, 2)
        out["wall seconds"] = round(wall_total, 3)
        out["real-time factor"] = round(sim_total / wall_total, 1)
        return out
    finally:
        world.close()


if __name__ == "__main__":
    for key, value in bench_sim().items():
        print(f"{key:>28}: {value}")

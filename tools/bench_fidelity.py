"""`cascade bench fidelity`: demo fidelity of `ours` over many scenes, without the simulator's
episodes: per scene (task x demo seed) the expert's demo is recorded, a cascade trained on it,
and each segment's rollout measured against its demo (skills/fidelity.py). A cheap stand-in for
the evaluation when comparing training settings: a segment that strays or never arrives fails
its subgoal on the robot too.
"""

import time

import numpy as np

from skills import learn
from skills.config import config_from_mapping
from tools.cli.errors import ExpertFailed
from tools.eval_report import seed_list
from tools.processes import worker_pool

TASKS = ("ketchup", "square", "wine", "bowl", "cheese")


def _scene(args) -> dict:
    task, demo_seed, settings = args
    from robots.pybullet_panda.config import SimConfig
    from robots.pybullet_panda.expert import record_demo
    from robots.pybullet_panda.world import PandaWorld

    with PandaWorld(SimConfig(seed=demo_seed)) as world:
        result = record_demo(task, demo_seed, world)
    if not result.success:
        raise ExpertFailed(f"the scripted expert failed on {task} (demo seed {demo_seed}); cannot measure it")
    demo = result.demo
    start = time.perf_counter()
    trained = learn.train(demo, config_from_mapping(dict(settings), where="bench fidelity settings"))
    return {"task": task, "demo_seed": demo_seed, "seconds": time.perf_counter() - start,
            "deviation_m": [f.max_deviation_m for f in trained.fidelity],
            "reached": [f.reached for f in trained.fidelity]}


def bench_fidelity(demo_seeds=range(10), settings: dict | None = None, jobs: int = 2) -> dict:
    cfg = config_from_mapping(dict(settings or {}), where="bench fidelity settings")
    work = [(t, s, dict(settings or {})) for s in demo_seeds for t in TASKS]
    with worker_pool(jobs) as pool:
        scenes = list(pool.imap(_scene, work))
    deviation = np.concatenate([s["deviation_m"] for s in scenes])
    reached = np.concatenate([s["reached"] for s in scenes])
    flagged = [f"{s['task']}:{s['demo_seed']}.{k} {100 * d:.1f} cm{'' if r else ' (never arrives)'}"
               for s in scenes for k, (d, r) in enumerate(zip(s["deviation_m"], s["reached"]))
               if d > cfg.fidelity_tolerance or not r]
    return {"scenes": len(scenes), "policies": len(deviation), "demo_seeds": seed_list(sorted(demo_seeds)),
            "settings": settings or "defaults",
            "beyond_tolerance": int((deviation > cfg.fidelity_tolerance).sum()),
            "never_arrive": int((~reached).sum()), "tolerance_m": cfg.fidelity_tolerance,
            "deviation_cm_median": round(float(np.median(deviation)) * 100, 2),
            "deviation_cm_p90": round(float(np.percentile(deviation, 90)) * 100, 2),
            "deviation_cm_max": round(float(deviation.max()) * 100, 2),
            "train_seconds_median": round(float(np.median([s["seconds"] for s in scenes])), 1),
            "flagged": flagged}

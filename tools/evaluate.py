"""`cascade eval`: the paper's evaluation in PyBullet, in-process, with the executor.

For each task: one scripted demo (recorded in the evaluation's own world, so the physics
state at every subgoal is known), every method trained on it with every seed, then episodes
under each condition. Scoring as in the paper: each subgoal is judged on its own — it succeeds
when the executor completes its segment (arrives within eps_k on its own estimate and finishes
the gripper action) before the executor aborts it (Command.abort: the segment's timeout of
max(10 x its demo duration, 50 s), i.e. at 20 Hz at least the paper's MAX_STEPS control steps,
or a diverging or non-finite policy, a singularity); on an abort the world is reset to the
demo's state at that subgoal and the episode goes on with the next segment. A subgoal here is
a stage, the segments up to a gripper action (`stages`): where training split a segment (a loop
or a stray, skills/loops.py), a stage succeeds when all its pieces do, and an abort in any of
them resets to the next stage's start, the only states the expert saved. The whole task
counts only when every subgoal succeeded with no reset and the task predicate (physics state,
after the arm has held still for a second) holds at the end.

A demo seed picks the scene (the objects' placement) and the expert's demonstration in it;
`EvalConfig.demo_seeds` evaluates several scenes, each trained on its own demo, and the table
averages over (training seed, demo seed) pairs. Demo seed 0 alone (the default) is the paper's
table, drawn exactly as before demo seeds existed.

A subgoal whose arm has stalled (see Stall) is scored as the timeout it is bound to become,
without running out the rest of its MAX_STEPS: this is what keeps the unsegmented baselines,
which time out on nearly every subgoal, from costing most of the evaluation's wall time.
`EvalConfig.stop_stalled = False` (`cascade eval --full-timeouts`) runs every timeout out.
"""

import contextlib
import json
import math
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import NamedTuple

import numpy as np

from robots.ik import solve
from robots.kinematics import ArmModel
from robots.protocol.description import driver_info
from robots.pybullet_panda.config import PandaDriverConfig, SimConfig
from robots.pybullet_panda.driver import describe
from robots.pybullet_panda.tasks import TASKS
from service.config import Limits
from service.driver_settings import executor_config
from service.estimator import EstimatorConfig
from service.contact import arrived_short
from service.executor import DONE, GRIPPING, MOVING, Executor, Observation, resumed_state
from skills import learn
from skills.config import METHODS, config_from_mapping
from skills.files import write_whole
from tools.cli.errors import ExpertFailed
from tools.conditions import CONDITIONS, EpisodeDisturbance, place_start
from tools.eval_report import plot_episodes, table
from tools.processes import worker_pool

MAX_STEPS = 1000            # the paper's limit; the executor's default timeout floor at 20 Hz
SETTLE_S = 1.0
STALL_STEPS = 100           # control steps (5 s at 20 Hz) ...
STALL_RADIUS = 0.005        # ... within which the true end effector stayed, while moving ...
STALL_MARGIN = 0.005        # ... farther than eps + 3 sigma (sensor) + this from its subgoal


class Stall:
    """Whether segment k's arm is stuck for good: in the moving phase, its true end effector has
    stayed within STALL_RADIUS for STALL_STEPS control steps, far enough from the subgoal that
    the estimate cannot come within eps of it (3 sigma of the sensor noise, which the filter
    only shrinks), and no shove of this segment is still to come. The policy and the world are
    time-invariant, so an arm pressed still against the table or a fixture stays there: the
    subgoal would time out. This judge uses ground truth, like the task predicate; the
    controller never sees it."""

    def __init__(self, noise: float):
        self.margin = 3 * noise + STALL_MARGIN
        self.anchor, self.still = None, 0

    def restart(self) -> None:
        self.anchor, self.still = None, 0

    def update(self, true_position: np.ndarray, segment, moving: bool, shove_pending: bool) -> bool:
        x = true_position.tolist()      # float arithmetic: numpy's norm costs ~10 us a call here
        if not moving or shove_pending or self.anchor is None or math.dist(x, self.anchor) > STALL_RADIUS:
            self.anchor, self.still = x, 0
            return False
        self.still += 1
        return (self.still >= STALL_STEPS
                and math.dist(x, segment.subgoal.tolist()) > segment.epsilon + self.margin)


@dataclass(frozen=True)
class EvalConfig:
    tasks: tuple = ("ketchup", "square", "wine", "bowl", "cheese")
    methods: tuple = ("ours", "bc-seg", "bc", "snds")
    conditions: tuple = ("deterministic", "noisy", "perturbed")
    seeds: int = 3
    episodes: int = 10
    epochs: int = 10_000
    eta: float = 0.01
    demo_seeds: tuple = (0,)    # scenes: object placement and the expert's demo in it
    stop_stalled: bool = True   # score a stalled subgoal as its timeout without running it out
    train: dict = field(default_factory=dict)   # other training settings (TrainConfig fields)


@dataclass
class Episode:
    task: str
    method: str
    condition: str
    seed: int
    demo_seed: int
    episode: int
    subgoal_success: list       # per stage (the paper's subgoals: see `stages`)
    subgoal_steps: list
    subgoal_stalled: list       # timed out early: stalled (see Stall), steps = those actually run
    resets: int
    task_success: bool
    path: list
    subgoal_contact: list = field(default_factory=list)   # reached by contact, not within eps (per stage)


def record(world, task: str, seed: int, path: Path | None):
    """The task's demo with demo seed `seed`, recorded in `world` (and saved to `path` unless it is
    None); `.states` are its saved physics states at the start and after each gripper action,
    valid until the world's next reset."""
    from robots.pybullet_panda.expert import record_demo   # pybullet prints a banner on import: not
                                                           # at every `cascade` start, only here
    result = record_demo(task, seed, world)
    if not result.success:
        raise ExpertFailed(f"the scripted expert failed on {task} (demo seed {seed}); cannot evaluate it")
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        result.save(path)
    return result


def demo_path(cfg: EvalConfig, out: Path, task: str, demo_seed: int) -> Path:
    """`<task>.hdf5` when one demo seed is evaluated (the default), else one file per scene."""
    name = f"{task}.hdf5" if len(cfg.demo_seeds) == 1 else f"{task}_demo-seed{demo_seed}.hdf5"
    return out / "demos" / name


def skill_name(task: str, method: str, seed: int, demo_seed: int = 0) -> str:
    """The stored skill of a unit: one per scene, since each is trained on its own demo; demo
    seed 0 keeps the name it had before demo seeds existed."""
    return f"{task}-{method}-s{seed}" + (f"-d{demo_seed}" if demo_seed else "")


def _in_default_order(defaults: tuple, names) -> tuple:
    return defaults + tuple(name for name in names if name not in defaults)


# Where each name sits for episode_seed: EvalConfig's defaults first, in their order, then the rest.
SEED_TASKS = _in_default_order(EvalConfig.tasks, TASKS)
SEED_METHODS = _in_default_order(EvalConfig.methods, METHODS)
SEED_CONDITIONS = _in_default_order(EvalConfig.conditions, CONDITIONS)


def episode_seed(task: str, method: str, seed: int, demo_seed: int, condition: str, e: int) -> list[int]:
    """The seed of episode `e`'s generator, keyed by names, not by where they stand in a run's
    lists: one cell run alone (`--conditions noisy`) draws what it draws in the whole table. For
    the default lists the keys are the positions they always were, and the demo seed enters only
    when it is not 0, so the default evaluation draws exactly what it drew before."""
    keys = [SEED_TASKS.index(task), SEED_METHODS.index(method), seed, SEED_CONDITIONS.index(condition), e]
    return keys + ([demo_seed] if demo_seed else [])


def observation(state: dict, measured: np.ndarray) -> Observation:
    return Observation(state["t"], state["q"], state["qd"], measured, state["ee_quat"], state["gripper_width"])


def stages(cascade) -> list[int]:
    """Each segment's stage: how many gripper actions the cascade has done before it starts. The
    expert saves a physics state at each stage's start, so that is where a reset can go; a
    segment split where the demo looped or strayed (skills/loops.py) shares its stage."""
    out = [0]
    for segment in cascade.segments[:-1]:
        out.append(out[-1] + (segment.gripper != 0))
    return out


def next_stage(stage: list[int], k: int) -> int:
    """The first segment after k in a later stage (len(stage) if none): where a reset resumes."""
    return next((j for j in range(k + 1, len(stage)) if stage[j] > stage[k]), len(stage))


def by_stage(values: list, stage: list[int], combine) -> list:
    """Per-segment values combined over each stage's segments (e.g. `all` of their successes)."""
    return [combine(v for v, s in zip(values, stage) if s == k) for k in range(stage[-1] + 1)]


class Outcome(NamedTuple):
    """One episode as run_episode measured it, per stage where a list; Episode's fields after its
    identifiers, in the same order."""

    success: list
    steps: list
    stalled: list
    resets: int
    task_success: bool
    path: list
    by_contact: list


def run_episode(world, model, cascade, expert, condition: str, rng, executor_cfg, stop_stalled=True) -> Outcome:
    """One episode from the demo's initial state (or, for a condition with a start box, from a
    start drawn around it): per-stage success, steps and stalls (a stage: the segments up to a
    gripper action, the paper's subgoal), the resets, the task's success, the path, and per stage
    whether its gripper subgoal was reached by contact (service/contact.py) rather than within
    eps. A segment that aborts resets the scene to the expert's state at the next stage's start."""
    world.restore_state(expert.states[0])
    cond = CONDITIONS[condition]
    place_start(world, cond, rng)
    cfg = replace(executor_cfg, estimator=EstimatorConfig.for_sensor(cond.noise))
    executor = Executor(cascade, model, cfg)
    disturbance = EpisodeDisturbance(cond, rng, world.config.control_rate)
    stage, k_total = stages(cascade), len(cascade.segments)
    success, steps, path, resets = [False] * k_total, [0] * k_total, [], 0
    stalled, stall = [False] * k_total, Stall(cond.noise)
    by_contact = [False] * k_total
    k = 0
    while k < k_total:
        state = world.observe()
        path.append(state["ee_pos"].tolist())
        moving = executor.state.phase == MOVING
        command = executor.step(observation(state, disturbance.measured(state["ee_pos"])))
        steps[k] += 1
        if moving and command.phase == GRIPPING:
            segment = cascade.segments[k]
            by_contact[k] = arrived_short(segment.subgoal, segment.epsilon, command.estimate) > 0
        push = disturbance.shove(k, steps[k], command.phase == MOVING, state["ee_pos"])
        qdot = command.qdot if push is None else solve(model, state["q"], push, np.zeros(3), cfg.ik).qdot
        world.apply(qdot, command.gripper)
        finished = executor.state.segment > k or (k == k_total - 1 and executor.state.phase == DONE)
        stalled[k] = stop_stalled and not finished and stall.update(
            state["ee_pos"], cascade.segments[k], command.phase == MOVING and push is None,
            disturbance.pending(k))
        if finished:
            success[k] = True
            k += 1
            stall.restart()
        elif command.abort or stalled[k]:
            resets += 1
            stall.restart()
            k = next_stage(stage, k)
            if k < k_total:
                world.restore_state(expert.states[stage[k]])
                executor.state = resumed_state(cascade, k)
    task_ok = all(success) and resets == 0
    if task_ok:          # a reset fails the task whatever the scene: then there is nothing to judge
        world.settle(SETTLE_S)
        task_ok = world.success()
    return Outcome(by_stage(success, stage, all), by_stage(steps, stage, sum), by_stage(stalled, stage, any),
                   resets, bool(task_ok), path, by_stage(by_contact, stage, any))


def episodes_of(cfg: EvalConfig, condition: str) -> int:
    """A condition that draws nothing (no noise, shoves or start box) replays the same episode
    bit for bit (restored physics state, fresh executor), so one episode per unit stands for all."""
    return cfg.episodes if CONDITIONS[condition].random else 1


def train_cascades(task: str, demo, method: str, seeds: list[int], cfg: EvalConfig, store: Path, demo_seed: int = 0):
    """One cascade per training seed, trained in one batch (learn.train_many: each the same as
    alone, in ~0.6x the time), stored under skill_name()."""
    configs = [config_from_mapping(dict(cfg.train, method=method, epochs=cfg.epochs, eta=cfg.eta, seed=seed),
                                   where="eval training settings") for seed in seeds]
    return [learn.save(trained, store, skill_name(task, method, seed, demo_seed))
            for seed, trained in zip(seeds, learn.train_many(demo, configs))]


# Slowest first, so that the pool's last units are short ones: unsegmented baselines time out on
# every subgoal (3 x MAX_STEPS control steps an episode), the segmented methods mostly do not.
_COST_ORDER = {"bc": 0, "snds": 0, "bc-seg": 1, "ours": 2}


def units_of(cfg: EvalConfig) -> list[tuple[int, int, int]]:
    """(task index, method index, demo seed), the unit of work: all training seeds of a scene and
    method train together (train_cascades), then run their episodes. 20 units for the full table
    at one demo seed. Results do not depend on this order (see evaluate_unit)."""
    units = [(t, m, d) for t in range(len(cfg.tasks)) for m in range(len(cfg.methods)) for d in cfg.demo_seeds]
    return sorted(units, key=lambda u: (_COST_ORDER.get(cfg.methods[u[1]], 1), u))


def evaluate_unit(cfg: EvalConfig, unit: tuple[int, int, int], out: Path) -> list[tuple]:
    """Train one method with every training seed on one task's demo in one scene and run all
    their episodes; per seed (task, method, seed, demo seed), its episodes, the demo, the subgoals.

    A training seed never shares its world: Bullet's restoreState does not bring back everything
    a world has been through (contact caches), so an episode's outcome could depend on what ran
    before it in the same process. Each seed's episodes run in a fresh world that has recorded
    the demo (deterministic for a demo seed, about a second), as if it were alone."""
    from robots.pybullet_panda.world import PandaWorld

    t_i, m_i, demo_seed = unit
    task, method = cfg.tasks[t_i], cfg.methods[m_i]
    seeds = list(range(cfg.seeds))
    world = PandaWorld(SimConfig(seed=demo_seed))
    try:
        expert = record(world, task, demo_seed, demo_path(cfg, out, task, demo_seed) if m_i == 0 else None)
        cascades = train_cascades(task, expert.demo, method, seeds, cfg, out / "store", demo_seed)
        results = []
        for seed, cascade in zip(seeds, cascades):
            if seed > 0:
                world.close()
                world = PandaWorld(SimConfig(seed=demo_seed))
                expert = record(world, task, demo_seed, None)
            episodes = _episodes(cfg, (t_i, m_i, seed, demo_seed), world, cascade, expert)
            results.append(((t_i, m_i, seed, demo_seed), episodes, expert.demo.positions,
                            np.array([s.subgoal for s in cascade.segments])))
        return results
    finally:
        world.close()


def _episodes(cfg: EvalConfig, unit: tuple[int, int, int, int], world, cascade, expert) -> list:
    """Every condition's episodes of one trained cascade (unit: task, method, seed, demo seed)."""
    t_i, m_i, seed, demo_seed = unit
    task, method = cfg.tasks[t_i], cfg.methods[m_i]
    count = stages(cascade)[-1] + 1
    if count != len(expert.states):
        raise RuntimeError(f"{task} (demo seed {demo_seed}): {count} gripper stages but "
                           f"{len(expert.states)} saved states; the cascade was not trained on this demo")
    # The arm and the executor's settings as `cascade serve` derives them from this world's
    # driver: its description (driver/info) and the service's default limits.
    info = driver_info(describe(PandaDriverConfig(task, demo_seed, "lockstep", world.config)), "eval")
    model, executor_cfg, episodes = ArmModel.of(info), executor_config(Limits(), info), []
    for condition in cfg.conditions:
        for e in range(episodes_of(cfg, condition)):
            rng = np.random.default_rng(episode_seed(task, method, seed, demo_seed, condition, e))
            run = run_episode(world, model, cascade, expert, condition, rng, executor_cfg, cfg.stop_stalled)
            episodes.append(Episode(task, method, condition, seed, demo_seed, e, *run))
    return episodes


def evaluate(cfg: EvalConfig, out: Path, progress=None, jobs: int = 1) -> list[Episode]:
    """All (task, method, demo seed) units, `jobs` at a time in worker processes (a world each).
    A unit that fails (or Ctrl-C) stops the others; what finished is written, marked incomplete."""
    out.mkdir(parents=True, exist_ok=True)
    by_unit, demos, subgoals = {}, {}, {}
    work = [(cfg, unit, out) for unit in units_of(cfg)]
    try:
        with contextlib.ExitStack() as stack:
            results = (stack.enter_context(worker_pool(min(jobs, len(work)))).imap_unordered(_evaluate_unit, work)
                       if jobs > 1 else map(_evaluate_unit, work))
            for per_seed in results:
                for unit, episodes, demo, goals in per_seed:
                    task, method, seed, demo_seed = cfg.tasks[unit[0]], cfg.methods[unit[1]], unit[2], unit[3]
                    by_unit[unit], demos[task, demo_seed] = episodes, demo
                    if seed == 0:           # the plots show training seed 0's cascade, with its own subgoals
                        subgoals[task, method, demo_seed] = goals
                    for episode in episodes if progress else ():
                        progress(episode)
    except BaseException as error:
        reason = "interrupted" if isinstance(error, KeyboardInterrupt) else f"{type(error).__name__}: {error}"
        write_results(_in_unit_order(by_unit), cfg, out, incomplete=reason)
        raise
    episodes = _in_unit_order(by_unit)
    write_results(episodes, cfg, out)
    plot_episodes(episodes, demos, subgoals, out, cfg.demo_seeds[0])
    return episodes


def _in_unit_order(by_unit: dict) -> list[Episode]:
    return [episode for unit in sorted(by_unit) for episode in by_unit[unit]]


def _evaluate_unit(args):
    return evaluate_unit(*args)


def write_results(episodes: list[Episode], cfg: EvalConfig, out: Path, incomplete: str = "") -> None:
    """results.json and table.md; an `incomplete` run (why it stopped) keeps the episodes that
    finished in results.json, and its table.md says so instead of averaging what is missing."""
    records = [{k: v for k, v in asdict(e).items() if k != "path"} for e in episodes]
    report = {"config": asdict(cfg), "episodes": records} | ({"incomplete": incomplete} if incomplete else {})
    write_whole(out / "results.json", json.dumps(report, indent=1) + "\n")
    text = f"INCOMPLETE ({incomplete}): results.json holds the {len(records)} episodes that finished" \
        if incomplete else table(episodes, cfg)
    write_whole(out / "table.md", text + "\n")

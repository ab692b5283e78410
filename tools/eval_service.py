"""`cascade eval --through-service`: the deterministic condition again, through the real service.

Per (task, method, seed, demo seed) unit, exactly what `cascade eval` does in-process, but across
processes: the same training (same demo, same seed: the same weights), a fresh `cascade sim
--lockstep --seed DEMO_SEED` (a fresh world in the same scene, recording the same demo, as each
in-process unit does), `cascade serve`, and the episode loop
driven over Zenoh:
  sim/reset to the demo's start, invoke; when the service aborts a segment on the executor's
  verdict (its timeout, as in-process), sim/reset to the demo's state at the next stage's start
  (evaluate.stages) and invoke again from its first segment; after the last, this process answers
  20 states with zero velocity (the in-process evaluator's 1 s of holding still) and asks sim/task.
The lockstep driver waits for each state's answer (its timeout is raised so that a slow moment
never turns into an unanswered, zero-velocity step), so the whole run is a deterministic function
of the same inputs as in-process. `compare` lists every episode whose per-subgoal outcome, step
counts, resets or task success differ.
"""

import json
from dataclasses import asdict, replace
from pathlib import Path

import yaml

from robots.protocol import keys
from robots.protocol import messages as m
from robots.protocol.session import ZenohSettings, put
from service.client import Client
from service.executor import VERDICTS
from skills.cascade import Cascade
from skills.files import write_whole
from tools.evaluate import (SETTLE_S, EvalConfig, Episode, by_stage, evaluate_unit, next_stage, skill_name,
                            stages, units_of)
from tools.processes import free_endpoint, spawn, wait_for

ROBOT = "eval0"
CONDITION = "deterministic"
LOCKSTEP_TIMEOUT_S = 30.0
RATE_HZ = 20.0


class SimHandle:
    """This process's side of the lockstep sim: resets, the settle steps, the task report."""

    def __init__(self, client: Client):
        self.client, self.session = client, client.session
        self.latest: m.RobotState | None = None
        self._velocity = self.session.declare_publisher(keys.robot_key(ROBOT, keys.CMD_JOINT_VELOCITY))
        self._state = self.session.declare_subscriber(keys.robot_key(ROBOT, keys.STATE), self._on_state)

    def _on_state(self, sample) -> None:
        self.latest = m.decode(sample.payload.to_bytes(), m.RobotState)

    def _query(self, topic: str, cls, payload=None):
        return self.client.query(keys.robot_key(ROBOT, topic), cls, payload)

    def reset(self, demo_state: int) -> None:
        self._query(keys.SIM_RESET, m.DriverStatus, m.SimReset(demo_state=demo_state))

    def settle_and_judge(self, last_t: float) -> bool:
        """Hold still for SETTLE_S of robot time after the goal's last step (at robot time
        `last_t`, applied for one period), answering each state with zero, then the task."""
        judge_at = last_t + 1.0 / RATE_HZ + SETTLE_S - 1e-9
        answered = -1
        while True:
            state = wait_for(lambda: self.latest if self.latest and self.latest.seq > answered else None,
                             60, 0.001, "the next state")
            if state.t >= judge_at:   # the driver waits for this state's answer: the scene is still
                return self._query(keys.SIM_TASK, m.TaskReport).success
            answered = state.seq
            rest = [0.0] * len(state.joints.position)
            put(self._velocity, m.JointVelocityCommand(timestamp=m.now(), seq=state.seq, velocity=rest, ttl_s=0.2,
                                                       state_seq=state.seq))

    def close(self) -> None:
        self._state.undeclare()
        self._velocity.undeclare()


def run_episode(client: Client, sim: SimHandle, skill: str, stage: list[int]) -> tuple:
    """As tools/evaluate.run_episode: `stage` is each segment's stage (evaluate.stages)."""
    segments = len(stage)
    success, steps, resets, k = [False] * segments, [0] * segments, 0, 0
    sim.reset(0)
    while k < segments:
        final = client.wait(client.invoke(skill, ROBOT, start_segment=k), timeout=600)
        for j in range(k, segments):
            steps[j] = final.steps[j] if j < len(final.steps) else 0
        if final.state == "succeeded":
            success[k:] = [True] * (segments - k)
            break
        timed_out = final.segment   # the executor's verdict ended it there (a timeout, mostly)
        if final.state != "aborted" or not final.reason.startswith(VERDICTS):
            raise RuntimeError(f"{skill}: goal ended {final.state} ({final.reason}), not by the executor's verdict")
        success[k:timed_out] = [True] * (timed_out - k)
        resets += 1
        k = next_stage(stage, timed_out)
        if k < segments:
            sim.reset(stage[k])
    return (by_stage(success, stage, all), by_stage(steps, stage, sum), resets,
            bool(all(success) and resets == 0 and sim.settle_and_judge(final.t)))


def evaluate_unit_through_service(cfg: EvalConfig, unit: tuple, out: Path) -> list[Episode]:
    """One unit's deterministic episode through serve + sim; the cascade is trained in-process
    by `evaluate_unit` itself, so both paths run the very same weights."""
    t_i, m_i, seed, demo_seed = unit
    task, method = cfg.tasks[t_i], cfg.methods[m_i]
    store = out / "store"
    skill = skill_name(task, method, seed, demo_seed)
    endpoint = free_endpoint()
    # A loaded machine may starve the sim for a moment; in lockstep that only costs time, so the
    # service's silence watchdog is relaxed to the driver's own lockstep timeout.
    config = out / "eval-service.yaml"
    config.write_text(yaml.safe_dump({"robots": [ROBOT], "store": str(store), "log": {"dir": str(out / "logs")},
                                      "limits": {"state_timeout_s": LOCKSTEP_TIMEOUT_S}}))
    serve = ("serve", "--config", str(config), "--listen", endpoint)
    sim = ("sim", "--robot", ROBOT, "--task", task, "--seed", str(demo_seed), "--lockstep",
           "--rate", str(RATE_HZ), "--lockstep-timeout", str(LOCKSTEP_TIMEOUT_S), "--connect", endpoint)
    logs = out / "processes"
    logs.mkdir(parents=True, exist_ok=True)
    with spawn(*serve, log=logs / f"{skill}-serve.log"), spawn(*sim, log=logs / f"{skill}-sim.log"), \
            Client(ZenohSettings(connect=(endpoint,)), timeout=60) as client:
        wait_for(client.ready, 120, 0.1, "the service and the sim")
        handle = SimHandle(client)
        try:
            stage = stages(Cascade.load(store / skill))
            episodes = []
            for e in range(1):   # deterministic: one episode stands for all (see episodes_of)
                success, steps, resets, task_ok = run_episode(client, handle, skill, stage)
                episodes.append(Episode(task, method, CONDITION, seed, demo_seed, e, success, steps,
                                        [False] * len(success), resets, task_ok, []))
            return episodes
        finally:
            handle.close()


def compare(cfg: EvalConfig, out: Path) -> dict:
    """Every unit in-process and through the service (deterministic only); the differences.
    The service aborts a segment only on the executor's verdict (no stall judge), so the
    in-process side runs every timeout out too (no stall shortcut)."""
    cfg = replace(cfg, conditions=(CONDITION,), stop_stalled=False)
    rows = []
    for per_seed in (evaluate_unit(cfg, unit, out) for unit in units_of(cfg)):
        for unit, local, _, _ in per_seed:
            remote = evaluate_unit_through_service(cfg, unit, out)
            rows += _compared(local, remote)
    differ = [row for row in rows if not row["same"]]
    report = {"config": asdict(cfg), "episodes": rows, "different": len(differ)}
    write_whole(out / "service_comparison.json", json.dumps(report, indent=1) + "\n")
    return report


def _compared(local: list[Episode], remote: list[Episode]) -> list[dict]:
    """One row per episode pair: both sides' scores, and whether they agree."""
    fields = ("subgoal_success", "subgoal_steps", "resets", "task_success")
    return [{"in_process": {f: getattr(a, f) for f in fields}, "through_service": {f: getattr(b, f) for f in fields},
             "task": a.task, "method": a.method, "seed": a.seed, "demo_seed": a.demo_seed,
             "same": all(getattr(a, f) == getattr(b, f) for f in fields)} for a, b in zip(local, remote)]

"""A small `cascade eval` run end to end: real physics, real training, the executor in-process."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_eval_smoke_run_writes_results_table_and_plots(tmp_path):
    out = tmp_path / "eval"
    proc = subprocess.run([sys.executable, "-m", "tools", "eval", "--tasks", "ketchup", "--methods", "ours,bc",
                           "--conditions", "deterministic,perturbed", "--seeds", "1", "--episodes", "1",
                           "--epochs", "1500", "--out", str(out), "--quiet"],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    results = json.loads((out / "results.json").read_text())
    episodes = results["episodes"]
    assert len(episodes) == 4   # 1 deterministic + 1 perturbed, per method
    for e in episodes:
        assert len(e["subgoal_success"]) == 3 and len(e["subgoal_steps"]) == 3 and len(e["subgoal_contact"]) == 3
        assert all(ok for ok, contact in zip(e["subgoal_success"], e["subgoal_contact"]) if contact)
        assert all(0 < s <= 1000 for s in e["subgoal_steps"])
        if e["task_success"]:
            assert all(e["subgoal_success"]) and e["resets"] == 0
        assert e["resets"] == e["subgoal_success"].count(False)
    ours = [e for e in episodes if e["method"] == "ours" and e["condition"] == "deterministic"]
    assert ours[0]["subgoal_success"][0], "the stable cascade reaches its first subgoal in a noise-free world"
    table = (out / "table.md").read_text()
    assert "### deterministic" in table and "### perturbed" in table and "| ours |" in table
    assert (out / "demos" / "ketchup.hdf5").is_file()
    assert len(list((out / "plots").glob("*.png"))) == 4


def test_eval_rejects_unknown_names(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "tools", "eval", "--tasks", "pizza", "--out", str(tmp_path)],
                          cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "pizza" in proc.stderr


def test_a_stalled_subgoal_scores_as_the_timeout_it_would_become(tmp_path):
    """The stall shortcut against running every timeout out: same outcome, fewer steps."""
    import numpy as np

    from robots.kinematics import ArmModel
    from robots.pybullet_panda.config import SimConfig
    from robots.pybullet_panda.world import PandaWorld
    from service.executor import ExecutorConfig
    from tools.evaluate import MAX_STEPS, EvalConfig, record, run_episode, train_cascades

    model, executor_cfg = ArmModel.panda(), ExecutorConfig()
    with PandaWorld(SimConfig()) as world:
        expert = record(world, "square", 0, None)
        cascade, = train_cascades("square", expert.demo, "bc", [0], EvalConfig(epochs=1500), tmp_path)
        short = run_episode(world, model, cascade, expert, "noisy", np.random.default_rng(1), executor_cfg, True)
        full = run_episode(world, model, cascade, expert, "noisy", np.random.default_rng(1), executor_cfg, False)
    assert any(short.stalled), "the unsegmented BC arm stalls on square (pressed against the table)"
    assert (short.success, short.resets, short.task_success) == (full.success, full.resets, full.task_success)
    for k in range(len(short.steps)):
        assert not full.stalled[k]
        if short.stalled[k]:
            assert not short.success[k] and short.steps[k] < MAX_STEPS and full.steps[k] == MAX_STEPS
        else:
            assert short.steps[k] == full.steps[k]


def test_two_demo_seeds_give_an_episode_each_and_a_table_averaging_them(tmp_path):
    out = tmp_path / "eval"
    proc = subprocess.run([sys.executable, "-m", "tools", "eval", "--tasks", "ketchup", "--methods", "ours",
                           "--conditions", "deterministic", "--seeds", "1", "--episodes", "1", "--epochs", "300",
                           "--demo-seeds", "0-1", "--jobs", "1", "--out", str(out), "--quiet"],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    results = json.loads((out / "results.json").read_text())
    assert results["config"]["demo_seeds"] == [0, 1]
    episodes = results["episodes"]
    assert sorted(e["demo_seed"] for e in episodes) == [0, 1]
    total = 100 * sum(e["task_success"] for e in episodes) / 2
    spread = abs(episodes[0]["task_success"] - episodes[1]["task_success"]) * 50
    table = (out / "table.md").read_text()
    assert f"**{total:.0f} ± {spread:.0f}**" in table
    assert "over 2 (training seed, demo seed) pairs (1 training seed x 2 demo seeds: 0-1)" in table
    by_seed = {e["demo_seed"]: 100 * e["task_success"] for e in episodes}
    assert f"| ketchup | ours | deterministic | {by_seed[0]} | {by_seed[1]} |" in table
    assert sorted(p.name for p in (out / "demos").iterdir()) == ["ketchup_demo-seed0.hdf5", "ketchup_demo-seed1.hdf5"]
    assert len(list((out / "plots").glob("*.png"))) == 1
    assert {p.name for p in (out / "store").iterdir()} == {"ketchup-ours-s0", "ketchup-ours-s0-d1"}


def test_a_far_start_episode_begins_off_the_demo_start_inside_the_box(tmp_path):
    import numpy as np

    from robots.kinematics import ArmModel
    from robots.pybullet_panda.config import SimConfig
    from robots.pybullet_panda.world import PandaWorld
    from service.executor import ExecutorConfig
    from tools.conditions import CONDITIONS, START_BOX, START_TOLERANCE, WORKSPACE_HIGH, WORKSPACE_LOW, place_start
    from tools.evaluate import EvalConfig, record, run_episode, train_cascades

    far = CONDITIONS["far-start"]
    with PandaWorld(SimConfig()) as world:
        expert = record(world, "ketchup", 0, None)
        cascade, = train_cascades("ketchup", expert.demo, "ours", [0], EvalConfig(epochs=300), tmp_path)
        path = run_episode(world, ArmModel.panda(), cascade, expert, "far-start", np.random.default_rng(0),
                           ExecutorConfig()).path
        world.restore_state(expert.states[0])
        again = place_start(world, far, np.random.default_rng(0))     # the same episode's draw
        world.restore_state(expert.states[0])
        other = place_start(world, far, np.random.default_rng(1))
        reached = world.observe()["ee_pos"]
    start, demo_start = np.array(path[0]), expert.demo.positions[0]
    offset = start - demo_start
    assert np.all(np.abs(offset) <= START_BOX + START_TOLERANCE), offset
    assert np.linalg.norm(offset) > 0.01, "the episode started at the demo's start"
    assert np.all(start >= WORKSPACE_LOW) and np.all(start <= WORKSPACE_HIGH)
    assert np.linalg.norm(start - again) < START_TOLERANCE, "the start is not the episode generator's draw"
    assert np.linalg.norm(reached - other) < START_TOLERANCE and np.linalg.norm(other - again) > 0.01


def test_a_strong_push_drives_the_end_effector_twenty_centimetres_in_the_world(tmp_path):
    import numpy as np

    from robots.ik import solve
    from robots.kinematics import ArmModel
    from robots.pybullet_panda.config import SimConfig
    from robots.pybullet_panda.world import PandaWorld
    from service.executor import ExecutorConfig
    from tools.conditions import CONDITIONS, EpisodeDisturbance
    from tools.evaluate import record

    model, ik = ArmModel.panda(), ExecutorConfig().ik
    with PandaWorld(SimConfig()) as world:
        expert = record(world, "ketchup", 0, None)
        for seed in (0, 1):
            world.restore_state(expert.states[0])
            disturbance = EpisodeDisturbance(CONDITIONS["strong-push"], np.random.default_rng(seed), 20.0)
            before, pushed = None, 0
            for step in range(1, 80):
                state = world.observe()
                push = disturbance.shove(0, step, True, state["ee_pos"])
                if push is None and pushed:
                    break
                if push is not None:
                    before = state["ee_pos"] if before is None else before
                    pushed += 1
                world.apply(np.zeros(7) if push is None else solve(model, state["q"], push, np.zeros(3), ik).qdot, -1)
            travel = np.linalg.norm(world.observe()["ee_pos"] - before)
            assert pushed == 10 and 0.19 < travel < 0.21, travel


def test_a_split_stage_is_one_subgoal_and_an_abort_in_it_resets_to_the_next_stage(tmp_path):
    """A cascade whose segments were split (here by a tight fidelity tolerance) is scored per
    gripper stage, the paper's subgoals; an abort in any piece resets the scene to the next
    stage's start, the only states the expert saved."""
    import numpy as np

    from robots.kinematics import ArmModel
    from robots.pybullet_panda.config import SimConfig
    from robots.pybullet_panda.world import PandaWorld
    from service.executor import ExecutorConfig
    from tools.evaluate import EvalConfig, record, run_episode, stages, train_cascades

    model, cfg = ArmModel.panda(), EvalConfig(epochs=1500, train={"fidelity_splits": 1, "fidelity_tolerance": 0.006})
    with PandaWorld(SimConfig()) as world:
        expert = record(world, "square", 0, None)
        cascade, = train_cascades("square", expert.demo, "ours", [0], cfg, tmp_path)
        stage = stages(cascade)
        assert len(stage) > len(expert.states) and stage[-1] + 1 == len(expert.states)
        ok = run_episode(world, model, cascade, expert, "deterministic", np.random.default_rng(0), ExecutorConfig())
        hasty = ExecutorConfig(segment_timeout_factor=0.05, segment_timeout_min_s=0.5)
        aborted = run_episode(world, model, cascade, expert, "deterministic", np.random.default_rng(0), hasty)
    assert ok.success == [True] * len(expert.states) and ok.resets == 0 and ok.task_success
    assert len(ok.steps) == len(expert.states) and all(s > 0 for s in ok.steps)
    assert len(ok.by_contact) == len(expert.states)
    assert aborted.success == [False] * len(expert.states) and aborted.resets == len(expert.states)
    assert not aborted.task_success and not any(aborted.by_contact)
    assert all(0 < s <= 10 for s in aborted.steps), "each stage ran only its first piece, for its half-second timeout"


def test_a_failed_unit_keeps_what_finished_in_results_json_and_says_the_run_is_incomplete(tmp_path, monkeypatch):
    # No scripted expert fails on any scene measured, so the second unit's failure is injected.
    import pytest

    import tools.evaluate as evaluate
    from tools.cli.errors import ExpertFailed

    real, calls = evaluate._evaluate_unit, []

    def second_fails(args):
        calls.append(args[1])
        if len(calls) == 2:
            raise ExpertFailed("the scripted expert failed on ketchup (demo seed 1)")
        return real(args)

    monkeypatch.setattr(evaluate, "_evaluate_unit", second_fails)
    cfg = evaluate.EvalConfig(tasks=("ketchup",), methods=("bc",), conditions=("deterministic",), seeds=1,
                              episodes=1, epochs=200, demo_seeds=(0, 1))
    (tmp_path / "table.md").write_text("an earlier run's table\n")
    with pytest.raises(ExpertFailed):
        evaluate.evaluate(cfg, tmp_path, jobs=1)
    results = json.loads((tmp_path / "results.json").read_text())
    assert results["incomplete"] == "ExpertFailed: the scripted expert failed on ketchup (demo seed 1)"
    assert [(e["method"], e["demo_seed"]) for e in results["episodes"]] == [("bc", 0)]
    assert (tmp_path / "table.md").read_text().startswith("INCOMPLETE (ExpertFailed:")


def _interrupt_eval(out: Path, ready) -> str:
    """A parallel `cascade eval` given a terminal's Ctrl-C (SIGINT to its whole process group)
    once `ready(pid)`; checks it ends in one line, exit 130 and an incomplete results.json."""
    import os
    import signal
    import time

    proc = subprocess.Popen([sys.executable, "-m", "tools", "eval", "--tasks", "ketchup,square", "--methods", "ours",
                             "--conditions", "deterministic", "--seeds", "1", "--episodes", "1", "--epochs", "100000",
                             "--jobs", "2", "--out", str(out), "--quiet"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        deadline, there = time.monotonic() + 120, False
        while not there and time.monotonic() < deadline:
            there = ready(proc.pid) or time.sleep(0.01)
        assert there, "the eval never got there"
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130 and "Traceback" not in err, err
    assert err.strip().splitlines()[-1].startswith("interrupted")
    assert json.loads((out / "results.json").read_text())["incomplete"] == "interrupted"
    return err


def test_ctrl_c_during_a_parallel_eval_ends_in_one_line_and_an_incomplete_results_json(tmp_path):
    out = tmp_path / "eval"
    # Both workers past their start: each records its task's demo first.
    _interrupt_eval(out, lambda pid: len(list((out / "demos").glob("[!.]*.hdf5"))) >= 2)


def _spawned_workers(parent: int) -> list[int]:
    """The pids of `parent`'s multiprocessing workers (spawn_main in their command line)."""
    found = []
    for entry in Path("/proc").iterdir():
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            cmdline = (entry / "cmdline").read_bytes()
        except (OSError, ValueError, IndexError):
            continue
        if ppid == parent and b"spawn_main" in cmdline:
            found.append(int(entry.name))
    return found


def test_ctrl_c_while_the_workers_still_import_prints_no_traceback(tmp_path):
    import time

    out = tmp_path / "eval"

    def importing(pid: int) -> bool:
        if len(_spawned_workers(pid)) < 2:
            return False
        time.sleep(0.3)          # into their imports (seconds long), not past them: no demo recorded yet
        assert not list((out / "demos").glob("[!.]*.hdf5")) if (out / "demos").exists() else True
        return True

    _interrupt_eval(out, importing)

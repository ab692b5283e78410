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
        assert len(e["subgoal_success"]) == 3 and len(e["subgoal_steps"]) == 3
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
    from tools.evaluate import MAX_STEPS, EvalConfig, record, run_episode, train_cascade

    model, executor_cfg = ArmModel(), ExecutorConfig()
    with PandaWorld(SimConfig()) as world:
        expert = record(world, "square", 0, None)
        cascade = train_cascade("square", expert.demo, "bc", 0, EvalConfig(epochs=1500), tmp_path)
        short = run_episode(world, model, cascade, expert, "noisy", np.random.default_rng(1), executor_cfg, True)
        full = run_episode(world, model, cascade, expert, "noisy", np.random.default_rng(1), executor_cfg, False)
    success, steps, stalled, resets, task_ok, _ = short
    assert any(stalled), "the unsegmented BC arm stalls on square (pressed against the table)"
    assert (success, resets, task_ok) == (full[0], full[3], full[4])
    for k in range(len(steps)):
        assert not full[2][k]
        if stalled[k]:
            assert not success[k] and steps[k] < MAX_STEPS and full[1][k] == MAX_STEPS
        else:
            assert steps[k] == full[1][k]

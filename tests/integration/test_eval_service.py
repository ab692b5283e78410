"""The deterministic evaluation through the real service (serve + sim --lockstep as processes)
equals the in-process one, episode by episode: same subgoals, same step counts, same task."""

from tools.eval_service import compare
from tools.evaluate import EvalConfig


def test_through_the_service_equals_in_process(tmp_path):
    cfg = EvalConfig(tasks=("cheese",), methods=("ours",), conditions=("deterministic",), seeds=1, epochs=1000)
    report = compare(cfg, tmp_path)
    assert len(report["episodes"]) == 1
    row = report["episodes"][0]
    assert row["same"], row
    assert sum(row["in_process"]["subgoal_steps"]) > 100   # a real episode ran on both sides
    assert (tmp_path / "service_comparison.json").is_file()

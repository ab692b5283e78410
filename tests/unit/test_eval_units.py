"""tools.evaluate's units of work: every (task, method, seed) exactly once, slow methods first."""

from tools.evaluate import EvalConfig, units_of


def test_units_cover_every_task_method_and_seed_once_with_the_baselines_first():
    cfg = EvalConfig()
    units = units_of(cfg)
    assert sorted(units) == [(t, m, s) for t in range(5) for m in range(4) for s in range(3)]
    methods = [cfg.methods[m] for _, m, _ in units]
    first_segmented = min(i for i, name in enumerate(methods) if name in ("ours", "bc-seg"))
    assert set(methods[:first_segmented]) == {"bc", "snds"} and first_segmented == 30

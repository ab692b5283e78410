"""`cascade bench fidelity`: scenes recorded, cascades trained, every segment counted."""

from tools.bench_fidelity import TASKS, bench_fidelity


def test_every_segment_of_every_scene_is_measured_and_the_flags_agree():
    # fidelity_splits 0: the flows as first trained, so that every one of them is counted
    r = bench_fidelity(range(1), {"epochs": 40, "select_snapshots": 2, "fidelity_splits": 0}, jobs=1)
    assert r["scenes"] == len(TASKS) and r["policies"] == 3 * len(TASKS)   # every task has 3 segments
    # 40 epochs cannot follow a demo: every policy is flagged, and the counts say so
    assert r["beyond_tolerance"] + r["never_arrive"] >= len(r["flagged"]) == r["policies"]
    assert 0 < r["deviation_cm_median"] <= r["deviation_cm_p90"] <= r["deviation_cm_max"]

"""tools.evaluate's units of work: every (task, method, demo seed) exactly once (its training
seeds train together), slow methods first; the episodes' generator seeds; where demos and skills are stored."""

from pathlib import Path

import numpy as np

from skills.config import METHODS
from tools.conditions import CONDITIONS
from tools.evaluate import EvalConfig, demo_path, episode_seed, skill_name, units_of


def test_units_cover_every_task_method_and_seed_once_with_the_baselines_first():
    cfg = EvalConfig()
    units = units_of(cfg)
    assert sorted(units) == [(t, m, 0) for t in range(5) for m in range(4)]
    methods = [cfg.methods[m] for _, m, _ in units]
    first_segmented = min(i for i, name in enumerate(methods) if name in ("ours", "bc-seg"))
    assert set(methods[:first_segmented]) == {"bc", "snds"} and first_segmented == 10


def test_every_demo_seed_is_a_unit_of_its_own():
    cfg = EvalConfig(tasks=("ketchup", "wine"), methods=("ours", "bc"), seeds=2, demo_seeds=(3, 5, 6))
    units = units_of(cfg)
    assert len(units) == len(set(units)) == 2 * 2 * 3
    assert {u[2] for u in units} == {3, 5, 6}
    assert [cfg.methods[u[1]] for u in units[:6]] == ["bc"] * 6     # still slowest first


def test_the_default_table_draws_the_episodes_it_drew_before_demo_seeds_existed():
    # Before: np.random.default_rng([t_i, m_i, seed, c_i, e]), the indices into EvalConfig's lists.
    cfg = EvalConfig()
    for t_i, m_i, seed, c_i, e in [(0, 0, 0, 0, 0), (4, 3, 2, 2, 9), (1, 2, 0, 1, 3)]:
        keys = episode_seed(cfg.tasks[t_i], cfg.methods[m_i], seed, 0, cfg.conditions[c_i], e)
        assert keys == [t_i, m_i, seed, c_i, e]


def test_a_cell_run_alone_draws_what_it_draws_in_the_whole_table():
    # The seed is keyed by names: a run of `--methods bc-seg-paper --conditions far-start` gets
    # the draws that cell gets among every method and condition.
    whole = {(m, c): episode_seed("wine", m, 1, 7, c, 2) for m in METHODS for c in CONDITIONS}
    assert len(set(map(tuple, whole.values()))) == len(METHODS) * len(CONDITIONS)
    assert episode_seed("wine", "bc-seg-paper", 1, 7, "far-start", 2) == whole["bc-seg-paper", "far-start"]
    assert episode_seed("wine", "ours", 1, 7, "strong-push", 2)[1::2] == [0, 3, 7]   # method, condition, demo seed


def test_other_demo_seeds_draw_differently():
    draws = {d: tuple(np.random.default_rng(episode_seed("ketchup", "ours", 0, d, "perturbed", 1)).random(3))
             for d in range(4)}
    assert len(set(draws.values())) == 4


def test_demo_files_and_skill_names_are_per_scene_only_beyond_the_default():
    out = Path("out")
    assert demo_path(EvalConfig(), out, "ketchup", 0) == out / "demos" / "ketchup.hdf5"
    two = EvalConfig(demo_seeds=(0, 1))
    assert demo_path(two, out, "ketchup", 0) != demo_path(two, out, "ketchup", 1)
    assert skill_name("ketchup", "ours", 2) == skill_name("ketchup", "ours", 2, 0) == "ketchup-ours-s2"
    assert skill_name("ketchup", "ours", 2, 7) != skill_name("ketchup", "ours", 2, 0)


def test_training_settings_of_the_evaluation_reach_every_unit_but_its_own_flags_win(tmp_path):
    from skills.demo_io import example_demo_path, read_demo
    from tools.evaluate import train_cascades

    cfg = EvalConfig(epochs=20, train={"hidden": 8, "select_snapshots": 2, "epochs": 99, "method": "bc"})
    cascade, = train_cascades("ketchup", read_demo(example_demo_path()), "ours", [0], cfg, tmp_path)
    m = cascade.manifest
    assert m["structure"]["hidden"] == 8 and m["config"]["select_snapshots"] == 2
    assert (m["method"], m["config"]["epochs"]) == ("ours", 20)

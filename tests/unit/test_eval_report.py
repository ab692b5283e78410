"""tools.eval_report.table: cells average (training seed, demo seed) pairs; scenes listed per demo seed."""

from tools.evaluate import EvalConfig, Episode
from tools.eval_report import table

CFG = EvalConfig(tasks=("ketchup",), methods=("ours",), conditions=("noisy",), seeds=2, episodes=2)


def episode(seed, demo_seed, e, ok):
    return Episode("ketchup", "ours", "noisy", seed, demo_seed, e, [True, ok], [10, 20], [False, False],
                   0 if ok else 1, ok, [])


def test_one_demo_seed_gives_the_mean_and_std_over_training_seeds_as_before():
    # seed 0: 2 of 2 episodes succeed, seed 1: 1 of 2 -> rates 100 and 50 -> 75 ± 25
    episodes = [episode(0, 0, 0, True), episode(0, 0, 1, True), episode(1, 0, 0, True), episode(1, 0, 1, False)]
    text = table(episodes, CFG)
    assert "| ours | 100 ± 0 | 75 ± 25 | **75 ± 25** | 75 |" in text
    assert "over 2 (training seed, demo seed) pairs (2 training seeds x 1 demo seed: 0)" in text
    assert "2 per pair and condition" in text and "by demo seed" not in text


def test_cells_average_over_every_training_seed_and_demo_seed_pair_and_each_scene_is_listed():
    # demo seed 3 always succeeds, demo seed 4 never: four pairs, rates 100, 100, 0, 0 -> 50 ± 50
    episodes = [episode(s, d, e, d == 3) for s in (0, 1) for d in (3, 4) for e in (0, 1)]
    text = table(episodes, CFG)
    assert "**50 ± 50**" in text
    assert "over 4 (training seed, demo seed) pairs (2 training seeds x 2 demo seeds: 3-4)" in text
    assert "| task | method | condition | d3 | d4 |" in text and "| ketchup | ours | noisy | 100 | 0 |" in text


def test_subgoals_reached_by_contact_are_counted_per_method_and_condition():
    plain = episode(0, 0, 0, True)
    pressed = Episode("ketchup", "ours", "noisy", 0, 0, 1, [True, True], [10, 20], [False, False], 0, True, [],
                      [False, True])
    assert "by contact" not in table([plain, episode(1, 0, 0, True)], CFG)
    assert "rather than within eps, of those reached: ours noisy 1 of 4." in table([plain, pressed], CFG)

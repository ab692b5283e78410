"""The LASA benchmark on two shapes with few epochs, and the DTW it reports."""

import json

import numpy as np
import pytest

from skills import TrainConfig
from skills.errors import InvalidArgument
from tools.cli import main
from skills import snds
from skills.policy import Policy
from tools.lasa import METRICS, Shape, benchmark, copies, demo_uphill, dtw, load_shape, resample, table

SHAPES = ("GShape", "Worm")
EPOCHS = 200


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    out = tmp_path_factory.mktemp("lasa")
    # one round of fidelity splits at most: undertrained, every shape's flow strays
    cfg = TrainConfig(epochs=EPOCHS, select_snapshots=2, fidelity_splits=1)
    return benchmark(SHAPES, cfg, ablation=True, out=out), out


def test_table_has_a_row_per_shape_and_finite_numbers(results):
    res, out = results
    text = table(res)
    first = text.split("\n\n")[0]
    rows = [line for line in first.splitlines() if line.startswith("| ") and not line.startswith("| shape")]
    assert [r.split("|")[1].strip() for r in rows] == list(SHAPES) + ["mean"]
    for row in rows:
        cells = [c.strip() for c in row.strip("|").split("|")[1:]]
        assert len(cells) == 2 * len(METRICS) and all(np.isfinite(float(c)) for c in cells)
    assert (out / "lasa.md").read_text().strip() == text.strip()
    stored = json.loads((out / "lasa.json").read_text())
    assert set(stored["variants"]) == {"gamma=0.5", "gamma=1"}
    for variant in stored["variants"].values():
        assert set(variant["per_shape"]) == set(SHAPES)
        for m in variant["per_shape"].values():
            assert m["vel_rmse"] > 0 and m["dtw"] > 0 and len(m["dtw_per_demo"]) == 7
            assert m["pieces"] in (1, 2) and ("strayed" in m["summary"]) == (m["pieces"] == 2)
    for name in SHAPES:
        assert (out / f"lasa_{name}.png").stat().st_size > 10_000
    assert set(stored["copies"]) == set(SHAPES)
    for name in SHAPES:
        assert f"| {name} | " + " | ".join(f"{stored['variants'][v]['per_shape'][name]['dtw']:.2f}"
                                         for v in stored["variants"]) in text


def _shape(positions) -> Shape:
    t = np.linspace(0.0, 1.0, len(positions[0]))
    return Shape("synthetic", positions, [t] * len(positions), [np.gradient(p, t, axis=0) for p in positions], 1.0)


def test_copies_score_zero_where_the_demos_are_what_their_rule_makes_of_demo_0():
    s = np.linspace(0.0, 1.0, 120)[:, None]
    arc = np.concatenate([np.cos(3 * s), np.sin(3 * s)], axis=1) * (1.0 - s)   # an inward spiral
    offsets = [np.zeros(2), np.array([0.2, -0.1]), np.array([-0.15, 0.05])]
    translated = _shape([arc + (1.0 - s) * o for o in offsets])
    scores = copies(translated)
    assert scores["translated"] == pytest.approx(0.0, abs=1e-12)
    assert scores["demo 0"] > 0.03 and scores["parallel"] > 0.01 and scores["similar"] > 0.01
    assert copies(_shape([arc] * 3)) == dict.fromkeys(["demo 0", "translated", "parallel", "similar", "frame"], 0.0)
    turned = np.array([[0.0, -1.5], [1.5, 0.0]])                 # a quarter turn, 1.5 times as large
    assert copies(_shape([arc, arc @ turned.T]))["similar"] == pytest.approx(0.0, abs=1e-12)
    tangent = np.gradient(arc, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    closing = np.minimum(np.linalg.norm(arc, axis=1) / np.linalg.norm(arc[0]), 1.0)[:, None]
    beside = [arc + closing * (a * tangent + b * normal) for a, b in [(0.0, 0.0), (0.05, 0.1), (-0.1, -0.05)]]
    scores = copies(_shape(beside))
    assert scores["frame"] == pytest.approx(0.0, abs=1e-12) and scores["translated"] > 0.01


def test_stable_models_converge_from_random_starts_even_undertrained(results):
    res, _ = results
    for variant in res["variants"].values():
        for m in variant["per_shape"].values():
            assert m["converged"] == 1.0
            assert m["max_final_distance"] <= m["radius"]


def test_dtw_of_identical_paths_is_zero_and_of_a_shifted_line_is_the_shift():
    t = np.linspace(0, 1, 60)
    line = np.stack([10 * t, np.zeros_like(t)], axis=1)
    assert dtw(line, line) == 0.0
    assert dtw(line, line + [0.0, 0.3]) == pytest.approx(0.3)
    spacing = 10 / 59
    assert 2.0 <= dtw(line, line[::2] + [0.0, -2.0]) <= np.hypot(2.0, spacing)


def test_dtw_is_symmetric_and_ignores_timing():
    rng = np.random.default_rng(0)
    path = np.cumsum(rng.normal(size=(80, 2)), axis=0)
    other = np.cumsum(rng.normal(size=(50, 2)), axis=0)
    assert dtw(path, other) == pytest.approx(dtw(other, path))
    slow = np.repeat(path, 3, axis=0)
    assert dtw(path, slow) == 0.0
    assert 0.0 < dtw(path, path + [1.0, 1.0]) <= np.sqrt(2) + 1e-12


def test_resample_keeps_the_ends():
    path = np.array([[0.0, 0.0], [1.0, 2.0], [3.0, 3.0]])
    r = resample(path, 5)
    assert r.shape == (5, 2)
    np.testing.assert_allclose(r[[0, -1]], path[[0, -1]])


def test_lasa_shape_loads_seven_demos_ending_at_the_origin():
    shape = load_shape("Angle")
    assert len(shape.positions) == 7 and shape.positions[0].shape == (1000, 2)
    np.testing.assert_allclose(shape.demo.positions[-1], 0.0, atol=1e-9)
    assert shape.demo.dt == pytest.approx(shape.times[0][1] - shape.times[0][0])


def test_bad_input_is_a_typed_error():
    with pytest.raises(InvalidArgument):
        load_shape("NoSuchShape")
    with pytest.raises(InvalidArgument):
        benchmark(SHAPES, TrainConfig(method="bc", epochs=10), ablation=False)


def test_lasa_verb_without_ablation_takes_settings_from_a_yaml_file_that_flags_override(tmp_path, capsys):
    config, out = tmp_path / "lever.yaml", tmp_path / "lasa"
    config.write_text("tube_samples: 0\nalpha: 0.5\nepochs: 9000\n")
    assert main(["lasa", "--shapes", "Sine", "--epochs", "50", "--config", str(config), "--no-ablation", "--quiet",
                 "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "| Sine |" in printed and "gamma=1 " not in printed
    assert (out / "lasa.md").is_file() and (out / "lasa_Sine.png").is_file()
    recorded = json.loads((out / "lasa.json").read_text())["config"]
    assert (recorded["tube_samples"], recorded["alpha"], recorded["epochs"]) == (0, 0.5, 50)


def test_an_ablation_against_the_gamma_it_already_has_is_refused_not_dropped(tmp_path, capsys):
    config, out = tmp_path / "gamma1.yaml", tmp_path / "lasa"
    config.write_text("gamma: 1.0\n")
    assert main(["lasa", "--shapes", "Sine", "--epochs", "50", "--config", str(config), "--quiet",
                 "--out", str(out)]) == 2
    assert "pass --no-ablation" in capsys.readouterr().err and not (out / "lasa.json").exists()


def test_uphill_counts_the_demo_frames_that_v_forbids():
    """Any V here is convex with its minimum at the goal, so grad V . z >= V: a demo running
    straight out runs uphill everywhere, one running in at twice alpha's rate nowhere."""
    structure = snds.Structure(dim=2, hidden=8, stable=True)
    params = snds.init_params(structure, 1, np.random.default_rng(3))
    policy = Policy(structure, params, goal=[1.0, 2.0], length=5.0, duration=2.0)
    ray = np.array([1.0, 2.0]) + np.outer(np.linspace(4.0, 1.0, 50), [0.6, 0.8])
    inward = -2.0 * structure.alpha / policy.duration * (ray - policy.goal)
    assert demo_uphill(policy, ray, inward) == 0.0
    assert demo_uphill(policy, ray, -inward) == 1.0


def test_cascade_lasa_refuses_an_out_it_cannot_write_before_training(tmp_path, capsys):
    (tmp_path / "results").write_text("")
    assert main(["lasa", "--out", str(tmp_path / "results"), "--shapes", "Angle", "--quiet"]) == 2
    assert "a file is in the way" in capsys.readouterr().err


def test_cascade_lasa_refuses_an_unknown_setting_before_it_writes_anything(tmp_path, capsys):
    config, out = tmp_path / "lever.yaml", tmp_path / "lasa"
    config.write_text("tube_gian: 1\n")
    assert main(["lasa", "--shapes", "Sine", "--config", str(config), "--quiet", "--out", str(out)]) != 0
    assert "tube_gian" in capsys.readouterr().err and not out.exists()


@pytest.mark.parametrize("argv, said", [(["--shapes", "__class__"], "LASA has no shape '__class__'"),
                                        (["--shapes", "Sine", "Sine"], "Sine given more than once"),
                                        (["--reference-epochs", "0"], "--reference-epochs is for --reference")])
def test_lasa_flags_that_name_nothing_or_twice_are_refused(tmp_path, capsys, argv, said):
    from tools.cli import main

    assert main(["lasa", *argv, "--out", str(tmp_path / "out")]) == 2
    assert said in capsys.readouterr().err


def test_an_out_that_holds_an_earlier_lasa_run_is_refused_without_force(tmp_path, capsys):
    from tools.cli import main

    (tmp_path / "lasa.json").write_text("{}")
    assert main(["lasa", "--shapes", "Sine", "--out", str(tmp_path)]) == 2
    assert "holds an earlier run (lasa.json)" in capsys.readouterr().err
    assert (tmp_path / "lasa.json").read_text() == "{}"

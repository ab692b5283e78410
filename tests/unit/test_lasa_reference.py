"""The reference-SNDS comparison without the reference: a fake checkout whose NL_DS is a linear
field fitted in closed form stands in for it, so what is tested is the adapter (loading,
normalisation and its undoing, the shared metrics, the comparison), not the reference."""

import json
import logging
import sys
import textwrap

import numpy as np
import pytest

from skills.errors import InvalidArgument
from tools.cli import main
from skills.certificate import certificate_box, fixed_step_distances
from tools.lasa import field_fixed_step_distances, load_shape
from tools.lasa_reference import (ReferenceField, compare, comparison_table, load_reference,
                                  load_reference_results, reference_benchmark, write_comparison)

FAKE_NL_DS = '''
import logging
import numpy as np

logging.basicConfig(level=logging.INFO, force=True)   # as utils/log_config.py does; force: pytest
                                                      # has put its own handlers on the root logger

CALLS = []


class NL_DS:
    """xdot = -gain x, gain the ratio of the data's mean speed to its mean distance."""

    def __init__(self, network="nn", data_dim=2, gpu=True, eps=0.01, alpha=0.01, relaxed=False):
        self.settings = dict(network=network, data_dim=data_dim, gpu=gpu, eps=eps, alpha=alpha,
                             relaxed=relaxed)
        self.gain = None

    def fit(self, trajectory, velocity, n_epochs=200, batch_size=128, show_stats=True,
            trajectory_test=None, velocity_test=None, **kwargs):
        CALLS.append(dict(self.settings, n_epochs=n_epochs, trajectory=trajectory, velocity=velocity,
                          trajectory_test=trajectory_test))
        self.gain = np.linalg.norm(velocity, axis=1).mean() / np.linalg.norm(trajectory, axis=1).mean()

    def predict(self, trajectory):
        return -self.gain * trajectory.astype(np.float32)

    def lpf(self, x):
        """As the reference's: one point, V = g(x) - g(0) + eps |x|^2 with g's slope at 0 kept
        (here |x|^2 - x_0 / 2, negative inside the disc of radius 1/4 around (1/4, 0))."""
        x = np.asarray(x, dtype=np.float32).reshape(1, 2)
        return (x ** 2).sum(1, keepdims=True) - 0.5 * x[:, :1]
'''


def checkout(root, source):
    (root / "src").mkdir(parents=True)
    (root / "src" / "learn_nn_ds.py").write_text(textwrap.dedent(source))
    return root


@pytest.fixture(scope="module")
def fake(tmp_path_factory):
    return checkout(tmp_path_factory.mktemp("fake_reference"), FAKE_NL_DS)


def test_a_missing_checkout_is_a_typed_error_naming_the_expected_file(tmp_path):
    with pytest.raises(InvalidArgument, match=r"src/learn_nn_ds\.py is missing"):
        load_reference(tmp_path / "nowhere")


def test_an_import_failure_names_the_missing_module(tmp_path):
    broken = checkout(tmp_path / "broken", "import no_such_module_for_snds\n")
    with pytest.raises(InvalidArgument, match="no_such_module_for_snds"):
        load_reference(broken)


def test_loading_leaves_the_root_logger_and_sys_path_as_they_were(tmp_path):
    root = logging.getLogger()
    before = (list(root.handlers), root.level, list(sys.path))
    module = load_reference(checkout(tmp_path / "fresh", FAKE_NL_DS + "import sys\nsys.path.append('..')\n"))
    assert hasattr(module, "NL_DS")
    assert (list(root.handlers), root.level, list(sys.path)) == before


def test_the_field_undoes_both_scales():
    class Identity:
        def predict(self, Z):
            return Z.astype(np.float32)

    field = ReferenceField(Identity(), goal=[1.0, -2.0], position_scale=10.0, velocity_scale=3.0)
    np.testing.assert_allclose(field.velocity([[11.0, -2.0], [1.0, 3.0]]), [[3.0, 0.0], [0.0, 1.5]])


def test_fixed_steps_stop_at_the_goal_or_at_rest():
    class Model:
        def __init__(self, gain):
            self.gain = gain

        def predict(self, Z):
            return -self.gain * Z.astype(np.float32)

    starts = np.array([[6.0, 0.0], [1.0, -3.0]])      # 5 and 3 from the goal (1, 0)
    arrive = ReferenceField(Model(2.0), goal=[1.0, 0.0], position_scale=10.0, velocity_scale=10.0)
    assert np.all(field_fixed_step_distances(arrive, starts, 0.01, 1.0, 10.0) <= 1e-3)
    rest = ReferenceField(Model(0.0), goal=[1.0, 0.0], position_scale=10.0, velocity_scale=10.0)
    np.testing.assert_allclose(field_fixed_step_distances(rest, starts, 0.01, 1.0, 10.0), [5.0, 3.0])


def test_fixed_step_rollouts_stop_one_by_one_and_time_their_arrival():
    calls = []

    def velocity(z):                                  # the first start is at rest, the second decays
        calls.append(len(z))
        return -np.array([0.0, 1.0])[:len(z), None] * z if len(z) == 2 else -z

    final, first = fixed_step_distances(velocity, np.array([[1.0, 0.0], [0.0, 2.0]]), 0.01, 10_000, 1e-3)
    assert final[0] == 1.0 and final[1] <= 1e-3
    assert calls[0] == 2 and calls[-1] == 1            # the resting start left the batch
    assert first[1] == pytest.approx(np.log(2.0 / 1e-3), abs=0.3)   # |z| = 2 exp(-t) reaches 1e-3


@pytest.fixture(scope="module")
def reference(fake):
    return reference_benchmark(fake, ["Sine"], epochs=3, seed=0, quiet=True)


def test_the_adapter_trains_on_normalised_demo_0_with_the_reference_settings(fake, reference):
    call = load_reference(fake).CALLS[-1]
    settings = tuple(call[k] for k in ("network", "gpu", "alpha", "eps", "relaxed"))
    assert settings == ("snds", False, 0.01, 0.01, False)
    assert call["n_epochs"] == 3
    assert len(call["trajectory"]) + len(call["trajectory_test"]) == 1000 and len(call["trajectory_test"]) == 10
    assert np.linalg.norm(call["trajectory"], axis=1).max() <= 1.0 + 1e-12
    assert np.linalg.norm(call["velocity"], axis=1).max() <= 1.0 + 1e-12


def test_our_metrics_run_on_the_reference_in_data_units(reference):
    m = reference["per_shape"]["Sine"]
    assert len(m["dtw_per_demo"]) == 7 and np.all(np.isfinite(m["dtw_per_demo"]))
    assert m["dtw"] > 0 and m["vel_rmse"] > 0 and m["train_s"] >= 0
    assert m["converged_at_demo_rate"] == 1.0        # a linear stable field reaches every goal
    assert reference["settings"]["network"] == "snds" and reference["epochs"] == 3


def test_the_share_of_negative_lyapunov_values_is_measured_in_the_models_units(reference):
    shape = load_shape("Sine")
    lo, hi = certificate_box(np.vstack(shape.positions))
    goal = shape.positions[0][-1]
    scale = np.linalg.norm(shape.positions[0] - goal, axis=1).max()
    disc = np.pi * 0.25 ** 2 / np.prod((hi - lo) / scale)       # the fake's V < 0 there
    assert reference["per_shape"]["Sine"]["lyapunov_negative"] == pytest.approx(disc, rel=0.3)


def ours_with(dtw, vel_rmse):
    per_shape = {"Sine": {"dtw": dtw, "vel_rmse": vel_rmse, "converged_at_demo_rate": 1.0}}
    return {"shapes": ["Sine"], "epochs": 7, "variants": {"gamma=0.5": {"per_shape": per_shape}}}


def test_the_comparison_names_the_shapes_where_ours_is_above(reference, tmp_path):
    ref = reference["per_shape"]["Sine"]
    worse = compare(ours_with(ref["dtw"] + 1.0, ref["vel_rmse"] - 1.0), reference)
    assert worse["ours_above_reference"] == {"dtw": ["Sine"], "vel_rmse": []}
    assert worse["per_shape"]["Sine"]["dtw"]["reference"] == ref["dtw"]
    text = comparison_table(worse)
    assert "| Sine |" in text and "in DTW: Sine" in text and "in vel RMSE: none" in text
    assert "its default settings (tools/lasa_reference.py)." in text
    held = compare(ours_with(1.0, 1.0), reference | {"settings": reference["settings"] | {"lyapunov": "bregman"}})
    assert held["reference_changed_settings"] == {"lyapunov": "bregman"}
    assert "its default settings (tools/lasa_reference.py), but lyapunov: bregman." in comparison_table(held)
    paths = write_comparison(reference, worse, tmp_path / "out")
    assert [p.name for p in paths] == ["lasa_reference.md", "lasa_reference.json"]
    assert all(p.stat().st_size > 0 for p in paths)


def test_the_verb_fails_early_on_a_bad_reference_path_or_epoch_count(fake, tmp_path, capsys):
    common = ["lasa", "--shapes", "Sine", "--quiet", "--out", str(tmp_path / "out"), "--reference"]
    assert main(common + [str(tmp_path / "nowhere")]) != 0
    assert "learn_nn_ds.py is missing" in capsys.readouterr().err
    assert main(common + [str(fake), "--reference-epochs", "0"]) != 0
    assert "at least 1 training epoch" in capsys.readouterr().err
    assert main(common + [str(fake), "--reference-results", str(tmp_path / "earlier.json")]) != 0
    assert "give one" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_the_verb_prints_and_writes_the_comparison(fake, reference, tmp_path, capsys, monkeypatch):
    import tools.cli.lasa as verb
    ref = reference["per_shape"]["Sine"]
    monkeypatch.setattr(verb, "benchmark", lambda *args: ours_with(ref["dtw"] - 1.0, ref["vel_rmse"] + 1.0))
    monkeypatch.setattr(verb, "table", lambda results: "ours' table")        # ours is tested in test_lasa
    out = tmp_path / "out"
    assert main(["lasa", "--shapes", "Sine", "--quiet", "--out", str(out), "--reference", str(fake),
                 "--reference-epochs", "2"]) == 0
    printed = capsys.readouterr().out
    assert "| Sine |" in printed and "in DTW: none" in printed and "in vel RMSE: Sine" in printed
    stored = json.loads((out / "lasa_reference.json").read_text())
    assert stored["reference"]["epochs"] == 2 and stored["comparison"]["ours_above_reference"]["vel_rmse"] == ["Sine"]


def test_stored_reference_figures_are_compared_without_training_it_again(fake, reference, tmp_path, capsys,
                                                                        monkeypatch):
    import tools.cli.lasa as verb
    ref = reference["per_shape"]["Sine"]
    monkeypatch.setattr(verb, "benchmark", lambda *args: ours_with(ref["dtw"] + 1.0, ref["vel_rmse"] + 1.0))
    monkeypatch.setattr(verb, "table", lambda results: "ours' table")
    monkeypatch.setattr(verb, "reference_benchmark", lambda *args: pytest.fail("the reference was trained"))
    earlier = write_comparison(reference, compare(ours_with(1.0, 1.0), reference), tmp_path / "earlier")[1]
    out = tmp_path / "out"
    assert main(["lasa", "--shapes", "Sine", "--quiet", "--out", str(out), "--reference-results", str(earlier)]) == 0
    assert "in DTW: Sine" in capsys.readouterr().out
    stored = json.loads((out / "lasa_reference.json").read_text())
    assert stored["reference"]["per_shape"]["Sine"] == ref and stored["reference"]["sources"] == [str(earlier)]


def test_a_comparison_written_over_its_own_stored_figures_keeps_the_shapes_not_asked_for(reference, tmp_path,
                                                                                          monkeypatch, capsys):
    import tools.cli.lasa as verb
    ref = reference["per_shape"]["Sine"]
    monkeypatch.setattr(verb, "benchmark", lambda *args: ours_with(ref["dtw"], ref["vel_rmse"]))
    monkeypatch.setattr(verb, "table", lambda results: "ours' table")
    both = reference | {"per_shape": {"Sine": ref, "GShape": ref | {"dtw": 9.0}}}
    stored = write_comparison(both, compare(ours_with(1.0, 1.0), both), tmp_path)[1]
    assert main(["lasa", "--shapes", "Sine", "--quiet", "--out", str(tmp_path), "--reference-results", str(stored)]) == 0
    kept = json.loads(stored.read_text())
    assert kept["reference"]["per_shape"]["GShape"]["dtw"] == 9.0 and list(kept["comparison"]["per_shape"]) == ["Sine"]


def test_stored_reference_figures_must_cover_the_shapes_and_be_readable(reference, tmp_path):
    earlier = write_comparison(reference, compare(ours_with(1.0, 1.0), reference), tmp_path)[1]
    with pytest.raises(InvalidArgument, match="no reference figures for GShape"):
        load_reference_results([earlier], ["Sine", "GShape"])
    (tmp_path / "bad.json").write_text("{\"reference\": 3}")
    with pytest.raises(InvalidArgument, match="bad.json: not a lasa_reference.json"):
        load_reference_results([tmp_path / "bad.json"], ["Sine"])
    with pytest.raises(InvalidArgument, match="no such reference results file"):
        load_reference_results([tmp_path / "missing.json"], ["Sine"])
    stored = json.loads(earlier.read_text())
    for name, per_shape in (("list.json", ["Sine"]), ("text.json", "Sine"), ("flat.json", {"Sine": 1.5})):
        stored["reference"]["per_shape"] = per_shape
        (tmp_path / name).write_text(json.dumps(stored))
        with pytest.raises(InvalidArgument, match=f"{name}: its per_shape is not a mapping"):
            load_reference_results([tmp_path / name], ["Sine"])
    # Well-formed but without the figures: a KeyError, AttributeError or TypeError traceback after training.
    for name, change in (("empty.json", {"per_shape": {"Sine": {}}}), ("settings.json", {"settings": []}),
                         ("text-dtw.json", {"per_shape": {"Sine": {"dtw": "x", "vel_rmse": 1.0,
                                                                   "converged_at_demo_rate": 1.0}}})):
        (tmp_path / name).write_text(json.dumps({"reference": reference | change}))
        with pytest.raises(InvalidArgument, match=f"{name}: (shape Sine has no number|its settings are not)"):
            load_reference_results([tmp_path / name], ["Sine"])
    (tmp_path / "deep.json").write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(InvalidArgument, match="deep.json: not a lasa_reference.json"):
        load_reference_results([tmp_path / "deep.json"], ["Sine"])


def test_stored_reference_figures_of_other_settings_or_seeds_are_not_merged(reference, tmp_path):
    def stored(name, **changes):
        path = tmp_path / name
        path.write_text(json.dumps({"reference": reference | changes}))
        return path

    first = stored("first.json")
    assert load_reference_results([first, stored("same.json")], ["Sine"])["per_shape"]["Sine"] == \
        reference["per_shape"]["Sine"]
    for name, changes in [("seed.json", {"seed": reference["seed"] + 1}), ("epochs.json", {"epochs": 1}),
                          ("settings.json", {"settings": reference["settings"] | {"lyapunov": "bregman"}})]:
        with pytest.raises(InvalidArgument, match=f"{name}: the reference was run with other settings"):
            load_reference_results([first, stored(name, **changes)], ["Sine"])

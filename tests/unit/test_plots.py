"""Plots of a stored cascade: files exist, decode, and are real images; the `plot` verb."""

import matplotlib.axes
import matplotlib.image as mpimg
import numpy as np
import pytest

from skills import TrainConfig, learn
from skills.demo_io import example_demo_path
from skills.errors import InvalidArgument
from tools.cli import main
from tools.plots import plane_basis, plot_rollouts, plot_segment_fields

MIN_BYTES = 10_000


def _store_cascade(store, example_demo, method):
    trained = learn.train(example_demo, TrainConfig(method=method, epochs=200))
    return learn.save(trained, store, f"pick-{method}", example_demo_path())


@pytest.fixture(scope="module")
def store(tmp_path_factory, example_demo):
    root = tmp_path_factory.mktemp("store")
    _store_cascade(root, example_demo, "ours")
    return root


def _check_png(path):
    assert path.is_file() and path.stat().st_size > MIN_BYTES
    image = mpimg.imread(path)
    assert image.ndim == 3 and image.shape[0] > 200 and image.shape[1] > 200
    assert np.ptp(image[..., :3]) > 0.5


def test_rollouts_and_fields_of_a_stable_cascade(store, tmp_path):
    from skills import Cascade

    cascade = Cascade.load(store / "pick-ours")
    rollouts = plot_rollouts(cascade, tmp_path)
    fields = plot_segment_fields(cascade, tmp_path)
    assert [p.name for p in rollouts] == ["rollouts.png"]
    assert [p.name for p in fields] == [f"segment_{k}_field.png" for k in range(len(cascade.segments))]
    for path in rollouts + fields:
        _check_png(path)


def test_behaviour_cloning_fields_have_no_lyapunov_contours(store, tmp_path, example_demo, monkeypatch):
    from skills import Cascade

    drawn = []
    contour = matplotlib.axes.Axes.contour
    monkeypatch.setattr(matplotlib.axes.Axes, "contour", lambda self, *a, **k: drawn.append(a) or contour(self, *a, **k))
    plot_segment_fields(Cascade.load(store / "pick-ours"), tmp_path / "ours")
    assert drawn, "a stable cascade's fields have contours of V"
    drawn.clear()
    cascade = _store_cascade(tmp_path / "store", example_demo, "bc-seg")
    paths = plot_segment_fields(cascade, tmp_path / "plots")
    assert [p.name for p in paths] == [f"segment_{k}_field.png" for k in range(len(cascade.segments))]
    assert drawn == []
    for path in paths:
        _check_png(path)


def test_explicit_starts_must_match_the_dimension(store, tmp_path):
    from skills import Cascade

    cascade = Cascade.load(store / "pick-ours")
    with pytest.raises(InvalidArgument):
        plot_rollouts(cascade, tmp_path, starts=np.zeros((2, 2)))
    start = cascade.demo_positions[:1] + 0.01
    _check_png(plot_rollouts(cascade, tmp_path, starts=start)[0])


def test_plane_basis_is_orthonormal_and_spans_a_planar_path():
    t = np.linspace(0, 1, 50)
    frames = np.stack([t, np.sin(3 * t), np.zeros_like(t)], axis=1) @ np.array(
        [[1, 0, 0], [0, np.cos(0.4), np.sin(0.4)], [0, -np.sin(0.4), np.cos(0.4)]])
    basis = plane_basis(frames)
    np.testing.assert_allclose(basis @ basis.T, np.eye(2), atol=1e-12)
    centred = frames - frames.mean(axis=0)
    np.testing.assert_allclose((centred @ basis.T) @ basis, centred, atol=1e-9)
    np.testing.assert_array_equal(plane_basis(frames[:, :2]), np.eye(2))


def test_plot_verb_writes_both_kinds_and_accepts_a_version(store, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["plot", "pick-ours/1", "--store", str(store), "--out", str(out)]) == 0
    printed = capsys.readouterr().out.split()
    assert str(out / "rollouts.png") in printed and str(out / "segment_0_field.png") in printed
    for name in printed:
        _check_png(out / name.rsplit("/", 1)[-1])


def test_plot_verb_reports_a_missing_skill(tmp_path, capsys):
    assert main(["plot", "nothing", "--store", str(tmp_path), "--out", str(tmp_path / "o")]) == 3
    assert "NotFound" in capsys.readouterr().err


def test_plot_verb_refuses_an_out_that_is_a_file_before_drawing_and_leaves_no_partial(store, tmp_path, capsys):
    taken = tmp_path / "taken"
    taken.write_text("mine")
    assert main(["plot", "pick-ours/1", "--store", str(store), "--out", str(taken)]) == 2
    assert "a file is in the way" in capsys.readouterr().err and taken.read_text() == "mine"
    out = tmp_path / "out"
    assert main(["plot", "pick-ours/1", "--store", str(store), "--out", str(out)]) == 0
    assert not [p for p in out.iterdir() if "partial" in p.name]      # each PNG written whole, then renamed


def test_a_long_title_is_wrapped_inside_the_figure():
    # An abort reason ran off both edges of the PNG: the limit and its numbers, the part that says why.
    from tools.plots import new_figure, suptitle

    fig = new_figure(2)
    reason = "SEGMENT_TIMEOUT: segment 0 of 4 did not reach its subgoal within 8.55 s (max of 3 x its demo's 2.85 s and 5 s)"
    suptitle(fig, f"panda0: weak v1, goal 03938e50a0aa, aborted: {reason}")
    renderer = fig.canvas.get_renderer()
    box = fig._suptitle.get_window_extent(renderer)
    assert box.x0 >= 0 and box.x1 <= fig.get_figwidth() * fig.dpi
    assert fig._suptitle.get_text().replace("\n", " ").endswith("2.85 s and 5 s)")

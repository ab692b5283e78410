"""Model selection among restarts and snapshots by how well a policy's rollout tracks its demo."""

from dataclasses import replace

import numpy as np
import pytest

from skills import TrainConfig, learn
from skills.errors import ConfigError
from skills.polyline import distance
from skills.selection import NOT_REACHED, tracking_errors
from skills.train import select_snapshot


def test_distance_to_a_polyline_is_to_its_nearest_span():
    vertices = np.array([[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]])
    points = np.array([[[0.5, 0.2], [1.3, 0.5], [2.0, 2.0], [-1.0, 0.0]]])
    np.testing.assert_allclose(distance(points, vertices), [[0.2, 0.3, np.sqrt(2.0), 1.0]])


def test_the_lowest_loss_wins_among_snapshots_that_track_alike():
    # (snapshots, restarts, K): policy 0's best tracker (0.010) is beaten on loss by a snapshot
    # 2 mm worse; policy 1's lowest loss tracks 5 cm off and is not eligible.
    tracking = np.array([[[0.010, 0.02], [0.040, 0.09]],
                         [[0.012, 0.07], [0.030, 0.02]]])
    losses = np.array([[[0.50, 0.30], [0.01, 0.01]],
                       [[0.20, 0.40], [0.90, 0.25]]])
    snap, restart = select_snapshot(tracking, losses, slack=0.003)
    assert (snap.tolist(), restart.tolist()) == ([1, 1], [0, 1])


def test_fit_keeps_a_snapshot_that_tracks_the_demo_and_records_it(tmp_path, small_demo):
    cfg = TrainConfig(epochs=1000, restarts=2, select_snapshots=4)   # 400 epochs: not every rollout arrives yet
    trained = learn.train(small_demo, cfg)
    fit = trained.fit
    assert fit.candidates.shape == (4, 2, 3)
    assert np.all(fit.tracking <= fit.candidates.reshape(8, 3).min(0) + cfg.select_slack + 1e-12)
    assert set(fit.epoch.tolist()) <= {250, 500, 750, 1000} and set(fit.restart.tolist()) <= {0, 1}
    # the kept parameters are the ones scored: re-scoring them gives the recorded error
    sets = [learn.training_set(p, small_demo.dt, cfg) for p in learn.pieces(small_demo, trained.segments, cfg)]
    structure = learn.structure_for(cfg, 3)
    np.testing.assert_allclose(tracking_errors(fit.params, structure, sets, cfg.switch_radius), fit.tracking)
    assert np.all(fit.tracking < NOT_REACHED)
    manifest = learn.save(trained, tmp_path, "sel").manifest
    selection = manifest["policies"][0]["selection"]
    assert selection["restart"] == int(fit.restart[0]) and selection["epoch"] == int(fit.epoch[0])
    assert manifest["config"]["restarts"] == 2


def test_one_restart_one_snapshot_is_plain_training(small_demo):
    cfg = TrainConfig(epochs=200, restarts=1, select_snapshots=1)
    fit = learn.train(small_demo, cfg).fit
    assert fit.epoch.tolist() == [200, 200, 200] and fit.restart.tolist() == [0, 0, 0]


@pytest.mark.parametrize("key, value", [("restarts", 0), ("select_snapshots", 0), ("select_slack", -1.0)])
def test_selection_settings_are_validated(key, value):
    with pytest.raises(ConfigError, match=key):
        replace(TrainConfig(), **{key: value})

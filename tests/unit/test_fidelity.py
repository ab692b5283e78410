"""Demo fidelity: the learned flow's rollout against its demo piece, in metres and world frame."""

import json
from dataclasses import replace

import numpy as np
import pytest

from skills import Cascade, TrainConfig, cascade_fidelity, learn, polyline
from skills.artifact import write_artifact
from skills.errors import ConfigError, InvalidArgument
from skills.fidelity import Fidelity, fidelity
from skills.store import publish
from tools.cli.train import fidelity_warnings, render_summary

DT = 0.05
RADIUS = 0.008
A, P, B = np.array([0.0, 0.0, 0.0]), np.array([0.1, 0.05, 0.0]), np.array([0.4, 0.0, 0.0])


class Toward:
    """A policy-like flow: xdot = gain (target - x), so forward Euler runs straight at `target`.
    `goal` is the subgoal it was meant to reach (the executor's switching test)."""

    def __init__(self, goal, gain=2.0, target=None):
        self.goal = np.asarray(goal, dtype=np.float64)
        self.target = self.goal if target is None else np.asarray(target, dtype=np.float64)
        self.gain = gain

    def velocity(self, X):
        return self.gain * (self.target - np.asarray(X))


class Constant:
    """Constant velocity, too slow to arrive: shows where the rollout horizon ends."""

    def __init__(self, goal, velocity):
        self.goal, self.v = np.asarray(goal, dtype=np.float64), np.asarray(velocity, dtype=np.float64)

    def velocity(self, X):
        return np.broadcast_to(self.v, np.shape(X))


def line(a, b, frames):
    return a + np.linspace(0.0, 1.0, frames)[:, None] * (b - a)


def detour():
    """A -> P (10 spans) -> B (30 spans): P, 5 cm off the chord AB, is frame 10 of 40."""
    return np.concatenate([line(A, P, 11), line(P, B, 31)[1:]])


def test_the_polyline_helper_gives_distance_and_where_on_the_nearest_span(monkeypatch):
    vertices = np.array([[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]])
    points = np.array([[[0.5, 0.2], [1.3, 0.5], [2.0, 2.0], [-1.0, 0.0]]])
    distance, where = polyline.nearest(points, vertices)
    np.testing.assert_allclose(distance, [[0.2, 0.3, np.sqrt(2.0), 1.0]])
    np.testing.assert_allclose(where, [[0.5, 1.5, 2.0, 0.0]])
    np.testing.assert_allclose(polyline.point_at(vertices[0], 1.5), [1.0, 0.5])
    monkeypatch.setattr(polyline, "BLOCK", 1)          # one point per block: same answer
    np.testing.assert_allclose(polyline.nearest(points, vertices)[0], distance)


def test_a_straight_policy_along_a_detour_demo_misses_the_detour_peak():
    f = fidelity(Toward(B), detour(), DT, RADIUS, start_time=1.0)
    # the rollout runs along the chord AB; the demo's farthest frame from it is P, 5 cm off
    assert f.max_deviation_m == pytest.approx(0.05, abs=1e-9)
    np.testing.assert_allclose(f.at, P, atol=1e-12)
    assert f.at_fraction == pytest.approx(10 / 40) and f.at_time_s == pytest.approx(1.0 + 10 * DT)
    assert f.reached and f.final_distance_m <= RADIUS
    assert 0.0 < f.mean_deviation_m < f.max_deviation_m


def test_a_policy_that_follows_the_demo_has_no_deviation_though_it_stops_at_the_switch_radius():
    f = fidelity(Toward(B), line(A, B, 41), DT, RADIUS)
    assert f.reached and f.max_deviation_m < 1e-12 and f.mean_deviation_m < 1e-12


def test_a_policy_that_settles_beside_the_subgoal_is_not_reached_and_strays_there():
    beside = B + np.array([0.0, 0.03, 0.0])
    f = fidelity(Toward(B, target=beside), line(A, B, 41), DT, RADIUS)
    # the rollout settles on `beside`, 3 cm from the demo's last frame, the nearest demo point
    assert not f.reached and f.final_distance_m == pytest.approx(0.03, abs=1e-5)
    assert f.max_deviation_m == pytest.approx(0.03, abs=1e-5)
    np.testing.assert_allclose(f.at, B, atol=1e-5)
    assert f.at_fraction == pytest.approx(1.0, abs=1e-5)


def test_the_rollout_lasts_three_piece_durations():
    # 40 frames of 0.05 s: 2 s a duration; at 1/6 of the chord a duration, 3 durations reach half way
    f = fidelity(Constant(B, (B - A) / (6 * 40 * DT)), line(A, B, 41), DT, RADIUS)
    assert not f.reached and f.final_distance_m == pytest.approx(0.2, abs=1e-9)
    assert f.max_deviation_m == pytest.approx(0.2, abs=1e-9) and f.at_fraction == pytest.approx(1.0)


def test_a_start_inside_the_switch_ball_has_nothing_to_run():
    # the executor switches at once: the demo inside the ball is never followed, so not compared
    f = fidelity(Toward(B), line(B - [0.005, 0, 0], B, 5), DT, RADIUS)
    assert f.reached and f.final_distance_m == pytest.approx(0.005) and f.max_deviation_m == 0.0


@pytest.mark.parametrize("call", [
    lambda: fidelity(Toward(B), B[None], DT, RADIUS),                  # one frame
    lambda: fidelity(Toward(B), line(A, B, 5)[:, :2], DT, RADIUS),     # wrong dimension
    lambda: fidelity(Toward(P), line(A, B, 5), DT, RADIUS),            # not this policy's piece
    lambda: fidelity(Toward(B), line(A, B, 5), 0.0, RADIUS),
    lambda: fidelity(Toward(B), line(A, B, 5), DT, -1.0),
])
def test_bad_arguments_are_refused(call):
    with pytest.raises(InvalidArgument):
        call()


def test_a_record_round_trips_through_json():
    f = fidelity(Toward(B), detour(), DT, RADIUS)
    record = json.loads(json.dumps(dict(f.to_dict(), tolerance_m=0.02)))
    assert Fidelity.from_dict(record) == f
    assert f.within(0.06) and not f.within(0.04)
    assert not replace(f, reached=False).within(1.0)


@pytest.mark.parametrize("value", [0, 0.0, -0.01])
def test_the_tolerance_must_be_positive(value):
    with pytest.raises(ConfigError, match="fidelity_tolerance"):
        replace(TrainConfig(), fidelity_tolerance=value)


@pytest.mark.parametrize("method, pieces", [("ours", 3), ("snds", 1)])
def test_training_measures_every_policy_and_the_manifest_keeps_it(tmp_path, small_demo, method, pieces):
    trained = learn.train(small_demo, TrainConfig(method=method, epochs=300, fidelity_tolerance=0.03))
    assert len(trained.fidelity) == pieces
    cascade = learn.save(trained, tmp_path, method)
    stored = [p["fidelity"] for p in cascade.manifest["policies"]]
    assert [s["tolerance_m"] for s in stored] == [0.03] * pieces
    # the stored record is what the loaded cascade gives again, each piece at its place in the demo
    again = cascade_fidelity(Cascade.load(cascade.path))
    assert len(again) == pieces
    for record, f in zip(stored, again):
        expected = dict(f.to_dict(), tolerance_m=0.03)
        np.testing.assert_allclose(record.pop("at"), expected.pop("at"))
        assert record == pytest.approx(expected)
    ends = [s.end for s in trained.segments] if method == "ours" else [trained.segments[-1].end]
    starts = [s.start for s in trained.segments] if method == "ours" else [0]
    for f, first, last in zip(again, starts, ends):
        assert first * small_demo.dt - 1e-9 <= f.at_time_s <= last * small_demo.dt + 1e-9
        assert f.at_time_s == pytest.approx(first * small_demo.dt + f.at_fraction * (last - first) * small_demo.dt)


def test_the_summary_shows_where_and_warns_beyond_the_tolerance(tmp_path, small_demo):
    manifest = learn.manifest_of(learn.train(small_demo, TrainConfig(epochs=200)), "pick", 1, None, 0)
    manifest["policies"][1]["fidelity"] = dict(
        max_deviation_m=0.013, mean_deviation_m=0.004, at=[0.43, -0.12, 0.2], at_time_s=1.55, at_fraction=0.62,
        reached=True, final_distance_m=0.005, tolerance_m=0.01)
    manifest["policies"][2]["fidelity"] = dict(manifest["policies"][1]["fidelity"], max_deviation_m=0.004,
                                               reached=False, final_distance_m=0.021)
    manifest["policies"][0]["fidelity"] = dict(manifest["policies"][2]["fidelity"], reached=True)
    table = render_summary(manifest)
    assert "dev 1.3 cm @ 62% (0.43, -0.12, 0.20)  " in table.splitlines()[4]
    assert "dev 0.4 cm @ 62% (0.43, -0.12, 0.20), stops 2.1 cm short" in table.splitlines()[5]
    assert fidelity_warnings(manifest) == [
        "WARNING segment 1: its rollout strays 1.3 cm from the demo (tolerance 1 cm) at 62% of its "
        "duration, t = 1.55 s, near (0.43, -0.12, 0.20)",
        "WARNING segment 2: its rollout does not reach its subgoal (stops 2.1 cm from it)"]


def test_an_artifact_from_before_fidelity_loads_and_shows_n_a(tmp_path, small_demo):
    trained = learn.train(small_demo, TrainConfig(epochs=200))
    manifest = learn.manifest_of(trained, "old", 1, None, 0)
    for p in manifest["policies"]:
        del p["fidelity"]
    path = publish(tmp_path, "old", lambda d, v: write_artifact(d, manifest, trained.policies,
                                                                 small_demo.positions, small_demo.gripper))
    cascade = Cascade.load(path)
    rows = render_summary(cascade.manifest).splitlines()[3:]
    assert len(rows) == 3 and all(" n/a " in r and r.endswith("ok") for r in rows)
    assert fidelity_warnings(cascade.manifest) == []
    assert len(cascade_fidelity(cascade)) == 3     # and it can still be measured after the fact

"""`cascade replay --rerun` on a log written here: exact by default, `tolerance` for the last bits."""

from pathlib import Path

import msgspec
import pytest

from robots.kinematics import ArmModel
from robots.protocol import keys
from robots.protocol import messages as m
from service.executor import Executor, ExecutorConfig
from service.catalog import Catalog
from service.recorder import Recorder, create_new
from service.logfile import read_messages
from service.rerun import describe, rerun
from service.observation import observation
from skills import TrainConfig, learn, read_demo
from skills.demo_io import example_demo_path
from skills.errors import InvalidArgument, NotFound

ROBOT, GOAL = "panda0", "g1"


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    store = tmp_path_factory.mktemp("store")
    learn.save(learn.train(read_demo(example_demo_path()), TrainConfig(epochs=300)), store, "pick")
    return store


def _log(path, store, nudge: float = 0.0, at: int = 5, then_restarted: bool = False, beside: bool = False,
         manifest_sha256: str = ""):
    """A goal's config, 10 states at the rest posture and the executor's decisions on them,
    decision `at` with its first joint velocity nudged by `nudge` rad/s; `then_restarted`: then
    10 states of a restarted driver, its seqs from 0 again, elsewhere (as a per-run log holds);
    `beside`: each state followed by one of another robot with the same seq, 10 cm higher."""
    model, config = ArmModel.panda(), ExecutorConfig()
    executor = Executor(Catalog(store).load("pick", 0), model, config)
    pos, quat = model.fk(model.q_rest)
    with Recorder(path) as rec:
        rec.write_message(keys.robot_key(ROBOT, keys.EXECUTOR_CONFIG), m.GoalConfig(
            timestamp=m.now(), seq=0, robot=ROBOT, goal_id=GOAL, skill="pick", version=1,
            executor=msgspec.to_builtins(config), manifest_sha256=manifest_sha256), 0)
        for n in range(10):
            state = m.RobotState(timestamp=m.now(), seq=n, t=0.05 * n,
                                 joints=m.JointStates([f"panda_joint{i + 1}" for i in range(7)],
                                                      model.q_rest.tolist(), [0.0] * 7),
                                 ee_pose=m.PoseInFrame(m.now(), "world", m.Pose(m.Vector3(*pos.tolist()),
                                                                                 m.Quaternion(*quat.tolist()))),
                                 gripper_width=0.08, mode="active")
            command = executor.step(observation(state))
            qdot = command.qdot.tolist()
            qdot[0] += nudge if n == at else 0.0
            rec.write_message(keys.robot_key(ROBOT, keys.STATE), state, n + 1)
            if beside:
                higher = m.Pose(m.Vector3(float(pos[0]), float(pos[1]), float(pos[2]) + 0.1),
                                state.ee_pose.pose.orientation)
                rec.write_message(keys.robot_key("other", keys.STATE), msgspec.structs.replace(
                    state, ee_pose=m.PoseInFrame(m.now(), "world", higher)), n + 1)
            rec.write_message(keys.robot_key(ROBOT, keys.EXECUTOR_TRACE), m.ExecutorTrace(
                timestamp=m.now(), seq=n + 1, goal_id=GOAL, state_seq=n, t=state.t, segment=command.segment,
                phase=command.phase, estimate=command.estimate.tolist(), ee_velocity=command.ee_velocity.tolist(),
                qdot=qdot, gripper=command.gripper), n + 1)
        for n in range(10 if then_restarted else 0):
            moved = (model.q_rest + 0.1).tolist()
            rec.write_message(keys.robot_key(ROBOT, keys.STATE), m.RobotState(
                timestamp=m.now(), seq=n, t=0.05 * n, joints=m.JointStates([f"panda_joint{i + 1}" for i in range(7)],
                                                                           moved, [0.0] * 7),
                ee_pose=m.PoseInFrame(m.now(), "world", m.Pose(m.Vector3(*pos.tolist()), m.Quaternion(*quat.tolist()))),
                gripper_width=0.08, mode="active"), 100 + n)
    return path


def test_the_same_decisions_match_exactly(store, tmp_path):
    report = rerun(_log(tmp_path / "a.mcap", store), store)
    assert report.matches and report.steps == 10 and report.largest_difference == 0.0


def test_a_driver_restarted_after_the_goal_does_not_replace_the_states_it_answered(store, tmp_path):
    report = rerun(_log(tmp_path / "r.mcap", store, then_restarted=True), store)
    assert report.matches and report.steps == 10


def test_a_second_robot_with_the_same_seqs_changes_neither_the_rerun_nor_the_plot(store, tmp_path):
    from tools.plot_run import read_goal

    log = _log(tmp_path / "two.mcap", store, beside=True)
    report = rerun(log, store)
    assert report.matches and report.steps == 10
    run = read_goal(log)          # it took the other robot's state of the same seq, written after this one
    pos, _ = ArmModel.panda().fk(ArmModel.panda().q_rest)
    assert len(run.measured) == 10 and all(x == pytest.approx(pos.tolist()) for x in run.measured)


def test_a_malformed_state_the_service_refused_neither_fails_the_rerun_nor_the_plot(store, tmp_path):
    # One such state in a log made it un-rerunnable and un-plottable ("unknown field `not`", exit 2).
    from tools.plot_run import read_goal

    log = _log(tmp_path / "m.mcap", store)
    with_bad = tmp_path / "bad.mcap"
    records = list(read_messages(log))
    with Recorder(with_bad) as rec:
        for n, r in enumerate(records):
            if n == len(records) // 2:
                rec.write(keys.robot_key(ROBOT, keys.STATE), "cascade.RobotState", b'{"not": "a state"}',
                          r.log_time_ns)
            rec.write(r.topic, r.schema_name, r.data, r.log_time_ns)
    report = rerun(with_bad, store)
    assert report.matches and report.steps == 10
    assert len(read_goal(with_bad).measured) == 10


def test_records_the_service_dropped_end_the_comparison_at_the_gap_and_the_cli_says_so(store, tmp_path, capsys):
    # States 0-32 lost to a writer that was behind gave "first divergence at decision 0", exit 1.
    from service.logfile import gap_note
    from tools.cli import main

    log = _log(tmp_path / "g.mcap", store)
    gapped = tmp_path / "gapped.mcap"
    records = list(read_messages(log))
    cut = next(n for n, r in enumerate(records) if r.topic.endswith("/state") and m.decode(r.data, m.RobotState).seq == 6)
    with Recorder(gapped) as rec:
        for n, r in enumerate(records[:cut] + records[cut + 3:]):     # state 6, its trace and state 7 dropped
            if n == cut:
                rec.write_message(keys.robot_key(ROBOT, keys.LOG), gap_note(3), r.log_time_ns)
            rec.write(r.topic, r.schema_name, r.data, r.log_time_ns)
    report = rerun(gapped, store)
    assert report.matches and report.steps == 6 and report.dropped == 3
    assert "only the 6 decisions before the first gap were compared" in describe(report)
    assert main(["replay", str(gapped), "--rerun", "--store", str(store)]) == 4
    out = capsys.readouterr()
    assert "6 decisions compared" in out.out and "error [LogCorrupt]" in out.err and "dropped 3 records" in out.err


def test_a_difference_in_the_last_bits_diverges_unless_a_tolerance_accepts_it(store, tmp_path):
    log = _log(tmp_path / "b.mcap", store, nudge=1e-13)
    exact = rerun(log, store)
    assert not exact.matches and exact.divergence.step == 5 and exact.divergence.state_seq == 5
    tolerant = rerun(log, store, tolerance=1e-12)
    assert tolerant.matches and tolerant.steps == 10
    assert 5e-14 < tolerant.largest_difference <= 1e-12
    assert "within 1e-12 rad/s" in describe(tolerant)
    assert not rerun(_log(tmp_path / "c.mcap", store, nudge=1e-9), store, tolerance=1e-12).matches


def test_with_a_tolerance_an_abort_reworded_by_another_release_still_matches_by_its_code():
    from service.rerun import _decision, _same

    old = _decision(1, "moving", -1.0, [0.0] * 7, "SEGMENT_TIMEOUT: segment 2 of 3 did not reach its subgoal")
    new = _decision(1, "moving", -1.0, [0.0] * 7, "SEGMENT_TIMEOUT: segment 1 of 3 did not reach its subgoal")
    other = _decision(1, "moving", -1.0, [0.0] * 7, "POLICY_DIVERGED: segment 1: V rose")
    assert not _same(old, new, 0.0)[0]            # the same release: word for word
    assert _same(old, new, 1e-9)[0]
    assert not _same(old, other, 1e-9)[0]
    assert not _same(old, _decision(1, "moving", -1.0, [0.0] * 7), 1e-9)[0]


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf")])
def test_a_bad_tolerance_is_refused(store, tmp_path, bad):
    with pytest.raises(InvalidArgument, match="tolerance"):
        rerun(tmp_path / "missing.mcap", store, tolerance=bad)


def test_a_log_from_before_the_contact_test_is_rerun_without_it():
    from service.rerun import logged_settings

    today = msgspec.to_builtins(ExecutorConfig())
    older = {k: v for k, v in today.items() if k != "contact"}
    assert msgspec.convert(logged_settings(older), ExecutorConfig).contact.radius_factor == 0.0
    assert msgspec.convert(logged_settings(today), ExecutorConfig) == ExecutorConfig()


def test_a_goal_the_log_does_not_hold_is_not_found(store, tmp_path):
    log = _log(tmp_path / "d.mcap", store)
    with pytest.raises(NotFound, match=rf"no goal nope recorded in this log \(goals found: {GOAL}\)$"):
        rerun(log, store, goal_id="nope")
    cut = tmp_path / "cut.mcap"                 # cut before its first goal: says so, not only "no goal"
    cut.write_bytes(log.read_bytes()[:60])
    with pytest.raises(NotFound, match=r"no goal started in it; the log is cut short \(.*truncated"):
        rerun(cut, store)
    with create_new(tmp_path / "open.mcap") as writing:       # the same bytes, their writer still at it
        writing.write(cut.read_bytes())
        writing.flush()
        with pytest.raises(NotFound, match=r"no goal started in it; it is still being written\)$"):
            rerun(tmp_path / "open.mcap", store)


def test_a_goal_without_a_decision_is_not_found_rather_than_a_match(store, tmp_path):
    # a log cut before the first decision read "0 decisions compared: every command matches"
    path = tmp_path / "cut.mcap"
    with Recorder(path) as rec:
        rec.write_message(keys.robot_key(ROBOT, keys.EXECUTOR_CONFIG), m.GoalConfig(
            timestamp=m.now(), seq=0, robot=ROBOT, goal_id=GOAL, skill="pick", version=1,
            executor=msgspec.to_builtins(ExecutorConfig())), 0)
    with pytest.raises(NotFound, match=f"goal {GOAL} has no decision in this log"):
        rerun(path, store)


def test_a_store_whose_version_is_another_artifact_says_so(store, tmp_path):
    # The store emptied (`rm -rf store/pick`) and retrained: the new "pick v1" reran the old log
    # as a divergence at decision 0, with nothing to say that the artifact was another.
    ran = Catalog(store).load("pick", 1).manifest["manifest_sha256"]
    same = rerun(_log(tmp_path / "same.mcap", store, manifest_sha256=ran), store)
    assert same.matches and not same.other_artifact and "another artifact" not in describe(same)
    other = rerun(_log(tmp_path / "other.mcap", store, manifest_sha256="0" * 64), store)
    assert other.other_artifact.endswith("the log's 000000000000")
    assert "is another artifact than the one the goal ran" in describe(other)


def test_the_plot_of_a_log_draws_no_other_artifact_s_demo_and_subgoals(store, tmp_path, monkeypatch):
    # `cascade plot LOG --store` drew whatever the store held under the skill's name and version.
    import tools.plot_run as plot_run

    drawn = []
    monkeypatch.setattr(plot_run, "plot_paths", lambda demo, paths, subgoals, *a, **k: drawn.append(demo) or Path("p"))
    monkeypatch.setattr(plot_run, "_plot_signals", lambda *a: Path("s"))
    ran = Catalog(store).load("pick", 1).manifest["manifest_sha256"]
    _, note = plot_run.plot_run(_log(tmp_path / "same.mcap", store, manifest_sha256=ran), tmp_path, store)
    assert note == "" and drawn[-1] is not None
    _, note = plot_run.plot_run(_log(tmp_path / "other.mcap", store, manifest_sha256="0" * 64), tmp_path, store)
    assert "is another artifact than the one the goal ran" in note and drawn[-1] is None


def test_a_damaged_stretch_of_the_log_ends_the_comparison_where_it_was_skipped(store, tmp_path):
    # The reading goes on past a chunk that fails its CRC; the executor, fed the states after it,
    # would be fed a history with a hole in it.
    from mcap.reader import make_reader

    records = list(read_messages(_log(tmp_path / "whole.mcap", store)))
    damaged = tmp_path / "damaged.mcap"
    with Recorder(damaged, flush_interval_s=None) as rec:
        for r in records:
            rec.write(r.topic, r.schema_name, r.data, r.log_time_ns)
            if r.topic.endswith("/executor/trace") and m.decode(r.data, m.ExecutorTrace).state_seq in (6, 7):
                rec.flush()           # a chunk of its own: state 7 and its decision
    with open(damaged, "rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[1]
    data = bytearray(damaged.read_bytes())
    data[chunk.chunk_start_offset + chunk.chunk_length - 8] ^= 0xFF
    damaged.write_bytes(data)
    report = rerun(damaged, store)
    assert report.matches and report.steps == 7 and report.cut_at_gap and "skipped" in report.log_damage
    assert "only the 7 decisions before the first gap were compared" in describe(report)
    # The copy `log recover` makes has no damaged stretch: its damage notes mark the hole instead.
    from service.logfile import recover

    recovered = tmp_path / "recovered.mcap"
    recover(damaged, recovered)
    again = rerun(recovered, store)
    assert again.matches and again.steps == 7 and again.cut_at_gap and again.log_damage == ""
    assert "a copy `cascade log recover` made of one" in describe(again)

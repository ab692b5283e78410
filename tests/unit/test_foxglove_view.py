"""The Foxglove views (service/foxglove_view.py) and the log clock (service/log_views.py): every
derived message decodes with the Foxglove schema foxglove-sdk ships (protobuf descriptors; the
package has no JSON Schemas), frames follow the arm's FK, goals log their start and every end."""

import json
import re
import types
from pathlib import Path

import numpy as np
import pytest

from robots.errors import ProtocolError
from robots.kinematics import ArmModel
from robots.mock.driver import MockDriver
from robots.protocol.description import driver_info
from robots.protocol import messages as m
from service.foxglove_view import EXECUTOR_VIEW, ROBOT_DESCRIPTION, RobotView, topic
from service.log_views import Clock, LogViews

ROBOT = "panda0"
T0 = 1_700_000_000_000_000_000
DESCRIPTION = MockDriver().description
SUBGOALS = [np.array([0.4, 0.0, 0.3]), np.array([0.5, 0.1, 0.2])]


def decode_foxglove(schema_name: str, schema_data: bytes, payload: bytes):
    """`payload` parsed with the schema's own FileDescriptorSet (what Foxglove does with a
    protobuf channel); fails on bytes that do not fit it or on fields it does not know."""
    descriptor_pb2 = pytest.importorskip("google.protobuf.descriptor_pb2")
    from google.protobuf import descriptor_pool, message_factory, unknown_fields

    files = descriptor_pb2.FileDescriptorSet.FromString(schema_data)
    pool = descriptor_pool.DescriptorPool()
    for file in files.file:
        pool.Add(file)
    message = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))()
    message.ParseFromString(payload)
    assert len(unknown_fields.UnknownFieldSet(message)) == 0, f"{schema_name}: fields the schema does not have"
    return message


def goal_config(stepping: str = "lockstep", goal_id: str = "g1") -> m.GoalConfig:
    info = driver_info(DESCRIPTION, ROBOT)
    info.stepping = stepping
    return m.GoalConfig(timestamp=m.now(), seq=1, robot=ROBOT, goal_id=goal_id, skill="pick", version=1,
                        executor={}, driver=info)


def a_goal(subgoals=SUBGOALS):
    """What the journal gets at a goal's start: the service's Goal, whose executor has the cascade."""
    cascade = types.SimpleNamespace(segments=[types.SimpleNamespace(subgoal=g) for g in subgoals],
                                    demo_positions=np.linspace([0.3, -0.1, 0.4], [0.5, 0.1, 0.2], 300))
    return types.SimpleNamespace(id="g1", skill="pick", version=1,
                                 executor=types.SimpleNamespace(plan=types.SimpleNamespace(cascade=cascade)))


def state(t: float, q=None, seq: int = 0) -> m.RobotState:
    q = [float(v) for v in (DESCRIPTION.q_rest if q is None else q)]
    return m.RobotState(timestamp=m.now(), seq=seq, t=t, joints=m.JointStates(list(DESCRIPTION.joint_names), q,
                                                                             [0.0] * len(q)),
                        ee_pose=m.PoseInFrame(m.now(), "world", m.Pose(m.Vector3(0.4, 0.0, 0.3),
                                                                       m.Quaternion(0.0, 0.0, 0.0, 1.0))),
                        gripper_width=0.04, mode="active")


def trace(t: float, segment: int = 0, state_seq: int = 0, estimate=(0.41, 0.01, 0.31)) -> m.ExecutorTrace:
    return m.ExecutorTrace(timestamp=m.now(), seq=1, goal_id="g1", state_seq=state_seq, t=t, segment=segment,
                           phase="reach", estimate=list(estimate), ee_velocity=[0.0, 0.0, 0.0],
                           qdot=[0.0] * 7, gripper=-1.0)


def step(view, t: float, seq: int = 0, q=None, log_ns: int = T0, **decision) -> list:
    """A state and the decision on it, as the journal logs them: the state's views come with its decision."""
    return (view.record("cascade.RobotState", m.encode(state(t, q, seq)), log_ns)
            + view.record("cascade.ExecutorTrace", m.encode(trace(t, state_seq=seq, **decision)), log_ns))


def status(goal_state: str, reason: str = "") -> m.GoalStatus:
    return m.GoalStatus(timestamp=m.now(), seq=2, robot=ROBOT, goal_id="g1", skill="pick", version=1,
                        state=goal_state, reason=reason)


def by_topic(outs) -> dict:
    return {out.topic: out for out in outs}


def test_every_derived_message_decodes_with_foxglove_s_own_schema():
    view = RobotView(ROBOT, rate_hz=50)
    outs = view.goal_started(a_goal(), goal_config(), T0)
    outs += step(view, 0.0)
    outs += view.record("cascade.GoalStatus", m.encode(status("succeeded")), T0 + 1)
    protobuf = [o for o in outs if o.encoding == "protobuf"]
    assert {o.schema.name for o in protobuf} == {
        "foxglove.JointStates", "foxglove.FrameTransforms", "foxglove.PoseInFrame", "foxglove.Point3InFrame",
        "foxglove.SceneUpdate", "foxglove.Log"}
    for out in protobuf:
        assert out.schema.encoding == "protobuf" and out.topic.startswith(f"/{ROBOT}/")
        decode_foxglove(out.schema.name, out.schema.data, out.payload)
    for out in outs:
        if out.encoding == "json":
            assert out.schema in (EXECUTOR_VIEW, ROBOT_DESCRIPTION)


def test_frames_are_the_fk_of_the_measured_joints_and_the_joint_states_foxglove_s_shape():
    view = RobotView(ROBOT, rate_hz=50)
    view.goal_started(a_goal(), goal_config(), T0)
    q = np.array(DESCRIPTION.q_rest) + 0.1
    outs = by_topic(step(view, 0.0, q=q, log_ns=T0 + 5))
    tf = outs[topic(ROBOT, "tf")]
    frames = decode_foxglove(tf.schema.name, tf.schema.data, tf.payload)
    children = {f.child_frame_id: f for f in frames.transforms}
    assert {f.parent_frame_id for f in frames.transforms} == {"world"}
    assert f"{ROBOT}/panda_link0" in children and f"{ROBOT}/panda_hand" in children
    position, _ = ArmModel.of(driver_info(DESCRIPTION, ROBOT)).fk(q)
    ee = children[f"{ROBOT}/{DESCRIPTION.ee_frame}"].translation
    assert [ee.x, ee.y, ee.z] == pytest.approx(position.tolist(), abs=1e-9)
    assert frames.transforms[0].timestamp.ToNanoseconds() == T0 + 5     # stamped with its log time

    joints = decode_foxglove("foxglove.JointStates", outs[topic(ROBOT, "joint_states")].schema.data,
                             outs[topic(ROBOT, "joint_states")].payload)
    assert [j.name for j in joints.joints] == list(DESCRIPTION.joint_names)
    assert [j.position for j in joints.joints] == pytest.approx(q.tolist())
    pose = outs[topic(ROBOT, "ee_pose")]
    assert decode_foxglove(pose.schema.name, pose.schema.data, pose.payload).pose.position.x == pytest.approx(position[0])


def test_views_are_paced_by_robot_time_and_the_scene_shows_subgoals_demo_and_executed_path():
    view = RobotView(ROBOT, rate_hz=50)
    view.goal_started(a_goal(), goal_config(), T0)
    shown = [bool(step(view, k * 0.005, seq=k)) for k in range(100)]
    assert sum(shown) == 25           # 0.5 s of robot time at 200 Hz, viewed at 50 Hz
    outs = by_topic(step(view, 0.52, seq=100, segment=1))
    scene = outs[topic(ROBOT, "scene")]      # the segment changed: the scene at once
    update = decode_foxglove(scene.schema.name, scene.schema.data, scene.payload)
    entities = {e.id: e for e in update.entities}
    assert set(entities) == {f"{ROBOT}/subgoals", f"{ROBOT}/demo", f"{ROBOT}/executed"}
    centres = [[s.pose.position.x, s.pose.position.y, s.pose.position.z] for s in entities[f"{ROBOT}/subgoals"].spheres]
    assert np.allclose(centres, SUBGOALS)
    assert len(entities[f"{ROBOT}/executed"].lines[0].points) == 26
    target = outs[topic(ROBOT, "target")]
    point = decode_foxglove(target.schema.name, target.schema.data, target.payload).point
    assert [point.x, point.y, point.z] == pytest.approx(SUBGOALS[1].tolist())
    estimate = outs[topic(ROBOT, "estimate")]
    assert decode_foxglove(estimate.schema.name, estimate.schema.data, estimate.payload).point.x == pytest.approx(0.41)


@pytest.mark.parametrize("outcome, reason, level", [("succeeded", "", 2), ("aborted", "SEGMENT_TIMEOUT: 50 s", 4),
                                                     ("canceled", "canceled on request", 3)])
def test_every_goal_logs_its_start_and_its_end_once(outcome, reason, level):
    view = RobotView(ROBOT, rate_hz=50)
    logs = [o for o in view.goal_started(a_goal(), goal_config(), T0) if o.topic == topic(ROBOT, "log")]
    logs += [o for o in view.record("cascade.GoalStatus", m.encode(status(outcome, reason)), T0) if o.topic.endswith("/log")]
    # robot.py logs an end that has a reason on the robot's log topic: not twice in the view
    text = f"goal g1 {outcome}: {reason}" if reason else f"goal g1 {outcome}"
    logs += view.record("foxglove.Log", m.encode(m.Log(timestamp=m.now(), level=level, message=text, name="x")), T0)
    logs += view.record("foxglove.Log", m.encode(m.Log(timestamp=m.now(), level=3, message="other", name="x")), T0)
    decoded = [decode_foxglove("foxglove.Log", o.schema.data, o.payload) for o in logs]
    assert [d.message for d in decoded] == ["goal g1 started: pick v1 on panda0, from segment 0 of 0-1", text, "other"]
    assert decoded[1].level == level


def test_a_state_is_shown_with_the_decision_made_on_it_not_the_one_before():
    # Every estimate, segment and phase shown was the previous decision's: 50 ms late at 20 Hz.
    view = RobotView(ROBOT, rate_hz=50)
    view.goal_started(a_goal(), goal_config(), T0)
    step(view, 0.0, seq=1, estimate=(0.1, 0.1, 0.1))
    outs = by_topic(step(view, 0.1, seq=2, estimate=(0.2, 0.2, 0.2), segment=1))
    point = decode_foxglove("foxglove.Point3InFrame", outs[topic(ROBOT, "estimate")].schema.data,
                            outs[topic(ROBOT, "estimate")].payload).point
    assert [point.x, point.y, point.z] == pytest.approx([0.2, 0.2, 0.2])
    assert json.loads(outs[topic(ROBOT, "executor")].payload)["segment"] == 1
    # A state no decision answers (between goals) is still shown, once the next one comes.
    view.record("cascade.RobotState", m.encode(state(0.2, seq=3)), T0)
    assert topic(ROBOT, "tf") in by_topic(view.record("cascade.RobotState", m.encode(state(0.3, seq=4)), T0))


def test_a_goal_shows_its_own_states_not_the_last_one_of_the_goal_before():
    # The previous goal's grace tail ends in a state no decision answered; a restarted driver
    # then counts t from 0. That state was shown first in the next goal's file, and its t kept
    # every state of the next goal off the views until robot time passed it.
    view = RobotView(ROBOT, rate_hz=50)
    view.goal_started(a_goal(), goal_config(), T0)
    step(view, 5.0, seq=1)
    view.record("cascade.GoalStatus", m.encode(status("succeeded")), T0)
    view.record("cascade.RobotState", m.encode(state(5.02, seq=2)), T0 + 1)      # the tail: no decision
    view.goal_started(a_goal(), goal_config(goal_id="g2"), T0 + 2)
    shown = [step(view, k * 0.005, seq=10 + k, log_ns=T0 + 10 + k) for k in range(100)]
    stamps = [decode_foxglove("foxglove.JointStates", o.schema.data, o.payload).timestamp.ToNanoseconds()
              for outs in shown for o in outs if o.topic == topic(ROBOT, "joint_states")]
    assert len(stamps) == 25 and stamps[0] == T0 + 10       # its first state, not the tail before it


def test_a_lockstep_clock_is_the_robot_s_time_and_never_goes_back():
    clock = Clock(ROBOT, robot_time=True)
    assert clock.of_other(T0) == T0                       # before the first state: the wall clock
    first, changed = clock.of_state(0.0, T0 + 10)
    assert first == T0 + 10 and changed["log_time"] == "robot"
    assert clock.of_state(10.6, T0 + 1_360_000_000)[0] == T0 + 10 + 10_600_000_000   # 10.6 s of robot time
    assert clock.of_other(T0 + 2_000_000_000) == T0 + 10 + 10_600_000_000           # answers that state
    after_reset, changed = clock.of_state(0.0, T0 + 2_000_000_000)
    assert after_reset > T0 + 10 + 10_600_000_000 and changed is not None


@pytest.mark.parametrize("huge", [1e300, 1e11])   # a float overflow in ns; beyond what an int64 log time holds
def test_a_robot_time_no_log_time_can_hold_is_logged_beside_the_last_state(huge):
    clock = Clock(ROBOT, robot_time=True)
    clock.of_state(1.0, T0)
    assert clock.of_state(huge, T0 + 5) == (T0, None)
    assert clock.of_state(1.5, T0 + 6)[0] == T0 + 500_000_000      # the clock goes on as before


def test_log_views_stamp_lockstep_records_at_robot_time_and_realtime_at_the_wall_clock():
    views = LogViews(per_run=False, foxglove=True, rate_hz=50)
    views.goal_started(ROBOT, a_goal(), goal_config("lockstep"), T0)
    records = [("k/state", "cascade.RobotState", m.encode(state(t)), T0 + i) for i, t in enumerate([0.0, 0.05, 0.1])]
    records.append(("k/cmd", "cascade.JointVelocityCommand", b"{}", T0 + 99))
    writes = [c for c in views.process(ROBOT, records) if c[0] == "write"]
    assert [c[-1] for c in writes] == [T0, T0 + 50_000_000, T0 + 100_000_000, T0 + 100_000_000]

    views.goal_started(ROBOT, a_goal(), goal_config("realtime"), T0)
    writes = [c for c in views.process(ROBOT, records) if c[0] == "write"]
    assert [c[-1] for c in writes] == [T0, T0 + 1, T0 + 2, T0 + 99]


def test_the_layout_in_the_repo_is_built_from_the_view_s_topics():
    from service.foxglove_layout import layout

    committed = (Path(__file__).parents[2] / "config" / "foxglove" / "layout.json").read_text()
    assert json.loads(committed) == json.loads(layout(ROBOT).to_json()), \
        "regenerate it: python -m service.foxglove_layout > config/foxglove/layout.json"
    view = RobotView(ROBOT, rate_hz=50)
    outs = view.goal_started(a_goal(), goal_config(), T0)
    outs += step(view, 0.0)
    derived = {o.topic for o in outs}
    referenced = set(re.findall(rf'"(/{ROBOT}/[a-z_]+)', committed))
    assert referenced and referenced <= derived


def test_the_layout_refuses_a_robot_name_that_is_not_one_topic_level():
    from service.foxglove_layout import layout, main

    with pytest.raises(ProtocolError, match="robot id 'a/b'"):
        layout("a/b")
    assert main(["panda 1"]) == 2


def test_a_per_run_log_fixes_a_lockstep_clock_again_at_each_goal():
    # The offset of the first goal was kept: a goal after 20 s idle (its driver restarted, t from
    # 0 again) was logged 20 s in the past, behind the other robots' records of the same run.
    views = LogViews(per_run=True, foxglove=False, rate_hz=50)
    first = [("k/state", "cascade.RobotState", m.encode(state(t, seq=i)), T0 + i) for i, t in enumerate([0.0, 0.1])]
    views.goal_started(ROBOT, a_goal(), goal_config("lockstep", "g1"), T0)
    assert [c[-1] for c in views.process(ROBOT, first) if c[0] == "write"] == [T0, T0 + 100_000_000]
    later = T0 + 20_000_000_000
    views.goal_started(ROBOT, a_goal(), goal_config("lockstep", "g2"), later)
    again = [("k/state", "cascade.RobotState", m.encode(state(t, seq=i)), later + i) for i, t in enumerate([0.0, 0.1])]
    assert [c[-1] for c in views.process(ROBOT, again) if c[0] == "write"] == [later, later + 100_000_000]

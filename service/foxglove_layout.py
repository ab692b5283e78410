"""The Foxglove layout for a robot's session (config/foxglove/layout.json), built with
foxglove-sdk's layout model so that every panel and setting is one Foxglove knows.

    .venv/bin/python -m service.foxglove_layout [ROBOT] > config/foxglove/layout.json

Panels: the 3D arm (its URDF from the robot_description topic, placed by the link frames; the
line-and-sphere arm, subgoals, demo and executed paths from the scene updates), the end effector
against the current subgoal and the executor's estimate per axis, segment and phase over time,
the gripper (command and width), and the log. Topics are those of service/foxglove_view.py.
"""

import sys

import foxglove.layouts as fl

from robots.errors import ProtocolError
from robots.protocol.keys import check_id
from service.foxglove_view import WORLD, topic

AXES = ("x", "y", "z")


def layout(robot: str = "panda0") -> fl.Layout:
    check_id(robot, "robot id")         # its topics are /<robot>/...: a '/' or space would name others

    def t(name: str) -> str:
        return topic(robot, name)

    arm = fl.ThreeDeePanel(title=f"{robot}: arm, subgoals, demo and executed paths", config=fl.ThreeDeeConfig(
        fixed_frame=WORLD, follow_tf=WORLD,
        camera_state=fl.ThreeDeeCameraState(distance=2.0, perspective=True, phi=60.0, target=(0.4, 0.0, 0.3)),
        topics={t("scene"): fl.BaseRendererSceneUpdateTopicSettings(visible=True),
                t("arm"): fl.BaseRendererSceneUpdateTopicSettings(visible=True),
                t("ee_pose"): fl.BaseRendererPoseTopicSettings(visible=True),
                t("tf"): fl.BaseRendererBaseSettings(visible=True)},
        layers={"urdf": fl.BaseRendererUrdfLayerSettings(
            instance_id="urdf", layer_id="foxglove.Urdf", label=f"{robot} URDF", source_type="topic",
            topic=t("robot_description"), frame_prefix=f"{robot}/", control_mode="transforms",
            display_mode="auto", opacity=0.6)}))
    tracking = fl.PlotPanel(title="end effector vs target (m, world)", config=fl.PlotConfig(
        show_legend=True, paths=[
            *(fl.PlotSeries(value=f"{t('ee_pose')}.pose.position.{a}", id=f"ee {a}") for a in AXES),
            *(fl.PlotSeries(value=f"{t('target')}.point.{a}", id=f"target {a}") for a in AXES),
            *(fl.PlotSeries(value=f"{t('estimate')}.point.{a}", id=f"estimate {a}") for a in AXES)]))
    stages = fl.StateTransitionsPanel(title="segment and phase", config=fl.StateTransitionsConfig(paths=[
        fl.StateTransitionsSeries(value=f"{t('executor')}.segment", label="segment"),
        fl.StateTransitionsSeries(value=f"{t('executor')}.phase", label="phase")]))
    gripper = fl.PlotPanel(title="gripper: command (-1 open, +1 close) and width (m)", config=fl.PlotConfig(
        show_legend=True, paths=[fl.PlotSeries(value=f"{t('executor')}.gripper_command", id="command"),
                                 fl.PlotSeries(value=f"{t('executor')}.gripper_width", id="width")]))
    log = fl.LogPanel(title="log", config=fl.LogConfig(topic_to_render=t("log"), show_name=True))
    right = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(proportion=2, content=tracking), fl.SplitItem(proportion=1, content=stages),
        fl.SplitItem(proportion=1, content=gripper)])
    left = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(proportion=3, content=arm), fl.SplitItem(proportion=1, content=log)])
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=1, content=left), fl.SplitItem(proportion=1, content=right)]))


def main(argv: list[str]) -> int:
    import json

    try:
        built = layout(*argv[:1])
    except ProtocolError as exc:
        print(f"error [{exc.code}]: {exc}", file=sys.stderr)
        return 2
    sys.stdout.write(json.dumps(json.loads(built.to_json()), indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

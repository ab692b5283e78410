"""Key expressions of the wire protocol, built and parsed here and nowhere else.

    cascade/v1/<robot>/state                    driver -> state at its rate (RobotState)
    cascade/v1/<robot>/cmd/joint_velocity       service -> driver, newest wins, with a time-to-live
    cascade/v1/<robot>/cmd/gripper              service -> driver
    cascade/v1/<robot>/driver/info              queryable (DriverInfo)
    cascade/v1/<robot>/driver/mode              queryable: configure | activate | deactivate
    cascade/v1/<robot>/driver/status            driver -> lifecycle and health (DriverStatus)
    cascade/v1/<robot>/driver/fault             driver -> faults (DriverFault)
    cascade/v1/<robot>/driver/alive             liveliness token of the driver
    cascade/v1/<robot>/service/alive            liveliness token of the service for this robot
    cascade/v1/<robot>/service/alive/<sender>   liveliness token of one command sender (the `sender`
                                                of its commands): the driver frees the robot when
                                                the token of the sender holding it goes
    cascade/v1/<robot>/service/status           queryable: what the robot's loop is doing
    cascade/v1/<robot>/skills/list              queryable
    cascade/v1/<robot>/skills/<name>/invoke     queryable -> goal id or an error reply
    cascade/v1/<robot>/goals/<id>/cancel        queryable
    cascade/v1/<robot>/goals/<id>/status        service -> GoalStatus; also a queryable: the goal's
                                                status now, or its last if it ended lately
    cascade/v1/<robot>/log                      service -> foxglove.Log (decisions, aborts)
    cascade/v1/<robot>/sim/task                 simulated drivers only: queryable, the task's
                                                success predicate on the physics state (TaskReport)
    cascade/v1/<robot>/sim/reset                simulated drivers only: queryable, the scene back to a
                                                state of the task's scripted demo (SimReset)
    cascade/v1/<robot>/executor/trace           in session logs only: every executor decision
    cascade/v1/<robot>/executor/config          in session logs only: a goal's skill and settings

`cascade/v1/replay/...` is the same tree republished from a log: `replay` is not a robot id,
so nothing can take replayed traffic for live data. No key has an `@` chunk, so
`cascade/v1/**` records everything.
"""

import re
from typing import NamedTuple

from robots.errors import ProtocolError

PREFIX = "cascade/v1"
REPLAY = "replay"
_CHUNK = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}\Z")   # \Z: "$" would also take a trailing newline

# Topic names relative to the robot, as they appear after `cascade/v1/<robot>/`.
STATE = "state"
CMD_JOINT_VELOCITY = "cmd/joint_velocity"
CMD_GRIPPER = "cmd/gripper"
DRIVER_INFO = "driver/info"
DRIVER_MODE = "driver/mode"
DRIVER_STATUS = "driver/status"
DRIVER_FAULT = "driver/fault"
DRIVER_ALIVE = "driver/alive"
SERVICE_ALIVE = "service/alive"
SERVICE_STATUS = "service/status"
SKILLS_LIST = "skills/list"
LOG = "log"
EXECUTOR_TRACE = "executor/trace"
EXECUTOR_CONFIG = "executor/config"
SIM_TASK = "sim/task"
SIM_RESET = "sim/reset"
_FIXED = {STATE, CMD_JOINT_VELOCITY, CMD_GRIPPER, DRIVER_INFO, DRIVER_MODE, DRIVER_STATUS,
          DRIVER_FAULT, DRIVER_ALIVE, SERVICE_ALIVE, SERVICE_STATUS, SKILLS_LIST, LOG, EXECUTOR_TRACE,
          EXECUTOR_CONFIG, SIM_TASK, SIM_RESET}


def check_id(value: str, what: str) -> str:
    """A robot id, skill name or goal id: 1-64 of letters, digits, '_', '-', '.'."""
    if not isinstance(value, str) or not _CHUNK.match(value):
        raise ProtocolError(f"{what} {value!r}: use 1-64 letters, digits, '_', '-', '.', "
                            "starting with a letter or digit")
    return value


def check_robot(robot: str) -> str:
    check_id(robot, "robot id")
    if robot == REPLAY:
        raise ProtocolError(f"robot id {REPLAY!r} is reserved for replayed logs")
    return robot


def robot_key(robot: str, topic: str) -> str:
    if topic not in _FIXED:
        raise ProtocolError(f"unknown topic {topic!r}")
    return f"{PREFIX}/{check_robot(robot)}/{topic}"


def sender_alive(robot: str, sender: str) -> str:
    return f"{PREFIX}/{check_robot(robot)}/{SERVICE_ALIVE}/{check_id(sender, 'sender id')}"


def sender_alive_pattern(robot: str) -> str:
    """What a driver watches to see its command senders come and go."""
    return f"{PREFIX}/{check_robot(robot)}/{SERVICE_ALIVE}/*"


def alive_sender(key) -> str:
    """The sender id of a `sender_alive` key."""
    parts = str(key).split("/")
    if len(parts) != 6 or "/".join(parts[:2]) != PREFIX or "/".join(parts[3:5]) != SERVICE_ALIVE:
        raise ProtocolError(f"{key!r} is not a {PREFIX}/<robot>/{SERVICE_ALIVE}/<sender> key")
    return check_id(parts[5], "sender id")


def invoke(robot: str, skill: str) -> str:
    return f"{PREFIX}/{check_robot(robot)}/skills/{check_id(skill, 'skill name')}/invoke"


def goal_cancel(robot: str, goal: str) -> str:
    return f"{PREFIX}/{check_robot(robot)}/goals/{check_id(goal, 'goal id')}/cancel"


def goal_status(robot: str, goal: str) -> str:
    return f"{PREFIX}/{check_robot(robot)}/goals/{check_id(goal, 'goal id')}/status"


def invoke_pattern(robot: str) -> str:
    """What the service declares to answer invocations of any skill on `robot`."""
    return f"{PREFIX}/{check_robot(robot)}/skills/*/invoke"


def cancel_pattern(robot: str) -> str:
    return f"{PREFIX}/{check_robot(robot)}/goals/*/cancel"


def goal_status_pattern(robot: str) -> str:
    return f"{PREFIX}/{check_robot(robot)}/goals/*/status"


def cancel_any_robot(goal: str) -> str:
    """`cascade cancel GOAL` does not know the robot: only the goal's owner answers."""
    return f"{PREFIX}/*/goals/{check_id(goal, 'goal id')}/cancel"


def queried_goal(key: str, topic: str) -> str:
    """The goal id of a `goals/<id>/<topic>` query (topic `cancel` or `status`); a cancel's
    robot chunk may be `*` (see cancel_any_robot)."""
    parts = str(key).split("/")
    if len(parts) != 6 or "/".join(parts[:2]) != PREFIX or parts[3] != "goals" or parts[5] != topic:
        raise ProtocolError(f"{key!r} is not a {PREFIX}/<robot>/goals/<id>/{topic} key")
    return check_id(parts[4], "goal id")


def robot_tree(robot: str) -> str:
    """Everything of one robot, for the recorder."""
    return f"{PREFIX}/{check_robot(robot)}/**"


def all_robots(topic: str) -> str:
    """`topic` of every robot, e.g. service/status for `cascade status`."""
    if topic not in _FIXED:
        raise ProtocolError(f"unknown topic {topic!r}")
    return f"{PREFIX}/*/{topic}"


def replayed(key: str) -> str:
    """The key under which `cascade replay --republish` publishes a recorded `key`."""
    parsed = parse(key)
    return f"{PREFIX}/{REPLAY}/{parsed.robot}/{key.split('/', 3)[3]}"


class Key(NamedTuple):
    robot: str
    topic: str          # one of the topic constants, or "invoke" / "goal/cancel" / "goal/status"
    name: str = ""      # the skill name or goal id for the parameterised keys


def parse(key: str) -> Key:
    """The parts of a live key; ProtocolError for anything this protocol does not define."""
    parts = str(key).split("/")
    if len(parts) < 4 or "/".join(parts[:2]) != PREFIX:
        raise ProtocolError(f"{key!r} is not a {PREFIX}/<robot>/... key")
    robot, rest = check_robot(parts[2]), parts[3:]
    topic = "/".join(rest)
    if topic in _FIXED:
        return Key(robot, topic)
    if len(rest) == 3 and rest[0] == "skills" and rest[2] == "invoke":
        return Key(robot, "invoke", check_id(rest[1], "skill name"))
    if len(rest) == 3 and rest[0] == "goals" and rest[2] in ("cancel", "status"):
        return Key(robot, f"goal/{rest[2]}", check_id(rest[1], "goal id"))
    raise ProtocolError(f"{key!r}: unknown topic {topic!r}")

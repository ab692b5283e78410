"""A robot's queryables on the wire: invoke, cancel, a goal's status, the skill list and the
service's status. Each decodes its query, asks the robot's loop (service/robot.py) and replies,
or replies an error in the protocol's vocabulary; none lets an exception reach Zenoh's thread,
which would leave the client to time out as if no service were there."""

import traceback

from robots.errors import ProtocolError
from robots.protocol import keys
from robots.protocol import messages as m
from robots.protocol.session import reply, reply_error
from service.refusals import Refused


def declare(session, loop) -> list:
    """The robot's queryables, declared; the loop undeclares them with the rest on close."""
    robot = loop.robot
    return [
        session.declare_queryable(keys.invoke_pattern(robot), lambda q: on_invoke(loop, q)),
        session.declare_queryable(keys.cancel_pattern(robot), lambda q: on_cancel(loop, q)),
        session.declare_queryable(keys.goal_status_pattern(robot), lambda q: on_goal_status(loop, q)),
        session.declare_queryable(keys.robot_key(robot, keys.SKILLS_LIST), lambda q: on_list(loop, q)),
        session.declare_queryable(keys.robot_key(robot, keys.SERVICE_STATUS), lambda q: on_status(loop, q)),
    ]


def on_invoke(loop, query) -> None:
    try:
        skill = keys.parse(str(query.key_expr)).name
        request = m.decode_request(query.payload, m.InvokeRequest)
        accepted = loop.invoke(skill, request.version, request.start_segment)
    except ProtocolError as e:
        return reply_error(query, "INVALID_ARGUMENT", str(e))
    except Refused as e:
        return reply_error(query, e.code, str(e))
    except OSError as e:        # the store's disk, not the skill: the client still gets an answer
        return reply_error(query, "UNAVAILABLE", f"the skill store cannot be read: {e}")
    except Exception as e:      # a fault of the service's: the client must not read it as "no service"
        traceback.print_exc()
        return reply_error(query, "INTERNAL", f"{type(e).__name__}: {e}")
    reply(query, accepted)


def on_cancel(loop, query) -> None:
    try:
        goal_id = keys.queried_goal(str(query.key_expr), "cancel")
    except ProtocolError as e:
        return reply_error(query, "INVALID_ARGUMENT", str(e))
    canceled = loop.cancel(goal_id)
    if canceled is not None:    # else not ours: the goal's robot answers (cancel goes to every robot)
        reply(query, canceled, keys.goal_cancel(loop.robot, goal_id))


def on_goal_status(loop, query) -> None:
    """What a client that missed the published statuses (a subscription not yet routed, a
    lost sample) asks: the running goal's status, an ended one's last; nothing for others."""
    try:
        goal_id = keys.queried_goal(str(query.key_expr), "status")
    except ProtocolError as e:
        return reply_error(query, "INVALID_ARGUMENT", str(e))
    status = loop.goal_status(goal_id)
    if status is not None:
        reply(query, status, keys.goal_status(loop.robot, goal_id))


def on_list(loop, query) -> None:
    try:
        skills = loop.catalog.list()
    except OSError as e:
        return reply_error(query, "UNAVAILABLE", f"the skill store cannot be read: {e}")
    reply(query, m.SkillList(timestamp=m.now(), seq=loop.next_seq(), skills=skills),
          keys.robot_key(loop.robot, keys.SKILLS_LIST))      # a wildcard query hears every robot


def on_status(loop, query) -> None:
    reply(query, loop.status(), keys.robot_key(loop.robot, keys.SERVICE_STATUS))

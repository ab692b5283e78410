"""A robot's queryables on the wire: invoke, cancel, a goal's status, the skill list and the
service's status. Each decodes its query, asks the robot's loop (service/robot.py) and replies,
or replies an error in the protocol's vocabulary; `answered` replies INTERNAL to anything else."""

import traceback

from robots.errors import ProtocolError
from robots.protocol import keys
from robots.protocol import messages as m
from robots.protocol.session import reply, reply_error
from service.refusals import Refused


def declare(session, loop) -> list:
    """The robot's queryables, declared; the loop undeclares them with the rest on close."""
    robot = loop.robot
    return [session.declare_queryable(key, answered(handler, loop)) for key, handler in (
        (keys.invoke_pattern(robot), on_invoke),
        (keys.cancel_pattern(robot), on_cancel),
        (keys.goal_status_pattern(robot), on_goal_status),
        (keys.robot_key(robot, keys.SKILLS_LIST), on_list),
        (keys.robot_key(robot, keys.SERVICE_STATUS), on_status),
    )]


def answered(handler, loop):
    """`handler(loop, query)` for Zenoh to call: an exception it does not name (a fault of the
    service's) is answered INTERNAL with its traceback in the service's output, since a client
    that hears nothing waits out its timeout and reports that no service is there."""
    def on_query(query) -> None:
        try:
            handler(loop, query)
        except Exception as e:
            traceback.print_exc()
            reply_error(query, "INTERNAL", f"{type(e).__name__}: {e}")
    return on_query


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
    reply(query, accepted)


def on_cancel(loop, query) -> None:
    try:
        goal_id = keys.queried_goal(str(query.key_expr), "cancel")
        request = m.decode_request(query.payload, m.CancelRequest)
    except ProtocolError as e:
        return reply_error(query, "INVALID_ARGUMENT", str(e))
    canceled = loop.cancel(goal_id, request.by)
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

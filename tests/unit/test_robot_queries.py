"""The robot's queryables on the wire (service/robot_queries.py): every query gets an answer."""

import pytest

from robots.protocol import keys
from robots.protocol import messages as m
from service import robot_queries
from tools.bench_fuzz import _Query


class _FaultyLoop:
    """A robot loop whose invoke fails with an exception no refusal names: a fault of the
    service's own, which no real part can be made to produce on purpose (the last one, a zero
    scale in a stored policy, is now refused as ARTIFACT_CORRUPT)."""

    robot = "panda0"

    def invoke(self, skill, version, start_segment):
        raise ZeroDivisionError("float division by zero")

    def status(self):
        raise ZeroDivisionError("float division by zero")


def test_a_fault_inside_invoke_is_an_internal_error_reply_not_silence(capsys):
    # With no reply the client waited out its timeout and said "no service answers" (exit 9).
    query = _Query(keys.invoke("panda0", "pick"), m.encode(m.InvokeRequest()))
    robot_queries.answered(robot_queries.on_invoke, _FaultyLoop())(query)
    (kind, payload), = query.answers
    error = m.decode(payload, m.ErrorReply)
    assert kind == "err" and (error.code, error.message) == ("INTERNAL", "ZeroDivisionError: float division by zero")
    assert "ZeroDivisionError" in capsys.readouterr().err        # the traceback, in the service's output


def test_every_queryable_answers_a_fault_as_internal():
    query = _Query(keys.robot_key("panda0", keys.SERVICE_STATUS), None)
    robot_queries.answered(robot_queries.on_status, _FaultyLoop())(query)
    assert [kind for kind, _ in query.answers] == ["err"]
    assert m.decode(query.answers[0][1], m.ErrorReply).code == "INTERNAL"


class _RunningLoop:
    """A robot loop running goal g1: what `on_cancel` asks of it."""

    robot = "panda0"

    def __init__(self):
        self.canceled = []

    def cancel(self, goal_id, by):
        self.canceled.append((goal_id, by))
        return m.GoalAccepted(goal_id=goal_id, skill="pick", version=1)


@pytest.mark.parametrize("payload, canceled", [(None, [("g1", "")]), (b"  ", [("g1", "")]),
                                               (m.encode(m.CancelRequest(by="alice@lab pid 7")), [("g1", "alice@lab pid 7")]),
                                               (b'{"by": 5}', []), (b'{"by": "x", "force": true}', []),
                                               (b'{"by": "a\\nb"}', []),
                                               (('{"by": "%s"}' % ("x" * 129)).encode(), [])])
def test_a_cancel_says_who_asked_and_a_malformed_one_is_refused_and_cancels_nothing(payload, canceled):
    loop, query = _RunningLoop(), _Query(keys.goal_cancel("panda0", "g1"), payload)
    robot_queries.answered(robot_queries.on_cancel, loop)(query)
    assert loop.canceled == canceled
    assert query.outcome() == ("accepted" if canceled else "refused:INVALID_ARGUMENT")

"""The robot's queryables on the wire (service/robot_queries.py): every query gets an answer."""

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

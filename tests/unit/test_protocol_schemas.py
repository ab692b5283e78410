"""`cascade protocol schemas`: the JSON Schemas a client in another language builds on, checked
with a JSON Schema validator against what the project really sends and refuses."""

import json

import jsonschema
import pytest

from robots.errors import ProtocolError
from robots.protocol import messages as m
from tools.cli import main


@pytest.fixture(scope="module")
def schemas(tmp_path_factory):
    out = tmp_path_factory.mktemp("schemas") / "protocol"
    assert main(["protocol", "schemas", "--out", str(out)]) == 0
    return {path.name.removesuffix(".json"): json.loads(path.read_text()) for path in out.glob("*.json")}


def _sent():
    """Messages as the service sends them to a client, and as a client sends an invoke."""
    status = m.GoalStatus(timestamp=m.now(), seq=3, robot="panda0", goal_id="a1b2", skill="pick", version=2,
                          state="running", segment=1, segments=3, phase="moving", progress=0.4, steps=[40, 7])
    return [status, m.InvokeRequest(), m.InvokeRequest(version=2, start_segment=1), m.CancelRequest(by="alice@lab pid 1"),
            m.GoalAccepted(goal_id="a1b2", skill="pick", version=2),
            m.ErrorReply(code="NOT_FOUND", message="no skill 'x'"),
            m.SkillList(timestamp=m.now(), seq=0, skills=[m.SkillInfo(name="pick", versions=[1, 2], method="ours",
                                                                       segments=3)]),
            m.ServiceStatus(timestamp=m.now(), seq=1, robot="panda0", driver_alive=True, driver_mode="active",
                            ready=True, rejected_reasons={"STATE_POSE": 2})]


def test_one_schema_per_message_type_and_it_is_the_one_session_logs_carry(schemas):
    assert set(schemas) == set(m.SCHEMAS.values())
    for cls, name in m.SCHEMAS.items():
        assert schemas[name] == json.loads(m.json_schema(cls))


@pytest.mark.parametrize("message", _sent(), ids=lambda message: type(message).__name__)
def test_what_the_project_sends_validates_against_its_schema(schemas, message):
    jsonschema.validate(json.loads(m.encode(message)), schemas[m.schema_name(type(message))])


@pytest.mark.parametrize("payload", [{"version": -1}, {"version": 0, "priority": 1}, {"start_segment": "1"}])
def test_an_invoke_the_service_refuses_is_one_the_schema_refuses(schemas, payload):
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(payload, schemas["cascade.InvokeRequest"])
    with pytest.raises(ProtocolError):
        m.decode(json.dumps(payload).encode(), m.InvokeRequest)


def test_a_file_in_the_way_is_refused_before_anything_is_written(tmp_path, capsys):
    (tmp_path / "protocol").write_text("")
    assert main(["protocol", "schemas", "--out", str(tmp_path / "protocol")]) == 2
    assert "a file is in the way" in capsys.readouterr().err

"""The Python client given what a user's program may hand it by mistake: every misuse is a
ServiceError or ProtocolError with a code, and the client (and the goal it waits on) stays
usable. A real `cascade serve` and mock driver on loopback."""

import threading

import msgspec
import pytest

from robots.errors import ProtocolError
from robots.protocol import keys
from robots.protocol import messages as m
from robots.protocol.session import open_session, reply
from service.client import Client, GoalHandle, ServiceError
from skills import TrainConfig, learn, read_demo
from skills.demo_io import example_demo_path
from tests.processes import client_settings, free_endpoint, spawn, wait_for

ROBOT = "panda0"


@pytest.fixture(scope="module")
def system(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("client")
    learn.save(learn.train(read_demo(example_demo_path()), TrainConfig(epochs=300)), tmp / "store", "pick")
    endpoint = free_endpoint()
    # --state-timeout: goals here must outlast a loaded host's late states; the timeout is tested elsewhere
    with spawn("serve", "--robot", ROBOT, "--store", str(tmp / "store"), "--log-dir", str(tmp / "logs"),
               "--listen", endpoint, "--state-timeout", "5", log=tmp / "serve.log"), \
            spawn("driver", "--kind", "mock", "--robot", ROBOT, "--rate", "20", "--connect", endpoint,
                  log=tmp / "driver.log"), \
            Client(client_settings(endpoint)) as client:
        wait_for(lambda: client.ready(ROBOT), 60, 0.1, "the service and its driver")
        yield {"client": client, "endpoint": endpoint}


@pytest.mark.parametrize("kwargs", [dict(timeout=float("nan")), dict(timeout=-1), dict(timeout="5"),
                                    dict(connect_timeout=float("inf")), dict(timeout=True)])
def test_a_client_timeout_that_is_no_time_is_invalid_argument(system, kwargs):
    with pytest.raises(ServiceError) as refused:
        Client(client_settings(system["endpoint"]), **kwargs)
    assert refused.value.code == "INVALID_ARGUMENT"


def test_settings_that_are_an_endpoint_string_are_invalid_argument(system):
    with pytest.raises(ServiceError, match="ZenohSettings") as refused:
        Client(system["endpoint"])
    assert refused.value.code == "INVALID_ARGUMENT"


@pytest.mark.parametrize("key, cls", [("cascade/v1/panda0/" + "x" * 65_600, m.SkillList), ("", m.SkillList),
                                      ("a//b", m.SkillList), (5, m.SkillList),
                                      (keys.robot_key(ROBOT, keys.SKILLS_LIST), dict)])
def test_a_query_outside_the_protocol_is_a_protocol_error_and_the_client_goes_on(system, key, cls):
    client = system["client"]
    with pytest.raises(ProtocolError):
        client.query(key, cls)
    assert [s.name for s in client.skills(ROBOT)] == ["pick"]    # a 64 KiB key used to panic the session


@pytest.mark.parametrize("version", [object(), 10**4400], ids=["object", "an-int-of-4400-digits"])
def test_an_argument_no_message_can_carry_is_a_protocol_error(system, version):
    with pytest.raises(ProtocolError, match="cannot be encoded"):
        system["client"].invoke("pick", ROBOT, version=version)


def test_wait_on_a_goal_it_does_not_watch_is_not_found_and_a_timeout_leaves_the_wait_open(system):
    client = system["client"]
    for stranger in (GoalHandle(ROBOT, "nosuchgoal", "pick", 1), "nosuchgoal"):
        with pytest.raises(ServiceError) as unknown:
            client.wait(stranger, 5)
        assert unknown.value.code == "NOT_FOUND"
    goal = client.invoke("pick", ROBOT)
    try:
        with pytest.raises(ServiceError) as other_robot:    # the same id under another robot is not this goal
            client.wait(GoalHandle("panda1", goal.goal_id, goal.skill, goal.version), 5)
        assert other_robot.value.code == "NOT_FOUND"
        for bad in (float("nan"), -1, "1"):
            with pytest.raises(ServiceError) as refused:
                client.wait(goal, bad)
            assert refused.value.code == "INVALID_ARGUMENT"
        with pytest.raises(ServiceError) as early:
            client.wait(goal, 0.2)
        assert early.value.code == "TIMEOUT"
        heard = []
        with pytest.raises(ServiceError) as running:     # statuses keep coming: the timeout is the whole wait's
            client.wait(goal, 1.5, on_status=heard.append)
        assert running.value.code == "TIMEOUT" and heard and heard[-1].state == "running"
        # a label the protocol does not take is cut to one it does, never a refused stop
        client.cancel(goal, by="ops\x1b[2J" + "x" * 300)
        final = client.wait(goal, 30)                           # the same handle, waited on again
        assert (final.state, final.reason) == ("canceled", "canceled on request by ops?[2J" + "x" * 121)
    finally:
        if client.status()[0].goal_id == goal.goal_id:
            client.cancel(goal)
    again = client.wait(goal, 5)                      # ended: its final status at once, as often as asked
    assert again.state == "canceled" and again.goal_id == goal.goal_id


def test_a_robot_no_service_serves_is_unavailable_and_names_the_robots_served(system):
    # A mistyped robot id read exactly as a service that is down.
    client = system["client"]
    for call in (lambda: client.invoke("pick", "panda9"), lambda: client.skills("panda9")):
        with pytest.raises(ServiceError, match="no service answers for panda9; the services reachable serve panda0") \
                as refused:
            call()
        assert refused.value.code == "UNAVAILABLE"


def test_unavailable_says_when_the_robots_service_answers_its_status_only_or_no_name_reads(system):
    # A service answering status for the robot asked for (busy, or stopping) read "serve panda8" for
    # panda8; one of another protocol made the UNAVAILABLE a ProtocolError.
    client = system["client"]
    busy = msgspec.structs.replace(client.status()[0], robot="panda8")
    with open_session(client_settings(system["endpoint"])) as session, \
            session.declare_queryable(keys.robot_key("panda8", keys.SERVICE_STATUS),
                                      lambda query: reply(query, busy, keys.robot_key("panda8", keys.SERVICE_STATUS))):
        wait_for(lambda: "panda8" in {s.robot for s in client.status()}, 10, 0.1, "the status-only service")
        with pytest.raises(ServiceError, match="the service of panda8 answers its status but did not answer") as refused:
            client.skills("panda8")
        assert refused.value.code == "UNAVAILABLE"
    with open_session(client_settings(system["endpoint"])) as session, \
            session.declare_queryable(keys.robot_key("panda7", keys.SERVICE_STATUS),
                                      lambda query: query.reply(keys.robot_key("panda7", keys.SERVICE_STATUS), b"{\"v\": 9}")):
        wait_for(lambda: _undecodable(client), 10, 0.1, "the service of another protocol")
        with pytest.raises(ServiceError, match="no service answers for panda9") as refused:
            client.skills("panda9")
        assert refused.value.code == "UNAVAILABLE"


def _undecodable(client) -> bool:
    try:
        client.status()
    except ProtocolError:
        return True
    return False


def test_a_closed_client_is_unavailable_and_closes_twice(system):
    client = Client(client_settings(system["endpoint"]))
    client.close()
    client.close()
    for call in (lambda: client.skills(ROBOT), lambda: client.status(), lambda: client.invoke("pick", ROBOT)):
        with pytest.raises(ServiceError) as closed:
            call()
        assert closed.value.code == "UNAVAILABLE"


def test_handles_never_waited_on_let_go_of_their_subscriptions_when_their_goals_end(system):
    # Each invoke subscribes; only a wait that saw the end let go: 50 invokes cancelled without a
    # wait took a program from 6 to 106 threads, each handle collecting every later status.
    client = system["client"]
    handles = []
    for _ in range(8):
        handles.append(client.invoke("pick", ROBOT))
        client.cancel(handles[-1])
    wait_for(lambda: all(w.final is not None for w in list(client._watched.values())), 10, 0.05,
             "every handle to hear its goal canceled")
    last = client.invoke("pick", ROBOT)              # (an invoke lets go of what has ended)
    try:
        assert len(client._watched) <= 2, len(client._watched)
        assert client.wait(handles[0], 5).state == "canceled"      # an ended handle still answers
    finally:
        client.cancel(last)
        client.wait(last, 30)


def test_a_second_thread_waiting_on_the_same_handle_is_told_so(system):
    client = system["client"]
    goal = client.invoke("pick", ROBOT)
    try:
        waiter = threading.Thread(target=lambda: client.wait(goal, 30), daemon=True)
        waiter.start()
        wait_for(lambda: client._watched[(goal.robot, goal.goal_id)].waiting, 5, 0.01, "the first wait")
        with pytest.raises(ServiceError) as second:
            client.wait(goal, 5)
        assert second.value.code == "INVALID_STATE" and "another thread" in second.value.message
    finally:
        client.cancel(goal)
    waiter.join(30)
    assert not waiter.is_alive()


def test_a_service_error_keeps_its_code_through_repr_and_pickle():
    import pickle

    error = ServiceError("NOT_FOUND", "no skill 'x'")
    again = pickle.loads(pickle.dumps(error))       # raised in a worker process, it reaches the parent whole
    assert (again.code, again.message, str(again)) == ("NOT_FOUND", "no skill 'x'", "no skill 'x'")
    assert repr(error) == "ServiceError('NOT_FOUND', \"no skill 'x'\")"

"""The service across real processes: `cascade serve` and mock drivers as children, real Zenoh
on a free loopback port, the Python client in the test, MCAP logs read back."""

import os
import queue
import signal
import subprocess
import sys
import threading

import pytest

from robots.protocol import keys
from robots.protocol import messages as m
from service.client import Client, ServiceError
from service.logfile import info, read_messages
from service.rerun import rerun
from skills import Cascade, TrainConfig, learn, read_demo
from skills.demo_io import example_demo_path
from tools.cli import main
from tools.plot_run import outcome
from tests.processes import client_settings, free_endpoint, spawn, wait_for

LIVE, SPARE, NO_DRIVER, INACTIVE = "panda0", "panda1", "panda2", "panda3"


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    store = tmp_path_factory.mktemp("store")
    learn.save(learn.train(read_demo(example_demo_path()), TrainConfig(epochs=300)), store, "pick")
    return store


@pytest.fixture(scope="module")
def system(store, tmp_path_factory):
    """A service for four robots: a lockstep mock, a realtime mock, none, an inactive mock."""
    tmp = tmp_path_factory.mktemp("service")
    endpoint = free_endpoint()
    serve = ["serve", "--store", str(store), "--log-dir", str(tmp / "logs"), "--listen", endpoint]
    for robot in (LIVE, SPARE, NO_DRIVER, INACTIVE):
        serve += ["--robot", robot]
    driver = ("driver", "--kind", "mock", "--connect", endpoint)
    with spawn(*serve, log=tmp / "serve.log"), \
            spawn(*driver, "--robot", LIVE, "--lockstep", "--rate", "20", log=tmp / "live.log"), \
            spawn(*driver, "--robot", INACTIVE, "--inactive", log=tmp / "inactive.log"), \
            Client(client_settings(endpoint)) as client:
        def ready():
            found = {s.robot: s for s in client.status()}
            return len(found) == 4 and found[LIVE].ready and found[INACTIVE].driver_alive

        wait_for(ready, 60, 0.1, "the service and its drivers")
        yield {"client": client, "endpoint": endpoint, "logs": tmp / "logs", "store": store, "tmp": tmp}


def test_invoke_runs_the_cascade_to_success_and_logs_every_topic(system, capsys):
    client = system["client"]
    goal = client.invoke("pick", LIVE)
    seen = []
    final = client.wait(goal, 120, on_status=seen.append)
    assert final.state == "succeeded", final.reason
    assert [s.segment for s in seen] == sorted(s.segment for s in seen)
    # 300 epochs stray, so the cascade may be split (a subgoal with no gripper action): every
    # segment is run, the extra subgoal passed through
    assert {s.segment for s in seen} == set(range(len(Cascade.load(system["store"] / "pick").segments)))

    log = wait_for(lambda: next(iter(system["logs"].glob(f"*{goal.goal_id}.mcap")), None), 10, 0.1, "the log")
    wait_for(lambda: info(log).complete, 10, 0.1, "the log to be closed")
    summary = info(log)
    topics = {t.topic: t for t in summary.topics}
    for topic, schema in ((keys.STATE, m.RobotState), (keys.CMD_JOINT_VELOCITY, m.JointVelocityCommand),
                          (keys.CMD_GRIPPER, m.GripperCommand), (keys.EXECUTOR_TRACE, m.ExecutorTrace),
                          (keys.EXECUTOR_CONFIG, m.GoalConfig)):
        entry = topics[keys.robot_key(LIVE, topic)]
        assert entry.schema_name == m.schema_name(schema) and entry.messages > 0
    assert topics[keys.goal_status(LIVE, goal.goal_id)].schema_name == "cascade.GoalStatus"
    assert [g.state for g in summary.goals if g.goal_id == goal.goal_id] == ["succeeded"]
    # Every recorded message decodes as its schema says; no state the driver sent is missing.
    # (the log's Foxglove channels, /<robot>/..., are derived from these and checked in test_foxglove_*)
    for record in read_messages(log):
        if record.topic.startswith("cascade/v1/"):
            m.decode(record.data, m.BY_SCHEMA[record.schema_name])
    seqs = [m.decode(r.data, m.RobotState).seq for r in read_messages(log) if r.topic == keys.robot_key(LIVE, keys.STATE)]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))

    report = rerun(log, system["store"])
    assert report.goal_id == goal.goal_id and report.steps > 100
    assert report.matches, report.divergence
    assert main(["replay", str(log), "--rerun", "--store", str(system["store"])]) == 0

    # A skill that is not the one the log ran (same name and version, other weights) diverges at once.
    other = system["tmp"] / "other-store"
    learn.save(learn.train(read_demo(example_demo_path()), TrainConfig(epochs=50, seed=7)), other, "pick")
    capsys.readouterr()
    assert main(["replay", str(log), "--rerun", "--store", str(other)]) == 1
    out = capsys.readouterr().out
    assert "first divergence at decision 0" in out and "is another artifact than the one the goal ran" in out


def test_a_client_that_hears_no_status_still_gets_the_goals_end_by_asking(system):
    """A subscription routed too late for a short goal (seen once through a router, under load):
    its statuses never reach the client, which then asks goals/<id>/status."""
    client = system["client"]
    goal = client.invoke("pick", LIVE)
    watched = (goal.robot, goal.goal_id)
    watch = client._watched[watched]
    statuses, alive = watch.subscribers
    statuses.undeclare()                                        # its statuses go nowhere: deaf
    watch.subscribers = (alive,)
    final = client.wait(goal, 120)
    assert final.state == "succeeded" and final.goal_id == goal.goal_id and final.progress == 1.0
    asked = client.query(keys.goal_status(LIVE, goal.goal_id), m.GoalStatus)
    assert asked == final                                       # the ended goal's last status, kept
    with pytest.raises(ServiceError) as unknown:
        client.query(keys.goal_status(LIVE, "nosuchgoal"), m.GoalStatus)
    assert unknown.value.code == "UNAVAILABLE"                  # nothing answers for a goal it never ran


def test_a_busy_robot_refuses_a_second_goal_and_cancel_stops_the_first(system):
    client = system["client"]
    goal = client.invoke("pick", LIVE)
    with pytest.raises(ServiceError) as refused:
        client.invoke("pick", LIVE)
    assert refused.value.code == "INVALID_STATE"
    client.cancel(goal.goal_id, by="the test's operator")
    final = client.wait(goal, 30)
    assert (final.state, final.reason) == ("canceled", "canceled on request by the test's operator")


@pytest.mark.parametrize("robot, skill, code", [
    (LIVE, "no-such-skill", "NOT_FOUND"),
    (NO_DRIVER, "pick", "DRIVER_UNAVAILABLE"),
    (INACTIVE, "pick", "INVALID_STATE"),
])
def test_invocations_that_cannot_run_get_a_coded_refusal(system, robot, skill, code):
    with pytest.raises(ServiceError) as refused:
        system["client"].invoke(skill, robot)
    assert refused.value.code == code


def test_a_store_that_cannot_be_read_is_an_unavailable_refusal_not_silence(system):
    # The code UNAVAILABLE was not in ErrorReply's vocabulary: encoding the refusal failed, and
    # the client heard nothing, which reads as no service at all.
    looped = system["store"] / "looped"
    looped.symlink_to(looped)                     # reading it fails: too many levels of symbolic links
    try:
        with pytest.raises(ServiceError) as refused:
            system["client"].invoke("looped", LIVE)
        assert refused.value.code == "UNAVAILABLE" and "the skill store cannot be read" in str(refused.value)
    finally:
        looped.unlink()


def test_a_wildcard_skills_query_hears_every_robot_on_its_own_key(system):
    # Each robot answered on the query's own wildcard key, and Zenoh kept one of the four replies.
    replies = list(system["client"].session.get("cascade/v1/*/skills/list", timeout=5))
    robots = sorted(keys.parse(str(r.ok.key_expr)).robot for r in replies if r.ok is not None)
    assert robots == sorted([LIVE, SPARE, NO_DRIVER, INACTIVE])


@pytest.mark.parametrize("verb", [("serve", "--store", "STORE"), ("driver", "--kind", "mock")])
def test_a_second_service_or_driver_for_a_robot_id_is_refused(system, verb):
    # Both used to start: two services ran every goal, two drivers both took the commands.
    args = [a.replace("STORE", str(system["store"])) for a in verb]
    proc = subprocess.run([sys.executable, "-m", "tools", *args, "--robot", LIVE, "--connect", system["endpoint"]],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 10, proc.stderr        # InvalidState
    assert f"another live process holds cascade/v1/{LIVE}/" in proc.stderr and "Traceback" not in proc.stderr
    assert {s.robot: s for s in system["client"].status()}[LIVE].ready


def test_a_malformed_invoke_payload_is_refused(system):
    client = system["client"]
    replies = list(client.session.get(keys.invoke(LIVE, "pick"), payload=b'{"version": "newest"}', timeout=5))
    assert len(replies) == 1 and replies[0].ok is None
    assert m.decode(replies[0].err.payload.to_bytes(), m.ErrorReply).code == "INVALID_ARGUMENT"


def test_a_new_version_is_picked_up_without_a_restart(system):
    client = system["client"]
    learn.save(learn.train(read_demo(example_demo_path()), TrainConfig(epochs=100, seed=1)), system["store"], "pick")
    assert next(s for s in client.skills(LIVE) if s.name == "pick").versions == [1, 2]
    goal = client.invoke("pick", LIVE)
    assert goal.version == 2
    client.cancel(goal)
    assert client.wait(goal, 30).state == "canceled"


def test_a_killed_driver_aborts_its_goal(system):
    client = system["client"]
    with spawn("driver", "--kind", "mock", "--robot", SPARE, "--connect", system["endpoint"],
               log=system["tmp"] / "spare.log") as driver:
        wait_for(lambda: client.ready(SPARE),
                 30, 0.1, "the spare driver")
        goal = client.invoke("pick", SPARE)
        wait_for(lambda: next(s for s in client.status() if s.robot == SPARE).state == "running", 10, 0.05,
                 "the goal to run")
        os.kill(driver.pid, signal.SIGKILL)
        final = client.wait(goal, 20)
    assert final.state == "aborted" and "DRIVER_UNAVAILABLE" in final.reason
    # The log says so too, and `cascade plot LOG` titles the run with it.
    log = wait_for(lambda: next(iter(system["logs"].glob(f"*{goal.goal_id}.mcap")), None), 10, 0.1, "the log")
    wait_for(lambda: outcome(log, goal.goal_id).startswith(", aborted: DRIVER_UNAVAILABLE"), 10, 0.1,
             "the abort in the log")


def test_a_busy_polling_service_runs_goals_and_logs_every_state(store, tmp_path):
    """`control.busy_poll`, pinned: states from ring channels, polled while the goal runs, handled
    in order between goals; the log still holds every state the driver sent."""
    endpoint = free_endpoint()
    with spawn("serve", "--robot", LIVE, "--store", str(store), "--log-dir", str(tmp_path / "logs"), "--log-per",
               "run", "--busy-poll", "--cpu", str(max(os.sched_getaffinity(0))), "--listen", endpoint,
               log=tmp_path / "serve.log"), \
            spawn("driver", "--kind", "mock", "--robot", LIVE, "--lockstep", "--rate", "20", "--connect", endpoint,
                  log=tmp_path / "driver.log"), \
            Client(client_settings(endpoint)) as client:
        wait_for(lambda: client.ready(), 60, 0.1, "the driver")
        goal = client.invoke("pick", LIVE)
        assert client.wait(goal, 120).state == "succeeded"
    [log] = (tmp_path / "logs").glob("*.mcap")
    seqs = [m.decode(r.data, m.RobotState).seq for r in read_messages(log) if r.topic == keys.robot_key(LIVE, keys.STATE)]
    assert len(seqs) > 100 and seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    report = rerun(log, store, goal.goal_id)
    assert report.steps > 100 and report.matches, report.divergence


def test_one_log_per_run_holds_every_goal(store, tmp_path):
    endpoint = free_endpoint()
    with spawn("serve", "--robot", LIVE, "--store", str(store), "--log-dir", str(tmp_path / "logs"), "--log-per",
               "run", "--listen", endpoint, log=tmp_path / "serve.log"), \
            spawn("driver", "--kind", "mock", "--robot", LIVE, "--lockstep", "--rate", "20", "--connect", endpoint,
                  log=tmp_path / "driver.log"), \
            Client(client_settings(endpoint)) as client:
        wait_for(lambda: client.ready(), 60, 0.1, "the driver")
        goals = []
        for _ in range(2):
            goals.append(client.invoke("pick", LIVE))
            assert client.wait(goals[-1], 120).state == "succeeded"
    logs = list((tmp_path / "logs").glob("*.mcap"))
    assert len(logs) == 1                 # closed when the service stopped
    summary = info(logs[0])
    assert summary.complete and sorted(g.goal_id for g in summary.goals) == sorted(g.goal_id for g in goals)
    for goal in goals:
        assert rerun(logs[0], store, goal.goal_id).matches


def test_a_router_joins_service_driver_and_client_that_never_meet(store, tmp_path):
    """The deployment across hosts, on loopback: everything connects to `cascade router`."""
    router = free_endpoint()
    with spawn("router", "--listen", router, log=tmp_path / "router.log"), \
            spawn("serve", "--robot", LIVE, "--store", str(store), "--log-dir", str(tmp_path / "logs"),
                  "--connect", router, log=tmp_path / "serve.log"), \
            spawn("driver", "--kind", "mock", "--robot", LIVE, "--lockstep", "--rate", "20", "--connect", router,
                  log=tmp_path / "driver.log"), \
            Client(client_settings(router)) as client:
        wait_for(lambda: client.ready(), 60, 0.1, "service and driver")
        assert client.wait(client.invoke("pick", LIVE), 120).state == "succeeded"


def test_an_active_driver_is_ready_only_once_it_has_described_itself(store, tmp_path):
    """Its mode comes with its states, its description from a query of the service's own: until
    that is answered, status says active but not ready, and an invoke is refused, not run on an
    unknown arm."""
    from robots.kinematics import ArmModel
    from robots.mock.driver import MockDriver
    from robots.protocol.description import declare_info
    from robots.protocol.session import open_session
    from tools.bench_service import resting_state

    endpoint = free_endpoint()
    with spawn("serve", "--robot", LIVE, "--store", str(store), "--log-dir", str(tmp_path / "logs"),
               "--listen", endpoint, log=tmp_path / "serve.log"), \
            open_session(client_settings(endpoint)) as driver, Client(client_settings(endpoint)) as client:
        token = driver.liveliness().declare_token(keys.robot_key(LIVE, keys.DRIVER_ALIVE))
        state, model = driver.declare_publisher(keys.robot_key(LIVE, keys.STATE)), ArmModel.panda()
        seq = iter(range(1, 10**6))

        def status():
            n = next(seq)
            state.put(m.encode(resting_state(model, n, 0.05 * n)), encoding="application/json;cascade.RobotState")
            return next((s for s in client.status() if s.robot == LIVE), None)

        undescribed = wait_for(lambda: (s := status()) and s.driver_mode == "active" and s, 60, 0.1, "an active driver")
        assert undescribed.driver_alive and not undescribed.ready and undescribed.driver == ""
        with pytest.raises(ServiceError) as refused:
            client.invoke("pick", LIVE)
        assert refused.value.code == "INVALID_STATE" and "described itself" in str(refused.value)
        # described while it was still inactive (a driver configured, then activated)
        description = declare_info(driver, LIVE, MockDriver().description, mode="inactive")
        described = wait_for(lambda: (s := status()) and s.ready and s, 30, 0.1, "the description to be fetched")
        assert described.driver_mode == "active" and described.driver == MockDriver().description.driver
        goal = client.invoke("pick", LIVE)
        log = wait_for(lambda: next(iter((tmp_path / "logs").glob(f"*{goal.goal_id}.mcap")), None), 10, 0.1, "the log")
        configs = wait_for(lambda: [m.decode(r.data, m.GoalConfig) for r in read_messages(log)
                                    if r.topic == keys.robot_key(LIVE, keys.EXECUTOR_CONFIG)], 10, 0.1, "its config")
        assert configs[0].driver.mode == "active"        # as the goal ran, not as first described
        client.cancel(goal)
        description.undeclare()
        token.undeclare()


def test_a_republished_observation_gets_the_same_answer_without_a_second_step(store, tmp_path):
    """A lockstep driver held after a reset republishes its unchanged state under a new seq:
    the executor must step once on it, as `cascade eval` does, and the driver get its answer."""
    from robots.kinematics import ArmModel
    from robots.mock.driver import MockDriver
    from robots.protocol.description import declare_info
    from robots.protocol.session import open_session
    from tools.bench_service import resting_state

    endpoint, answers = free_endpoint(), {}
    with spawn("serve", "--robot", LIVE, "--store", str(store), "--log-dir", str(tmp_path / "logs"),
               "--listen", endpoint, log=tmp_path / "serve.log"), \
            open_session(client_settings(endpoint)) as driver, Client(client_settings(endpoint)) as client:
        description = declare_info(driver, LIVE, MockDriver().description)
        token = driver.liveliness().declare_token(keys.robot_key(LIVE, keys.DRIVER_ALIVE))
        commands = driver.declare_subscriber(keys.robot_key(LIVE, keys.CMD_JOINT_VELOCITY), lambda s: answers.update(
            {(c := m.decode(s.payload.to_bytes(), m.JointVelocityCommand)).state_seq: c}))
        state, model = driver.declare_publisher(keys.robot_key(LIVE, keys.STATE)), ArmModel.panda()

        def publish(seq, t):
            state.put(m.encode(resting_state(model, seq, t)), encoding="application/json;cascade.RobotState")

        def ready():
            publish(0, 0.0)
            return client.ready()

        wait_for(ready, 60, 0.1, "the service to see the driver")
        goal = client.invoke("pick", LIVE)
        for seq, t in ((10, 1.0), (11, 1.0), (12, 1.05)):     # 11 republishes 10's observation
            publish(seq, t)
            wait_for(lambda: seq in answers, 10, 0.01, f"the answer to state {seq}")
        assert answers[11].velocity == answers[10].velocity and answers[11].seq != answers[10].seq
        client.cancel(goal.goal_id)
        assert client.wait(goal, 10).state == "canceled"
        token.undeclare()
        commands.undeclare()
        description.undeclare()
    log = wait_for(lambda: next(iter((tmp_path / "logs").glob(f"*{goal.goal_id}.mcap")), None), 10, 0.1, "the log")
    wait_for(lambda: info(log).complete, 10, 0.1, "the log to be closed")
    traced = [m.decode(r.data, m.ExecutorTrace).state_seq for r in read_messages(log)
              if r.topic == keys.robot_key(LIVE, keys.EXECUTOR_TRACE)]
    assert traced == [10, 12]                                  # stepped once per observation
    assert rerun(log, store, goal.goal_id).matches


def test_a_hand_held_back_short_of_its_grasp_grips_there_and_the_log_says_so(store, tmp_path):
    """A floor 12 mm above the grasp subgoal (tests/integration/floor_driver.py): the executor's
    contact test (service/contact.py) grips there, the goal succeeds, and the session log says
    that the segment arrived by contact, how far from its subgoal."""
    from tools.processes import stop

    grasp = Cascade.load(store / "pick").segments[0]
    assert grasp.gripper != 0.0
    x, y, z = grasp.subgoal
    endpoint = free_endpoint()
    with spawn("serve", "--robot", LIVE, "--store", str(store), "--log-dir", str(tmp_path / "logs"),
               "--listen", endpoint, log=tmp_path / "serve.log"), \
            open(tmp_path / "floor.log", "wb") as out, Client(client_settings(endpoint)) as client:
        floor = subprocess.Popen([sys.executable, "-m", "tests.integration.floor_driver", endpoint, LIVE,
                                  str(x), str(y), str(z + 1.5 * grasp.epsilon)], stdout=out, stderr=subprocess.STDOUT)
        try:
            wait_for(client.ready, 60, 0.1, "the service and the floor driver")
            goal = client.invoke("pick", LIVE)
            final = client.wait(goal, 120)
        finally:
            stop(floor)
    assert final.state == "succeeded", final.reason
    log = wait_for(lambda: next(iter((tmp_path / "logs").glob(f"*{goal.goal_id}.mcap")), None), 10, 0.1, "the log")
    wait_for(lambda: info(log).complete, 10, 0.1, "the log to be closed")
    said = [m.decode(r.data, m.Log).message for r in read_messages(log) if r.topic == keys.robot_key(LIVE, keys.LOG)]
    contact = [text for text in said if "arrived by contact" in text]
    assert len(contact) == 1 and contact[0].startswith(f"goal {goal.goal_id}: segment 0 arrived by contact, ")
    short_mm = float(contact[0].split("contact, ")[1].split(" mm")[0])
    assert 1000 * grasp.epsilon < short_mm < 3000 * grasp.epsilon


def test_a_client_waiting_on_a_service_killed_with_kill_9_hears_it_went_away(store, tmp_path):
    # Connected straight to the service, as by default: Zenoh reports a token lost with its
    # connection only to a subscriber that has heard of it, and the client's wait never ended.
    endpoint = free_endpoint()
    serve = ["serve", "--store", str(store), "--log-dir", str(tmp_path / "logs"), "--listen", endpoint,
             "--robot", LIVE, "--state-timeout", "5"]      # the goal must outlast a loaded host's late states
    with spawn(*serve, log=tmp_path / "serve.log") as service, \
            spawn("driver", "--kind", "mock", "--robot", LIVE, "--rate", "20", "--connect", endpoint,
                  log=tmp_path / "driver.log"), \
            Client(client_settings(endpoint)) as client:
        wait_for(lambda: any(s.ready for s in client.status()), 60, 0.1, "the service and its driver")
        goal = client.invoke("pick", LIVE)
        running = queue.Queue()
        waiter_error = []

        def wait():
            try:
                client.wait(goal, 60, on_status=running.put)
            except ServiceError as e:
                waiter_error.append(e)

        waiter = threading.Thread(target=wait, daemon=True)
        waiter.start()
        running.get(timeout=30)                  # the goal runs: its first status came
        os.kill(service.pid, signal.SIGKILL)
        waiter.join(20)
        assert not waiter.is_alive(), "the wait did not hear that the service went away"
        with pytest.raises(ServiceError) as again:          # was NOT_FOUND: "not a goal this client invoked"
            client.wait(goal, 1)
    assert waiter_error and waiter_error[0].code == "UNAVAILABLE" and "went away" in waiter_error[0].message
    assert again.value.code == "UNAVAILABLE" and again.value.message == waiter_error[0].message


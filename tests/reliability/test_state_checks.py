"""States the service must not act on, and silence it must notice: real `cascade serve` and
driver processes on loopback, real signals (issue 11, items 6-8)."""

import os
import signal
import time

import msgspec
import pytest

from robots.kinematics import ArmModel
from robots.mock.driver import MockDriver
from robots.protocol.description import declare_info
from robots.protocol import keys
from robots.protocol import messages as m
from robots.protocol.session import open_session
from service.client import Client, ServiceError
from service.logfile import info
from tests.processes import client_settings, free_endpoint, spawn, wait_for
from tools.bench_service import resting_state

ROBOT = "panda0"
STATE_SCHEMA = "application/json;cascade.RobotState"
STOPPED_S = 1.5


@pytest.fixture(scope="module")
def store(pick_store):
    return pick_store


def status(client) -> m.ServiceStatus | None:
    return next((s for s in client.status() if s.robot == ROBOT), None)


def driver_active(client) -> bool:
    return getattr(status(client), "ready", False)


def test_a_forged_state_aborts_the_goal_and_a_flood_of_them_is_counted_not_logged(store, tmp_path):
    endpoint, answers, logs = free_endpoint(), {}, []
    with spawn("serve", "--robot", ROBOT, "--store", str(store), "--log-dir", str(tmp_path / "logs"),
               "--listen", endpoint, log=tmp_path / "serve.log"), \
            open_session(client_settings(endpoint)) as driver, Client(client_settings(endpoint)) as client:
        subs = [declare_info(driver, ROBOT, MockDriver().description)]
        token = driver.liveliness().declare_token(keys.robot_key(ROBOT, keys.DRIVER_ALIVE))
        subs += [driver.declare_subscriber(keys.robot_key(ROBOT, keys.CMD_JOINT_VELOCITY), lambda s: answers.update(
                    {(c := m.decode(s.payload.to_bytes(), m.JointVelocityCommand)).state_seq: c})),
                driver.declare_subscriber(keys.robot_key(ROBOT, keys.LOG), lambda s: logs.append(
                    m.decode(s.payload.to_bytes(), m.Log)))]
        publisher, model = driver.declare_publisher(keys.robot_key(ROBOT, keys.STATE)), ArmModel.panda()

        def publish(state):
            publisher.put(m.encode(state), encoding=STATE_SCHEMA)

        def ready():
            publish(resting_state(model, 0, 0.0))
            return driver_active(client)

        wait_for(ready, 60, 0.1, "the service to see the driver")
        goal = client.invoke("pick", ROBOT)
        publish(resting_state(model, 10, 1.0))
        wait_for(lambda: 10 in answers, 10, 0.01, "the answer to a true state")
        true = resting_state(model, 11, 1.05)
        forged = msgspec.structs.replace(true, ee_pose=msgspec.structs.replace(
            true.ee_pose, pose=msgspec.structs.replace(true.ee_pose.pose, orientation=m.Quaternion(1.0, 1.0, 1.0, 1.0))))
        publish(forged)
        final = client.wait(goal, 10)
        assert final.state == "aborted" and final.reason.startswith("STATE_QUATERNION"), final.reason
        # The stopping command and the goal's status travel separately: wait for the command.
        wait_for(lambda: 11 in answers, 10, 0.01, "the stopping command answering the forged state")
        assert not any(answers[11].velocity), "the forged state must get only the stopping command"

        before = len(logs)
        far = resting_state(model, 0, 2.0)
        far = msgspec.structs.replace(far, ee_pose=msgspec.structs.replace(
            far.ee_pose, pose=msgspec.structs.replace(far.ee_pose.pose, position=m.Vector3(100.0, 0.0, 0.5))))
        sent, started = 2000, time.monotonic()
        for seq in range(sent):                       # ~2 kHz, as the probe's flood
            publish(msgspec.structs.replace(far, seq=100 + seq))
            time.sleep(0.0005)
        flood_s = time.monotonic() - started
        wait_for(lambda: status(client).rejected + status(client).dropped >= sent, 20, 0.1, "the flood counted")
        time.sleep(0.5)
        final_status = status(client)
        token.undeclare()
        for s in subs:
            s.undeclare()
    assert final_status.rejected_reasons.get("STATE_POSE", 0) >= 1
    assert final_status.rejected_reasons.get("STATE_QUATERNION") == 1
    flood_logs = [entry for entry in logs[before:] if "STATE_POSE" in entry.message]
    assert 1 <= len(flood_logs) <= flood_s + 2, f"{len(flood_logs)} log messages for a {flood_s:.1f} s flood"


def test_a_hung_driver_is_caught_by_the_state_timeout_not_the_liveliness_lease(store, tmp_path):
    endpoint = free_endpoint()
    with spawn("serve", "--robot", ROBOT, "--store", str(store), "--log-dir", str(tmp_path / "logs"),
               "--listen", endpoint, log=tmp_path / "serve.log"), \
            spawn("driver", "--kind", "mock", "--robot", ROBOT, "--connect", endpoint, "--rate", "20",
                  log=tmp_path / "driver.log") as driver, \
            Client(client_settings(endpoint)) as client:
        wait_for(lambda: driver_active(client), 60, 0.1, "the driver")
        goal = client.invoke("pick", ROBOT)
        wait_for(lambda: status(client).state == "running", 10, 0.02, "the goal to run")
        os.kill(driver.pid, signal.SIGSTOP)
        try:
            final = client.wait(goal, 20)
        finally:
            os.kill(driver.pid, signal.SIGCONT)
    assert final.state == "aborted", final
    assert final.reason.startswith("DRIVER_UNAVAILABLE: no state from the driver"), final.reason
    assert "(the state timeout is " in final.reason       # the limit it went past, not only the silence


def test_a_service_stopped_mid_goal_does_not_blame_the_driver(store, tmp_path):
    # After SIGSTOP / SIGCONT of the service the goal aborted as "no state from the driver".
    endpoint = free_endpoint()
    with spawn("serve", "--robot", ROBOT, "--store", str(store), "--log-dir", str(tmp_path / "logs"),
               "--listen", endpoint, log=tmp_path / "serve.log") as service, \
            spawn("driver", "--kind", "mock", "--robot", ROBOT, "--connect", endpoint, "--rate", "20",
                  log=tmp_path / "driver.log"), \
            Client(client_settings(endpoint)) as client:
        wait_for(lambda: driver_active(client), 60, 0.1, "the driver")
        goal = client.invoke("pick", ROBOT)
        wait_for(lambda: status(client).state == "running", 10, 0.02, "the goal to run")
        os.kill(service.pid, signal.SIGSTOP)
        time.sleep(STOPPED_S)
        os.kill(service.pid, signal.SIGCONT)

        def ended():
            try:
                final = client.query(keys.goal_status(ROBOT, goal.goal_id), m.GoalStatus)
            except Exception:
                return None
            return final if final.state in m.TERMINAL else None

        final = wait_for(ended, 30, 0.1, "the goal to end")
    assert final.state == "aborted", final
    assert final.reason.startswith("UNAVAILABLE: the service itself did not run for"), final.reason


def test_a_hardware_fault_with_the_longest_message_ends_the_goal_announced_and_logged(store, tmp_path):
    endpoint, answers = free_endpoint(), {}
    with spawn("serve", "--robot", ROBOT, "--store", str(store), "--log-dir", str(tmp_path / "logs"),
               "--listen", endpoint, log=tmp_path / "serve.log"), \
            open_session(client_settings(endpoint)) as driver, Client(client_settings(endpoint)) as client:
        subs = [declare_info(driver, ROBOT, MockDriver().description),
                driver.declare_subscriber(keys.robot_key(ROBOT, keys.CMD_JOINT_VELOCITY), lambda s: answers.update(
                    {(c := m.decode(s.payload.to_bytes(), m.JointVelocityCommand)).state_seq: c}))]
        token = driver.liveliness().declare_token(keys.robot_key(ROBOT, keys.DRIVER_ALIVE))
        publisher, model = driver.declare_publisher(keys.robot_key(ROBOT, keys.STATE)), ArmModel.panda()

        def ready():
            publisher.put(m.encode(resting_state(model, 0, 0.0)), encoding=STATE_SCHEMA)
            return driver_active(client)

        wait_for(ready, 60, 0.1, "the service to see the driver")
        goal = client.invoke("pick", ROBOT)
        publisher.put(m.encode(resting_state(model, 10, 1.0)), encoding=STATE_SCHEMA)
        wait_for(lambda: 10 in answers, 10, 0.01, "the answer to a state")
        fault = m.DriverFault(timestamp=m.now(), seq=0, robot=ROBOT, code="HARDWARE_FAULT", message="r" * m.MAX_TEXT)
        driver.put(keys.robot_key(ROBOT, keys.DRIVER_FAULT), m.encode(fault))
        final = client.wait(goal, 10)
        asked = client.query(keys.goal_status(ROBOT, goal.goal_id), m.GoalStatus)
        wait_for(lambda: getattr(status(client), "state", "") == "idle", 10, 0.05, "the robot to be free")
        log = wait_for(lambda: next(iter((tmp_path / "logs").glob(f"*{goal.goal_id}.mcap")), None), 10, 0.1, "the log")
        wait_for(lambda: info(log).complete, 10, 0.1, "the goal's log to be closed")
        token.undeclare()
        for s in subs:
            s.undeclare()
    assert final.state == "aborted" and final.reason.startswith("HARDWARE_FAULT: rrr"), final.reason[:40]
    assert len(final.reason) == m.MAX_TEXT and asked.state == "aborted"
    assert info(log).goals[-1].state == "aborted"


def test_a_driver_that_faulted_or_fell_silent_is_not_ready_and_refuses_goals(store, tmp_path):
    # A Franka whose connection was cut stays alive but sends no state: the service still showed it
    # active and ready, took the goal, and aborted it 12 s later for the silence.
    endpoint = free_endpoint()
    with spawn("serve", "--robot", ROBOT, "--store", str(store), "--log-dir", str(tmp_path / "logs"),
               "--listen", endpoint, log=tmp_path / "serve.log"), \
            open_session(client_settings(endpoint)) as driver, Client(client_settings(endpoint)) as client:
        subs = [declare_info(driver, ROBOT, MockDriver().description)]
        token = driver.liveliness().declare_token(keys.robot_key(ROBOT, keys.DRIVER_ALIVE))
        publisher, model = driver.declare_publisher(keys.robot_key(ROBOT, keys.STATE)), ArmModel.panda()
        seq = iter(range(10**6))

        def ready():
            publisher.put(m.encode(resting_state(model, next(seq), 0.05 * next(seq))), encoding=STATE_SCHEMA)
            return driver_active(client)

        wait_for(ready, 60, 0.1, "the service to see the driver")
        time.sleep(2.0)                        # silence: the unknown driver's timeout is at most 1 s
        silent = status(client)
        with pytest.raises(ServiceError) as refused:
            client.invoke("pick", ROBOT)
        assert not silent.ready and silent.driver_mode == "active"
        assert refused.value.code == "DRIVER_UNAVAILABLE" and "is alive but sent no state for" in str(refused.value)

        wait_for(ready, 10, 0.1, "the driver heard again")
        fault = m.DriverFault(timestamp=m.now(), seq=0, robot=ROBOT, code="HARDWARE_FAULT", message="reflex")
        driver.put(keys.robot_key(ROBOT, keys.DRIVER_FAULT), m.encode(fault))
        faulted = wait_for(lambda: (s := status(client)) is not None and s.driver_mode == "inactive" and s, 10, 0.05,
                           "the fault to make the driver inactive")
        with pytest.raises(ServiceError) as refused:
            client.invoke("pick", ROBOT)
        token.undeclare()
        for s in subs:
            s.undeclare()
    assert not faulted.ready
    assert refused.value.code == "INVALID_STATE" and "is inactive, not active" in str(refused.value)

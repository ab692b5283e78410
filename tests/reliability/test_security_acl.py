"""Access control across real processes (issue 11, item 10): `cascade serve` as the router that
checks passwords and roles, a mock driver and the test's own sessions, each started with its
role's file from `cascade security make-profile`. What a role may not do must never reach the
others; what it may do must still work end to end."""

import time
from dataclasses import replace

import msgspec
import pytest

from robots.errors import Unreachable
from robots.kinematics import ArmModel
from robots.protocol import keys
from robots.protocol import messages as m
from robots.protocol.session import open_session, put
from service.client import Client, ServiceError
from service.logfile import info
from tests.processes import client_settings, free_endpoint, spawn, wait_for
from tests.reliability.profiles import edited, role
from tests.wire import ROBOT, Peer
from tools.bench_service import resting_state
from tools.cli import main

NO_DRIVER = "panda1"


def credentials(**usrpwd):
    return lambda config: config["transport"]["auth"]["usrpwd"].update(usrpwd)


def service_status(client, robot: str = ROBOT) -> m.ServiceStatus | None:
    return next((s for s in client.status() if s.robot == robot), None)


def forged_state(model, seq: int) -> m.RobotState:
    """A state the service refuses and counts (STATE_QUATERNION), if it ever gets it."""
    true = resting_state(model, seq, 1.0)
    pose = msgspec.structs.replace(true.ee_pose.pose, orientation=m.Quaternion(1.0, 1.0, 1.0, 1.0))
    return msgspec.structs.replace(true, ee_pose=msgspec.structs.replace(true.ee_pose, pose=pose))


@pytest.fixture(scope="module")
def store(pick_store):
    return pick_store


@pytest.fixture(scope="module")
def system(store, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("secured")
    endpoint, profile = free_endpoint(), tmp / "profile"
    assert main(["security", "make-profile", "--out", str(profile), "--listen", endpoint]) == 0
    with spawn("serve", "--robot", ROBOT, "--robot", NO_DRIVER, "--store", str(store), "--log-dir", str(tmp / "logs"),
               "--zenoh-config", str(profile / "service.json5"), log=tmp / "serve.log"), \
            spawn("driver", "--kind", "mock", "--robot", ROBOT, "--lockstep", "--rate", "20",
                  "--zenoh-config", str(profile / "driver.json5"), log=tmp / "driver.log"), \
            Client(role(profile, "operator")) as operator:
        wait_for(lambda: getattr(service_status(operator), "ready", False), 60, 0.1,
                 "the secured service and its driver")
        yield {"operator": operator, "profile": profile, "endpoint": endpoint, "tmp": tmp}


@pytest.mark.parametrize("who", ["no credentials", "wrong password", "unknown user"])
def test_a_session_without_a_known_user_and_password_cannot_open(system, who):
    """The router drops the link during the handshake: opening fails as if nothing listened."""
    profile, out = system["profile"], system["tmp"] / f"{who.replace(' ', '-')}.json5"
    settings = {"no credentials": client_settings(system["endpoint"]),
                "wrong password": edited(profile, "operator", out, credentials(password="guessed")),
                "unknown user": edited(profile, "operator", out, credentials(user="mallory"))}[who]
    with pytest.raises(Unreachable, match="nothing answered"):
        open_session(replace(settings, wait_s=2.0))


def test_an_operator_can_neither_command_the_driver_nor_forge_the_state_the_service_acts_on(system):
    operator, model = system["operator"], ArmModel.panda()
    with open_session(role(system["profile"], "operator")) as session, \
            open_session(role(system["profile"], "driver")) as as_driver:
        intruder = Peer(session)
        heard = []
        listener = as_driver.declare_subscriber(f"{keys.PREFIX}/{ROBOT}/cmd/**", heard.append)
        driver_before, service_before = intruder.status(), service_status(operator)
        for seq in range(1, 26):    # the probe: 0.5 rad/s on every joint, as a new sender
            intruder.command([0.5] * 7, seq, sender="intruder")
            intruder.gripper(1.0, seq, sender="intruder")
            put(session, keys.robot_key(ROBOT, keys.STATE), forged_state(model, 10_000 + seq))
            time.sleep(0.02)
        time.sleep(0.5)
        driver_after, service_after = intruder.status(), service_status(operator)
        assert heard == [], "a command published by an operator reached a driver's session"
        assert (driver_after.commands, driver_after.refused) == (driver_before.commands, driver_before.refused)
        assert driver_after.holder is None
        assert service_after.rejected == service_before.rejected, "the service saw the operator's forged state"

        # The same forged state from the driver's role does reach the service (and is refused).
        put(as_driver, keys.robot_key(ROBOT, keys.STATE), forged_state(model, 20_000))
        wait_for(lambda: service_status(operator).rejected > service_before.rejected, 10, 0.05,
                 "the driver role's forged state to be counted")
        listener.undeclare()


def test_a_driver_cannot_invoke_nor_an_operator_pass_for_a_driver(system):
    profile, operator = system["profile"], system["operator"]
    with Client(role(profile, "driver"), timeout=1.0) as as_driver:
        with pytest.raises(ServiceError) as refused:
            as_driver.invoke("pick", ROBOT)
        assert refused.value.code == "UNAVAILABLE"
        assert as_driver.status() == []
    with open_session(role(profile, "operator")) as session:
        token = session.liveliness().declare_token(keys.robot_key(NO_DRIVER, keys.DRIVER_ALIVE))
        time.sleep(0.5)
        assert service_status(operator, NO_DRIVER).driver_alive is False
        token.undeclare()


def test_a_viewer_may_look_but_not_deactivate_the_driver(system):
    with Client(role(system["profile"], "viewer"), timeout=1.0) as viewer:
        assert [s.robot for s in viewer.status()] == [ROBOT, NO_DRIVER]
        deactivate = m.ModeRequest(transition="deactivate")
        with pytest.raises(ServiceError) as refused:
            viewer.query(keys.robot_key(ROBOT, keys.DRIVER_MODE), m.DriverStatus, deactivate)
        assert refused.value.code == "UNAVAILABLE"
        with pytest.raises(ServiceError):
            viewer.invoke("pick", ROBOT)
    assert service_status(system["operator"]).driver_mode == "active"


def test_the_operator_invokes_a_skill_on_the_driver_and_it_succeeds(system):
    operator = system["operator"]
    goal = operator.invoke("pick", ROBOT)
    final = operator.wait(goal, 120)
    assert final.state == "succeeded", final.reason
    # what wait() falls back on when a published status misses it: the goal's status, asked for
    with Client(role(system["profile"], "viewer"), timeout=2.0) as viewer:
        for who in (operator, viewer):
            asked = who.query(keys.goal_status(ROBOT, goal.goal_id), m.GoalStatus)
            assert (asked.goal_id, asked.state) == (goal.goal_id, "succeeded")
    status = operator.query(keys.robot_key(ROBOT, keys.DRIVER_MODE), m.DriverStatus, m.ModeRequest())
    assert status.commands > 0
    log = wait_for(lambda: next(iter((system["tmp"] / "logs").glob(f"*{goal.goal_id}.mcap")), None), 10, 0.1, "the log")
    wait_for(lambda: info(log).complete, 10, 0.1, "the log to be closed")
    recorded = {t.topic for t in info(log).topics}
    assert {keys.robot_key(ROBOT, keys.STATE), keys.robot_key(ROBOT, keys.CMD_JOINT_VELOCITY)} <= recorded
    assert main(["status", "--zenoh-config", str(system["profile"] / "operator.json5")]) == 0


def test_behind_a_separate_router_the_roles_hold_the_same(store, tmp_path):
    """`make-profile --hub`: `cascade router` checks passwords and roles; the service joins it."""
    endpoint, profile = free_endpoint(), tmp_path / "profile"
    assert main(["security", "make-profile", "--out", str(profile), "--listen", endpoint, "--hub"]) == 0
    with spawn("router", "--zenoh-config", str(profile / "router.json5"), log=tmp_path / "router.log"), \
            spawn("serve", "--robot", ROBOT, "--store", str(store), "--log-dir", str(tmp_path / "logs"),
                  "--zenoh-config", str(profile / "service.json5"), log=tmp_path / "serve.log"), \
            spawn("driver", "--kind", "mock", "--robot", ROBOT, "--lockstep", "--rate", "20",
                  "--zenoh-config", str(profile / "driver.json5"), log=tmp_path / "driver.log"), \
            Client(role(profile, "operator")) as operator:
        wait_for(lambda: getattr(service_status(operator), "ready", False), 60, 0.1,
                 "the service and its driver through the router")
        final = operator.wait(operator.invoke("pick", ROBOT), 120)
        assert final.state == "succeeded", final.reason
        with Client(role(profile, "driver"), timeout=1.0) as as_driver, pytest.raises(ServiceError) as refused:
            as_driver.invoke("pick", ROBOT)
        assert refused.value.code == "UNAVAILABLE"


def test_a_teacher_records_a_scripted_demo_and_checks_the_driver_and_a_viewer_can_do_neither(system):
    # Neither role file worked with `record`: it subscribed to the robot's whole tree, which no
    # role may, and a scripted teach needs to command the arm, which only the service could.
    import subprocess
    import sys

    from skills.demo_io import read_demo
    from tests.integration.test_record_from_robot import TEACH
    from tests.processes import ROOT

    tmp, profile = system["tmp"], system["profile"]
    (tmp / "teach.yaml").write_text(TEACH)

    def record(who, *flags):
        return subprocess.run([sys.executable, "-m", "tools", "record", "--from-robot", ROBOT, "--out",
                               str(tmp / f"{who}.mcap"), "--zenoh-config", str(profile / f"{who}.json5"), *flags],
                              cwd=ROOT, capture_output=True, text=True, timeout=180)

    taught = record("teacher", "--script", str(tmp / "teach.yaml"))
    assert taught.returncode == 0, taught.stderr
    demo = read_demo(tmp / "teacher.mcap")
    assert demo.frames > 20 and {-1.0, 1.0} <= set(demo.gripper.tolist())
    counts = {t.topic: t.messages for t in info(tmp / "teacher.mcap").topics}
    assert counts[keys.robot_key(ROBOT, keys.CMD_JOINT_VELOCITY)] > 20       # its own commands, as they went out
    assert record("viewer", "--script", str(tmp / "teach.yaml")).returncode != 0     # a viewer commands nothing

    def driver_check(who):
        return subprocess.run([sys.executable, "-m", "tools", "driver-check", "--robot", ROBOT, "--zenoh-config",
                               str(profile / f"{who}.json5")], cwd=ROOT, capture_output=True, text=True, timeout=300)

    checked = driver_check("teacher")
    assert checked.returncode == 0 and "FAIL " not in checked.stdout, checked.stdout + checked.stderr


def test_a_second_driver_for_the_robot_is_refused_under_the_profile_too(system):
    # The driver role could not ask who held driver/alive: the check passed, and both drivers ran.
    import subprocess
    import sys

    from tests.processes import ROOT

    proc = subprocess.run([sys.executable, "-m", "tools", "driver", "--kind", "mock", "--robot", ROBOT,
                           "--zenoh-config", str(system["profile"] / "driver.json5")],
                          cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 10 and "another live process holds" in proc.stderr, proc.stderr

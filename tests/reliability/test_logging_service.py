"""A service whose log cannot be written: real `cascade serve` and mock driver processes on
loopback, a log directory it cannot write, a real full filesystem, SIGTERM (issue 11, item 13).

The test's own session is the router the service connects to, so it hears the service's log
topic from the service's first moment (an alarm about the log directory is raised at start)."""

import contextlib
import os
import signal
import subprocess
import uuid
from pathlib import Path
from typing import NamedTuple

import pytest
import yaml

from robots.protocol import keys
from robots.protocol import messages as m
from robots.protocol.session import ZenohSettings, open_session
from service import logfile
from service.client import Client, ServiceError
from service.journal import LOG_NAME
from tests.processes import client_settings, free_endpoint, spawn, wait_for
from tools.cli import main

ROBOT = "panda0"


@pytest.fixture(scope="module")
def store(pick_store):
    return pick_store


@pytest.fixture
def unwritable_dir(tmp_path):
    """A log directory this process cannot write. Root writes through chmod 0o555, so as root:
    a directory whose parent is a regular file."""
    if os.geteuid() != 0:
        logs = tmp_path / "logs"
        logs.mkdir()
        logs.chmod(0o555)
        yield logs
        logs.chmod(0o755)
    else:
        (tmp_path / "a-file").write_text("not a directory")
        yield tmp_path / "a-file" / "logs"


@pytest.fixture
def full_disk(tmp_path):
    """A real 256 KiB tmpfs, filled up to its last 48 KiB (a goal's first record, its config with
    the driver's URDF, takes ~13 KiB); skipped where mounting is not allowed."""
    disk = tmp_path / "disk"
    disk.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(disk)], capture_output=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {mounted.stderr.decode().strip()}")
    try:
        free = os.statvfs(disk).f_bavail * os.statvfs(disk).f_frsize
        (disk / "filler").write_bytes(bytes(free - 48 * 1024))
        yield disk
    finally:
        subprocess.run(["umount", "-l", str(disk)], check=False)


class Listener:
    """The router the service connects to: the service's log-health messages, and how many
    states and joint-velocity commands went by."""

    def __init__(self, session):
        self.health: list[m.Log] = []
        self.states = self.commands = 0
        self._entities = [
            session.declare_subscriber(keys.robot_key(ROBOT, keys.LOG), self._on_log),
            session.declare_subscriber(keys.robot_key(ROBOT, keys.STATE), self._on_state),
            session.declare_subscriber(keys.robot_key(ROBOT, keys.CMD_JOINT_VELOCITY), self._on_command)]

    def _on_log(self, sample):
        message = m.decode(sample.payload.to_bytes(), m.Log)
        if message.name == LOG_NAME:
            self.health.append(message)

    def _on_state(self, sample):
        self.states += 1

    def _on_command(self, sample):
        self.commands += 1

    def alarms(self) -> list[str]:
        return [message.message for message in self.health if message.level >= 4]


class Running(NamedTuple):
    serve: subprocess.Popen
    client: Client
    listener: Listener
    output: Path          # what serve printed, stdout and stderr
    endpoint: str         # where serve listens


@contextlib.contextmanager
def service(store, tmp_path, log: dict, driver: tuple = ("--lockstep", "--rate", "20")):
    """`cascade serve` connected to the test's router, a mock driver, a client."""
    hub, endpoint = free_endpoint(), free_endpoint()
    config = {"robots": [ROBOT], "store": str(store), "log": log}
    (tmp_path / "service.yaml").write_text(yaml.safe_dump(config))
    output = tmp_path / f"serve-{uuid.uuid4().hex[:6]}.log"
    with open_session(ZenohSettings("router", listen=(hub,))) as session:
        listener = Listener(session)
        with spawn("serve", "--config", str(tmp_path / "service.yaml"), "--listen", endpoint, "--connect", hub,
                   log=output) as serve, \
                spawn("driver", "--kind", "mock", "--robot", ROBOT, *driver, "--connect", endpoint,
                      log=tmp_path / "driver.log"), \
                Client(client_settings(endpoint)) as client:
            wait_for(lambda: status(client) and status(client).ready, 60, 0.1,
                     "the service and its driver")
            yield Running(serve, client, listener, output, endpoint)


def status(client) -> m.ServiceStatus | None:
    return next((s for s in client.status() if s.robot == ROBOT), None)


def terminate(serve) -> int:
    """SIGTERM, as a supervisor stops the service; its exit status (it must end, and soon)."""
    serve.send_signal(signal.SIGTERM)
    return serve.wait(timeout=10)


def test_an_unwritable_log_directory_lets_goals_run_with_one_alarm(store, tmp_path, unwritable_dir, capsys):
    with service(store, tmp_path, {"dir": str(unwritable_dir)}) as (serve, client, listener, output, endpoint):
        alarm = wait_for(lambda: status(client).log_alarm, 10, 0.1, "the log alarm in the status")
        assert str(unwritable_dir) in alarm and "goals run unlogged" in alarm

        goal = client.invoke("pick", ROBOT)
        wait_for(lambda: status(client).state == "running", 20, 0.05, "the goal to run")
        count = listener.commands
        wait_for(lambda: listener.commands >= count + 10, 20, 0.05, "commands to go on")
        assert main(["status", "--connect", endpoint]) == 0
        assert f"LOG ALARM: {alarm}" in capsys.readouterr().out
        client.cancel(goal)
        assert client.wait(goal, 30).state == "canceled"
        wait_for(listener.alarms, 10, 0.05, "the alarm on the log topic")
        assert listener.alarms() == [alarm]
        assert terminate(serve) == 0
    assert "Traceback" not in output.read_text()
    assert not unwritable_dir.exists() or not any(unwritable_dir.iterdir())


def test_with_log_required_an_unwritable_log_refuses_the_invoke(store, tmp_path, unwritable_dir):
    with service(store, tmp_path, {"dir": str(unwritable_dir), "required": True}) as (serve, client, listener,
                                                                                        output, _):
        with pytest.raises(ServiceError) as refused:
            client.invoke("pick", ROBOT)
        assert refused.value.code == "LOG_UNAVAILABLE" and str(unwritable_dir) in str(refused.value)
        current = status(client)
        assert current.state == "idle" and "invokes are refused" in current.log_alarm
        wait_for(listener.alarms, 10, 0.05, "the alarm on the log topic")
        assert listener.alarms() == [current.log_alarm]
        assert terminate(serve) == 0
    assert "Traceback" not in output.read_text()


def test_a_full_disk_mid_goal_raises_one_alarm_control_goes_on_and_sigterm_ends_the_service(
        store, tmp_path, full_disk):
    logs = full_disk / "logs"
    with service(store, tmp_path, {"dir": str(logs)}, driver=("--rate", "100")) as (serve, client, listener, output, _):
        assert status(client).log_alarm == ""
        goal = client.invoke("pick", ROBOT)
        alarm = wait_for(lambda: status(client).log_alarm, 30, 0.05, "the disk to fill up")
        assert "No space left on device" in alarm
        # A realtime driver does not wait for answers: a service slowed down by its log would
        # answer only some of its states (once 727 growing tracebacks cut 100/s to 4.5/s).
        states, commands = listener.states, listener.commands
        wait_for(lambda: listener.states >= states + 200, 30, 0.05, "200 more states")
        assert listener.commands - commands >= 0.8 * (listener.states - states)
        assert status(client).state == "running"
        client.cancel(goal)
        assert client.wait(goal, 30).state == "canceled"
        wait_for(listener.alarms, 10, 0.05, "the alarm on the log topic")
        assert listener.alarms() == [alarm] and status(client).log_alarm == alarm
        assert terminate(serve) == 0
    printed = output.read_text()
    assert "Traceback" not in printed and len(printed) < 4096
    (log,) = logs.glob("*.mcap")
    salvaged = list(logfile.read_messages(log))
    assert salvaged and salvaged[0].topic == keys.robot_key(ROBOT, keys.EXECUTOR_CONFIG)


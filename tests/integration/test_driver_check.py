"""The driver conformance kit (`cascade driver-check`) against real driver processes on loopback.

The drivers the project ships pass every check, realtime and lockstep; a driver with one
deliberate breach (tests/integration/broken_driver.py) fails exactly the check that covers it.
Each test's own session is the router; the drivers and the CLI connect to it.
"""

import contextlib
import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from robots.protocol import keys
from robots.protocol import messages as m
from robots.protocol.session import ZenohSettings, open_session
from tests.processes import ROOT, free_endpoint, spawn
from tools.driver_check import check_driver
from tools.driver_checks.result import PASS

ROBOT = "arm0"
WAIT_S = 30.0            # a loaded machine takes seconds to start PyBullet


@contextlib.contextmanager
def router():
    endpoint = free_endpoint()
    with open_session(ZenohSettings("router", listen=(endpoint,))) as session:
        yield endpoint, session


@contextlib.contextmanager
def breached(breach: str, endpoint: str, log: Path):
    with open(log, "wb") as out:
        proc = subprocess.Popen([sys.executable, "-m", "tests.integration.broken_driver", breach, endpoint, ROBOT],
                                cwd=ROOT, stdout=out, stderr=subprocess.STDOUT)
        try:
            yield proc
        finally:
            proc.terminate()
            try:
                proc.wait(5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def statuses(report) -> dict[str, str]:
    return {r.name: r.status for r in report.results}


def failed(report) -> set[str]:
    return {r.name for r in report.results if r.failed}


def test_the_cli_passes_a_mock_driver_started_inactive_and_leaves_it_inactive(tmp_path):
    with router() as (endpoint, session), \
            spawn("driver", "--kind", "mock", "--robot", ROBOT, "--inactive", "--connect", endpoint,
                  log=tmp_path / "driver.log"):
        run = subprocess.run([sys.executable, "-m", "tools.cli", "driver-check", "--robot", ROBOT, "--connect",
                              endpoint, "--duration", "1", "--wait", str(WAIT_S), "--json"],
                             cwd=ROOT, capture_output=True, timeout=120)
        assert run.returncode == 0, run.stdout.decode() + run.stderr.decode()
        report = json.loads(run.stdout)
        assert report["passed"] and (report["driver"], report["stepping"]) == ("mock", "realtime")
        assert {c["status"] for c in report["checks"]} == {PASS}, run.stdout.decode()
        by_name = {c["name"]: c for c in report["checks"]}
        assert by_name["lifecycle: wrong transition refused"]["measured"].startswith("in inactive")
        reply = list(session.get(keys.robot_key(ROBOT, keys.DRIVER_MODE), timeout=5.0))[0]
        assert m.decode(reply.ok.payload.to_bytes(), m.DriverStatus).mode == "inactive"


@pytest.mark.parametrize("stepping", ["realtime", "lockstep"])
def test_the_pybullet_sim_passes_every_check(stepping, tmp_path):
    with router() as (endpoint, session), \
            spawn("sim", "--robot", ROBOT, "--task", "ketchup", f"--{stepping}", "--connect", endpoint,
                  log=tmp_path / "sim.log"):
        report = check_driver(session, ROBOT, duration=1.0, wait_s=WAIT_S)
    assert (report.driver, report.stepping) == ("pybullet-panda", stepping)
    assert set(statuses(report).values()) == {PASS}, report.text()
    assert len(report.results) == 24, report.text()


def test_a_driver_that_ignores_the_ttl_fails_the_silence_check_and_no_other(tmp_path):
    with router() as (endpoint, session), breached("ignores-ttl", endpoint, tmp_path / "driver.log"):
        report = check_driver(session, ROBOT, duration=1.0, wait_s=WAIT_S)
    assert failed(report) == {"silence: stops after ttl"}, report.text()
    silence = next(r for r in report.results if r.name == "silence: stops after ttl")
    assert silence.measured.startswith("still moving"), silence
    assert statuses(report)["restore: mode"] == PASS      # stopped, released and left active


def test_a_driver_that_names_the_wrong_ee_frame_fails_the_state_plausibility_and_no_other(tmp_path):
    with router() as (endpoint, session), breached("wrong-frame", endpoint, tmp_path / "driver.log"):
        report = check_driver(session, ROBOT, duration=1.0, wait_s=WAIT_S)
    assert statuses(report)["description"] == PASS         # a frame the URDF has: only the states tell
    assert failed(report) == {"states: plausible"}, report.text()
    plausible = next(r for r in report.results if r.name == "states: plausible")
    assert "STATE_POSE" in plausible.measured, plausible


def test_no_driver_fails_the_description_and_liveliness_at_once():
    with router() as (_, session):
        started = time.monotonic()
        report = check_driver(session, ROBOT, duration=1.0, wait_s=0.5)
    assert not report.passed and failed(report) == {"description", "liveliness"}, report.text()
    assert time.monotonic() - started < 10


# --- the Franka driver (franky-sim), written beside this kit: runs once robots/franka/driver.py exists ---
FRANKA = ROOT / "robots" / "franka" / "driver.py"
FRANKA_HOST = "127.0.0.36"     # franky-sim's ports are fixed per host; the Franka's own tests use .31-.33


@pytest.mark.skipif(not FRANKA.exists(), reason="robots/franka/driver.py does not exist yet")
def test_the_franka_driver_on_franky_sim_passes_every_check(tmp_path):
    pytest.importorskip("franky")
    pytest.importorskip("franky_sim")
    sim_log = tmp_path / "franka-sim.log"
    with spawn("franka-sim", "--host", FRANKA_HOST, log=sim_log) as sim:
        deadline = time.monotonic() + 60
        while "ready" not in sim_log.read_text() and sim.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
        assert sim.poll() is None and "ready" in sim_log.read_text(), sim_log.read_text()
        with router() as (endpoint, session), \
                spawn("driver", "--kind", "franka", "--host", FRANKA_HOST, "--realtime-config", "ignore",
                      "--relative-dynamics-factor", "0.5", "--robot", ROBOT, "--connect", endpoint,
                      log=tmp_path / "franka.log"):
            report = check_driver(session, ROBOT, duration=1.0, wait_s=WAIT_S)
    assert (report.driver, report.stepping) == ("franka", "hardware"), report.text()
    assert set(statuses(report).values()) == {PASS}, report.text() + "\n" + (tmp_path / "franka.log").read_text()


def test_a_zenoh_config_whose_router_never_answers_is_unavailable_within_the_wait(tmp_path):
    # The wait bounded only --connect: with a --zenoh-config (a profile whose login is refused) it hung.
    config = tmp_path / "client.json5"
    config.write_text(json.dumps({"mode": "client", "connect": {"endpoints": [free_endpoint()]},
                                  "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}}}))
    proc = subprocess.run([sys.executable, "-m", "tools", "driver-check", "--robot", "panda0", "--zenoh-config",
                           str(config), "--wait", "2"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 9 and "error [Unavailable]" in proc.stderr, proc.stderr

"""`cascade franka-sim` and `cascade driver --kind franka` as processes over Zenoh: states, a lost
arm, the benchmark."""

import contextlib
import os
import signal
import subprocess
import sys
import time

import pytest

pytest.importorskip("franky")
pytest.importorskip("franky_sim")

from robots.protocol import keys  # noqa: E402
from robots.protocol import messages as m  # noqa: E402
from robots.protocol.session import ZenohSettings, open_session  # noqa: E402
from service.plausibility import arm_model, check  # noqa: E402
from tests import wire  # noqa: E402
from tests.integration.franky_doubles import PERIOD, STILL  # noqa: E402
from tests.processes import ROOT, free_endpoint, spawn, wait_for  # noqa: E402

# libfranka's ports are fixed per host: test_franka_driver.py embeds its simulator on .31.
SERVE_HOST, FAULT_HOST, BENCH_HOST = "127.0.0.32", "127.0.0.33", "127.0.0.34"


@contextlib.contextmanager
def franka_sim(host: str, log):
    """`cascade franka-sim --host HOST`, waited for until it prints its ready line."""
    with spawn("franka-sim", "--host", host, log=log) as proc:
        wait_for(lambda: "ready" in log.read_text() or proc.poll() is not None, 60, what="franka-sim's ready line")
        assert proc.poll() is None, log.read_text()
        assert host in log.read_text()
        yield proc


@contextlib.contextmanager
def franka_driver(host: str, tmp_path):
    """A router session of this test's, a Peer on it, and `cascade driver --kind franka` connected to it."""
    endpoint = free_endpoint()
    with open_session(ZenohSettings("router", listen=(endpoint,))) as session:
        peer = wire.Peer(session)
        log = tmp_path / f"driver-{host}.log"
        with spawn("driver", "--kind", "franka", "--host", host, "--realtime-config", "ignore",
                   "--relative-dynamics-factor", "0.5", "--robot", wire.ROBOT, "--connect", endpoint, log=log) as proc:
            wait_for(lambda: peer.states() or proc.poll() is not None, 60, what="a state from the franka driver")
            assert proc.poll() is None, log.read_text()
            yield endpoint, proc, peer


def query_info(peer) -> m.DriverInfo:
    replies = list(peer.session.get(keys.robot_key(wire.ROBOT, keys.DRIVER_INFO), timeout=5.0))
    return m.decode(replies[0].ok.payload.to_bytes(), m.DriverInfo)


def cascade_mode(endpoint: str, transition: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tools.cli", "mode", "--robot", wire.ROBOT, transition,
                           "--connect", endpoint], cwd=ROOT, capture_output=True, text=True, timeout=60)


def test_the_franka_driver_process_serves_plausible_states_at_its_rate(tmp_path):
    with franka_sim(SERVE_HOST, tmp_path / "sim.log"), franka_driver(SERVE_HOST, tmp_path) as (_, _, peer):
        n0, t0 = len(peer.states()), time.monotonic()
        time.sleep(1.0)
        states = peer.states()[n0:]
        elapsed = time.monotonic() - t0
        assert 5 <= len(states) <= 50 * elapsed + 3, (len(states), elapsed)   # never ahead of its 50 Hz
        info = query_info(peer)
        model, why = arm_model(info)
        assert model is not None, why
        assert (info.driver, info.stepping, info.ee_frame) == ("franka", "hardware", "fr3_ee")
        assert all(s.mode == "active" and check(s, model, info, None) == "" for s in states)   # FK agrees
        seq = 0
        q0 = peer.last_state().joints.position[0]
        for _ in range(15):
            seq += 1
            peer.command([0.4, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], seq, ttl_s=0.3)
            time.sleep(PERIOD)
        moved = wait_for(lambda: (s := peer.last_state()).joints.position[0] - q0 > 0.05 and s, 5, what="motion")
        assert check(moved, model, info, None) == ""
        time.sleep(0.8)                                             # the ttl is over: zero, ramped
        a = peer.last_state().joints.position[0]
        time.sleep(0.2)
        assert abs(peer.last_state().joints.position[0] - a) < STILL


def test_losing_the_arm_faults_the_driver_and_cascade_mode_recovers_it(tmp_path):
    with franka_sim(FAULT_HOST, tmp_path / "sim.log") as sim_proc, \
            franka_driver(FAULT_HOST, tmp_path) as (endpoint, _, peer):
        last = peer.last_state()
        os.kill(sim_proc.pid, signal.SIGKILL)                      # the arm is gone, mid-stream
        sim_proc.wait()
        fault = wait_for(lambda: peer.faults("HARDWARE_FAULT"), 10, what="a HARDWARE_FAULT")[0]
        assert "lost" in fault.message and FAULT_HOST in fault.message
        assert fault.state is not None and fault.state.seq >= last.seq   # the last state read before it
        status = peer.status()
        assert status.mode == "inactive" and status.fault == fault.message
        refused = cascade_mode(endpoint, "activate")
        assert refused.returncode == 1 and "refused" in refused.stdout and "recover" in refused.stdout

        with franka_sim(FAULT_HOST, tmp_path / "sim2.log"):        # the arm is back
            recovered = cascade_mode(endpoint, "recover")
            assert recovered.returncode == 0, recovered.stdout + recovered.stderr
            assert "mode inactive, ok" in recovered.stdout and "fault" not in recovered.stdout
            activated = cascade_mode(endpoint, "activate")
            assert activated.returncode == 0 and "mode active, ok" in activated.stdout
            n = len(peer.states())
            fresh = wait_for(lambda: len(peer.states()) > n + 5 and peer.states()[-1], 5, what="states again")
            assert fresh.mode == "active" and peer.status().fault == ""


def test_the_benchmark_times_the_drivers_calls_at_its_rate(tmp_path):
    from tools.bench_franka import DRIVER_CALL_PERIODS, driver_calls

    calls = driver_calls(tmp_path, BENCH_HOST)
    assert calls["driver calls measured"] == DRIVER_CALL_PERIODS
    for key in ("driver write us p50 / p99", "driver read us p50 / p99"):
        p50, p99 = (int(v) for v in calls[key].split(" / "))
        assert 0 < p50 <= p99, (key, calls[key])
    assert calls["hand width read ms p50 (its thread)"] > 0 and calls["driver connect s"] > 0

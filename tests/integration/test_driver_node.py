"""Drivers as processes: `cascade driver --kind mock` and `cascade sim` over real Zenoh on loopback.

Each test's own session listens on a free port and the driver process connects to it.
"""

import contextlib
import os
import signal
import threading
import time

import numpy as np
import pytest
import zenoh

from robots.protocol import keys
from robots.protocol import messages as m
from robots.protocol.session import ZenohSettings, open_session, put
from tests import wire
from tests.processes import free_endpoint, spawn, wait_for

ROBOT = wire.ROBOT
JOINTS = 7


class Peer(wire.Peer):
    """The shared side of the wire (tests/wire.py), with seqs counted for the caller."""

    def __init__(self, session):
        super().__init__(session)
        self.seq = 0

    def fresh_state(self) -> m.RobotState:
        n = len(self.messages(keys.STATE))
        return wait_for(lambda: len(self.messages(keys.STATE)) > n and self.messages(keys.STATE)[-1],
                        5, what="a new state message")

    def command(self, velocity, ttl_s=0.3, state_seq=-1, gripper=None) -> None:
        self.seq += 1
        put(self.session, keys.robot_key(ROBOT, keys.CMD_JOINT_VELOCITY),
            m.JointVelocityCommand(timestamp=m.now(), seq=self.seq, velocity=[float(v) for v in velocity], ttl_s=ttl_s,
                                   state_seq=state_seq, gripper=gripper))

    def gripper(self, command: float) -> None:
        self.seq += 1
        super().gripper(command, self.seq)

    def query(self, topic, cls, payload=None):
        replies = list(self.session.get(keys.robot_key(ROBOT, topic), payload=payload, timeout=5.0))
        assert len(replies) == 1, f"{topic}: {len(replies)} replies"
        assert replies[0].ok is not None, replies[0].err.payload.to_bytes()
        return m.decode(replies[0].ok.payload.to_bytes(), cls)

    def mode(self, transition: str = "") -> m.DriverStatus:
        return self.query(keys.DRIVER_MODE, m.DriverStatus, m.encode(m.ModeRequest(transition=transition)))


@contextlib.contextmanager
def driver_process(*args, tmp_path=None):
    """A driver process connected to this test's listening session; yields (process, Peer)."""
    endpoint = free_endpoint()
    with open_session(ZenohSettings("router", listen=(endpoint,))) as session:
        peer = Peer(session)
        log = tmp_path / f"driver-{time.monotonic_ns()}.log" if tmp_path else None
        with spawn(*args, "--robot", ROBOT, "--connect", endpoint, log=log) as proc:
            peer.last_state()
            yield proc, peer
            if proc.poll() is None:        # still running: SIGINT must end it cleanly
                proc.send_signal(signal.SIGINT)
                assert proc.wait(10) == 0, log.read_text() if log else "driver exited non-zero"


def mock(*flags, tmp_path=None):
    return driver_process("driver", "--kind", "mock", *flags, tmp_path=tmp_path)


def test_state_is_published_at_the_rate_and_info_describes_the_driver(tmp_path):
    with mock("--rate", "100", tmp_path=tmp_path) as (_, peer):
        n0, t0 = len(peer.messages(keys.STATE)), time.monotonic()
        time.sleep(1.0)
        states = peer.messages(keys.STATE)
        # Paced by deadlines, a realtime driver never runs ahead of its rate (it does not burst
        # to catch up either); how close it keeps to it on a loaded machine is for the benches.
        published, elapsed = len(states) - n0, time.monotonic() - t0
        assert 10 <= published <= 100 * elapsed + 3, (published, elapsed)
        recent = states[n0:]
        assert [s.seq for s in recent] == list(range(recent[0].seq, recent[0].seq + len(recent)))
        assert all(s.mode == "active" and len(s.joints.position) == JOINTS for s in recent)
        dt = np.diff([s.t for s in recent])
        np.testing.assert_allclose(dt, 0.01, atol=1e-9)      # robot time moves one period per state
        info = peer.query(keys.DRIVER_INFO, m.DriverInfo)
        assert (info.robot, info.driver, info.stepping, info.rate_hz) == (ROBOT, "mock", "realtime", 100.0)
        assert info.joint_names[0] == "panda_joint1" and len(info.v_max) == JOINTS and len(info.urdf_sha256) == 64
        assert peer.messages(keys.DRIVER_STATUS)


def test_sim_command_moves_the_arm_and_silence_after_its_ttl_stops_it(tmp_path):
    with driver_process("sim", "--task", "ketchup", tmp_path=tmp_path) as (_, peer):
        q0 = np.array(peer.last_state().joints.position)
        peer.command([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.8], ttl_s=0.3)
        moving = wait_for(lambda: (s := peer.last_state()).joints.velocity[6] > 0.5 and s, 3, what="motion")
        assert moving.joints.position[6] > q0[6]
        time.sleep(0.6)                                        # ttl over: the arm must be still
        still = peer.fresh_state()
        assert np.abs(still.joints.velocity).max() < 0.05
        moved = still.joints.position[6] - q0[6]
        assert 0.1 < moved < 0.8 * 0.3 + 0.1                   # about ttl x velocity, never more
        status = wait_for(lambda: [s for s in peer.messages(keys.DRIVER_STATUS) if s.expired >= 1], 3,
                          what="a status counting the expired command")[-1]
        assert status.commands >= 1 and status.ok
        report = peer.query(keys.SIM_TASK, m.TaskReport)       # ground truth, for scoring only
        assert report.task == "ketchup" and report.success is False and "fixture frame" in report.detail


def test_the_gripper_latches_from_cmd_gripper_or_with_a_velocity_command(tmp_path):
    with mock("--rate", "100", tmp_path=tmp_path) as (_, peer):
        open_width = peer.last_state().gripper_width
        peer.gripper(1.0)                                      # alone, no velocity command
        wait_for(lambda: peer.last_state().gripper_width < open_width - 0.02, 3, what="the fingers closing")
        peer.command([0.0] * 7, ttl_s=0.3, gripper=-1.0)       # latched with a velocity command
        wait_for(lambda: peer.last_state().gripper_width > open_width - 0.005, 3, what="the fingers opening")
        peer.command([0.0] * 7, ttl_s=0.3, gripper=1.0)
        closed = wait_for(lambda: (w := peer.last_state().gripper_width) < open_width - 0.02 and w, 3,
                          what="the fingers closing again")
        for _ in range(5):                                     # no gripper: a closed hand stays closed
            peer.command([0.0] * 7, ttl_s=0.3)                 # (mid-carry, opening drops the object)
            time.sleep(0.06)
        assert peer.fresh_state().gripper_width <= closed + 0.002


def test_malformed_commands_fault_and_leave_the_previous_command_in_charge(tmp_path):
    with mock(tmp_path=tmp_path) as (_, peer):
        peer.command([0.2] + [0.0] * 6, ttl_s=1.0)
        wait_for(lambda: peer.last_state().joints.velocity[0] > 0.1, 3, what="motion")
        key = keys.robot_key(ROBOT, keys.CMD_JOINT_VELOCITY)
        stamp = b'"timestamp": {"sec": 1, "nsec": 0}, "seq": 9, "ttl_s": 1.0'
        bad = [b'{' + stamp + b', "velocity": [null, 0, 0, 0, 0, 0, 0]}',     # a NaN on the wire
               b'{' + stamp + b', "velocity": [9, 9, 9]}',                     # wrong joint count
               b'not json at all',
               b'{' + stamp + b', "velocity": [0, 0, 0, 0, 0, 0, 0], "sender": "a/b*"}']   # no token can name it
        for payload in bad:
            peer.session.put(key, payload)
        faults = wait_for(lambda: len(peer.messages(keys.DRIVER_FAULT)) >= 3 and peer.messages(keys.DRIVER_FAULT),
                          3, what="three faults (more are held back and counted)")
        assert peer.status().refused == {"INVALID_COMMAND": 4}
        assert {f.code for f in faults} == {"INVALID_COMMAND"} and all(f.robot == ROBOT for f in faults)
        state = peer.fresh_state()
        assert state.joints.velocity[0] == pytest.approx(0.2) and not any(state.joints.velocity[1:])


def test_mode_transitions_through_the_queryable_and_an_inactive_driver_ignores_commands(tmp_path):
    with mock("--inactive", tmp_path=tmp_path) as (_, peer):
        assert peer.mode().mode == "inactive"
        q0 = peer.last_state().joints.position
        peer.command([0.5] * JOINTS, ttl_s=1.0)
        time.sleep(0.3)
        state = peer.fresh_state()
        assert state.mode == "inactive" and state.joints.position == q0 and not any(state.joints.velocity)

        refused = peer.mode("configure")
        assert not refused.ok and refused.mode == "inactive"
        assert "configure needs mode 'unconfigured'" in refused.message
        assert peer.mode("deactivate").ok is False and peer.mode().mode == "inactive"

        activated = peer.mode("activate")
        assert activated.ok and activated.mode == "active"
        assert peer.fresh_state().joints.position == q0        # the command sent while inactive is gone
        peer.command([0.5] + [0.0] * 6, ttl_s=1.0)
        wait_for(lambda: peer.last_state().joints.velocity[0] > 0.4, 3, what="motion once active")

        deactivated = peer.mode("deactivate")
        assert deactivated.ok and deactivated.mode == "inactive"
        assert not any(peer.fresh_state().joints.velocity)     # deactivate stops the arm
        modes = [s.mode for s in peer.messages(keys.DRIVER_STATUS)]
        assert "active" in modes and modes[-1] == "inactive"   # status published on transitions

        replies = list(peer.session.get(keys.robot_key(ROBOT, keys.DRIVER_MODE), payload=b'{"transition": "fly"}',
                                        timeout=5.0))
        assert replies[0].err is not None
        assert m.decode(replies[0].err.payload.to_bytes(), m.ErrorReply).code == "INVALID_ARGUMENT"


def test_a_flood_of_mode_queries_gets_answers_or_busy_and_the_arm_still_obeys(tmp_path):
    from robots.node_requests import MAX_REQUESTS

    with mock("--rate", "100", tmp_path=tmp_path) as (_, peer):
        key, ask = keys.robot_key(ROBOT, keys.DRIVER_MODE), m.encode(m.ModeRequest())
        pending = [peer.session.get(key, payload=ask, timeout=30.0) for _ in range(5000)]   # sent, not awaited
        codes = []
        for replies in pending:
            (reply,) = list(replies)
            if reply.ok is not None:
                codes.append(m.decode(reply.ok.payload.to_bytes(), m.DriverStatus).mode)
            else:
                refused = m.decode(reply.err.payload.to_bytes(), m.ErrorReply)
                assert refused.code == "INVALID_STATE" and f"busy: {MAX_REQUESTS} requests" in refused.message
                codes.append(refused.code)
        assert len(codes) == 5000 and set(codes) <= {"active", "INVALID_STATE"}
        peer.command([0.5] + [0.0] * 6, ttl_s=1.0)
        wait_for(lambda: peer.last_state().joints.velocity[0] > 0.4, 3, what="the command obeyed after the flood")


def test_a_deactivate_amid_a_flood_of_mode_reads_is_answered_not_refused_as_busy(tmp_path):
    # Anyone may read the mode: 9 of 20 operator transitions were refused as busy during a flood.
    with mock("--rate", "100", tmp_path=tmp_path) as (_, peer):
        key, ask = keys.robot_key(ROBOT, keys.DRIVER_MODE), m.encode(m.ModeRequest())
        flood = [peer.session.get(key, payload=ask, timeout=30.0) for _ in range(3000)]     # sent, not awaited
        needless = m.encode(m.ModeRequest(transition="activate"))          # to an active driver: 6 in 10 refused it
        flood += [peer.session.get(key, payload=needless, timeout=30.0) for _ in range(300)]
        (reply,) = list(peer.session.get(key, payload=m.encode(m.ModeRequest(transition="deactivate")), timeout=30.0))
        assert reply.ok is not None, m.decode(reply.err.payload.to_bytes(), m.ErrorReply)
        assert m.decode(reply.ok.payload.to_bytes(), m.DriverStatus).mode == "inactive"
        for replies in flood:
            list(replies)


def test_lockstep_without_commands_still_moves_time_with_zero_velocity(tmp_path):
    with mock("--lockstep", "--rate", "50", "--lockstep-timeout", "0.05", tmp_path=tmp_path) as (_, peer):
        first = peer.last_state()
        time.sleep(0.5)
        later = peer.fresh_state()
        assert later.t > first.t and later.joints.position == first.joints.position
        ts = [s.t for s in peer.messages(keys.STATE) if s.seq >= first.seq]
        np.testing.assert_allclose(np.diff(ts), 0.02, atol=1e-9)   # one period per state


def lockstep_run(tmp_path, steps: int = 80) -> list:
    """A noisy, perturbed lockstep sim answered with a fixed command sequence; the active states."""
    with driver_process("sim", "--task", "ketchup", "--lockstep", "--inactive", "--noise", "0.01", "--perturb",
                        "--seed", "3", "--lockstep-timeout", "2.0", tmp_path=tmp_path) as (_, peer):
        answered, done = [], threading.Event()

        def reply(state: m.RobotState) -> None:
            if state.mode != "active" or done.is_set():
                return
            k = len(answered)
            answered.append(state)
            if k == steps:
                done.set()
                return
            phase = 2 * np.pi * k / steps
            # The gripper closes with the answer to state 40, latched with it.
            peer.command([0.4 * np.sin(phase), 0.3 * np.cos(phase), 0.0, -0.2, 0.0, 0.3, 0.0],
                         ttl_s=0.5, state_seq=state.seq, gripper=1.0 if k == 40 else None)

        peer.on_state = reply
        assert peer.mode("activate").ok
        assert done.wait(30), f"lockstep run stalled after {len(answered)} states"
    return answered


def test_lockstep_with_the_same_seed_and_commands_is_exactly_reproducible(tmp_path):
    runs = [lockstep_run(tmp_path) for _ in range(2)]
    content = [[(s.t, s.joints, s.ee_pose.pose, s.gripper_width) for s in run] for run in runs]
    assert content[0] == content[1]
    ts = [s.t for s in runs[0]]
    np.testing.assert_allclose(np.diff(ts), 0.05, atol=1e-9)     # exactly one period per command
    assert runs[0][-1].gripper_width < runs[0][0].gripper_width    # the latched close took effect


def test_kill_9_withdraws_the_liveliness_token(tmp_path):
    events, lock = [], threading.Lock()

    def on_token(sample):
        with lock:
            events.append(sample.kind)

    with mock(tmp_path=tmp_path) as (proc, peer):
        # history: a token declared before this subscriber is reported too
        sub = peer.session.liveliness().declare_subscriber(keys.robot_key(ROBOT, keys.DRIVER_ALIVE), on_token,
                                                           history=True)
        wait_for(lambda: zenoh.SampleKind.PUT in events, 10, what="the driver's token")
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(5)
        wait_for(lambda: zenoh.SampleKind.DELETE in events, 5, what="the token to disappear")
        sub.undeclare()


def test_a_fault_found_while_deactivating_is_published_and_the_reply_says_so():
    # A reflex while stopping (a Franka's deactivate waits for rest) used to leave the fault in
    # the status alone: the reply said ok and nothing came on driver/fault.
    from robots.driver import HardwareFault
    from robots.mock.driver import MockDriver
    from robots.node import DriverNode

    class ReflexWhileStopping(MockDriver):
        def _on_deactivate(self) -> None:
            self._faulted(HardwareFault("cartesian_reflex while stopping"))

    endpoint = free_endpoint()
    with open_session(ZenohSettings("router", listen=(endpoint,))) as session, \
            open_session(ZenohSettings("client", connect=(endpoint,))) as node_session:
        peer = Peer(session)
        node = DriverNode(ReflexWhileStopping(), ROBOT, node_session)
        with node:
            assert node.change_mode("configure").ok and node.change_mode("activate").ok
            loop = threading.Thread(target=node.run, daemon=True)
            loop.start()
            try:
                status = peer.mode("deactivate")
                assert status.mode == "inactive" and "deactivate ended in a hardware fault: cartesian_reflex" \
                    in status.message and status.fault == "cartesian_reflex while stopping"
                fault = wait_for(lambda: peer.faults("HARDWARE_FAULT"), 5, what="the HARDWARE_FAULT")[0]
                assert fault.message == "cartesian_reflex while stopping" and fault.state is not None
                refused = peer.mode("activate")
                assert not refused.ok and "recover" in refused.message
            finally:
                node.stop()
                loop.join(5)

"""The Franka driver in-process against an embedded franky-sim: description, lifecycle, motion, gripper, faults."""

import contextlib
import dataclasses
import os
import threading
import time

import numpy as np
import pytest

franky = pytest.importorskip("franky")
pytest.importorskip("franky_sim")

from robots.driver import CLOSE, OPEN, DriverError  # noqa: E402
from robots.franka.config import FrankaConfig  # noqa: E402
from robots.franka.connect import FrankaUnavailable, connect_franky  # noqa: E402
from robots.franka.driver import FrankaDriver  # noqa: E402
from robots.franka.fr3 import FR3  # noqa: E402
from robots.kinematics import ArmModel  # noqa: E402
from robots.protocol.description import driver_info  # noqa: E402
from service.plausibility import arm_model  # noqa: E402
from tests.integration.franky_doubles import PERIOD, STILL, Passthrough, ReflexingRobot  # noqa: E402
from tests.processes import wait_for  # noqa: E402

# libfranka's ports are fixed per host: test_franka_processes.py runs its simulators on .32-.34.
EMBEDDED_HOST = "127.0.0.31"


@pytest.fixture(scope="module")
def sim():
    """franky-sim's MuJoCo FR3 in this process, serving libfranka's protocol on EMBEDDED_HOST."""
    from franky_sim import SimulationServer
    from franky_sim.mujoco_simulator import MujocoSimulator

    with MujocoSimulator(enable_visualization=False) as simulator:
        robot = simulator.add_robot()
        with SimulationServer(simulator, hostname_candidates=[EMBEDDED_HOST]) as server:
            server.run_async()
            yield robot.hostname


def config(**overrides) -> FrankaConfig:
    settings = dict(host=EMBEDDED_HOST, realtime_config="ignore", relative_dynamics_factor=0.5, gripper_speed=0.1)
    return FrankaConfig(**{**settings, **overrides})


@contextlib.contextmanager
def franka(sim, activate=True, **kwargs):
    driver = FrankaDriver(config(), **kwargs)
    try:
        if activate:
            assert driver.configure().ok and driver.activate().ok
        yield driver
    finally:
        if driver.mode == "active":
            driver.deactivate()
        driver.close()


def run(driver, qdot, seconds: float, gripper: float = OPEN):
    """Write `qdot` every period for `seconds`, as the node would; (the last Written, the last Reading)."""
    written = None
    for _ in range(max(1, round(seconds / PERIOD))):
        written = driver.write(qdot, gripper)
        time.sleep(PERIOD)
    return written, driver.read()


def settle(driver, seconds: float = 0.3):
    """Zero velocity for `seconds`; the reading after it."""
    return run(driver, np.zeros(7), seconds)[1]


def fk_error(model: ArmModel, reading) -> tuple[float, float]:
    """(m, rad) between the URDF's FK of the measured joints and the arm's own O_T_EE."""
    position, quaternion = model.fk(reading.q)
    dot = min(1.0, abs(float(np.dot(quaternion, reading.ee_orientation_xyzw))))
    return float(np.linalg.norm(position - reading.ee_position)), 2 * np.arccos(dot)


def test_the_description_comes_from_the_arm_and_the_service_accepts_it(sim):
    with franka(sim, activate=False) as driver:
        d = driver.description
        assert driver.configure().ok
        planned = [np.array(limit.get()) for limit in (driver._robot.joint_velocity_limit,
                                                       driver._robot.joint_acceleration_limit,
                                                       driver._robot.joint_jerk_limit)]
    robot, _ = connect_franky(config(gripper=False))                 # franky's own, after the driver let go
    v, a, j = (np.array(limit.max) for limit in (robot.joint_velocity_limit, robot.joint_acceleration_limit,
                                                robot.joint_jerk_limit))
    del robot
    assert (d.driver, d.stepping, d.rate_hz, d.ee_frame) == ("franka", "hardware", 50.0, "fr3_ee")
    assert d.joint_names == tuple(f"joint{i}" for i in range(1, 8))
    # franky's limits, held to the FR3's (franky reports the Panda's 15-20 rad/s^2), x the dynamics factor
    np.testing.assert_allclose(d.v_max, 0.5 * np.minimum(v, FR3.v_max))
    np.testing.assert_allclose(d.a_max, 0.5 * np.minimum(a, FR3.a_max))
    np.testing.assert_allclose(d.j_max, 0.5 * np.minimum(j, FR3.j_max))
    assert np.max(a) > 10.0 and np.max(d.a_max) <= 0.5 * 10.0      # franky-sim reports what franky does
    for set_to, described in zip(planned, (d.v_max, d.a_max, d.j_max)):    # franky plans within the same
        np.testing.assert_allclose(0.5 * set_to, described)
    assert d.q_rest == FrankaConfig(host="x").q_rest
    assert '<link name="fr3_ee"/>' in d.urdf and 'parent link="link8"' in d.urdf
    ArmModel.of(d)                                                  # the URDF text parses, the frame exists
    model, why = arm_model(driver_info(d, "fr0"))                   # what the service does with driver/info
    assert model is not None, why
    np.testing.assert_allclose(model.q_min, d.q_min)               # the URDF's, within the FR3's
    assert np.all(np.asarray(d.q_min) >= FR3.q_min) and np.all(np.asarray(d.q_max) <= FR3.q_max)


def scheduling(tid: int = 0):
    return os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority


def test_connecting_to_franky_sim_leaves_every_thread_at_the_callers_priority(sim):
    """libfranka's Robot constructor raises its caller to SCHED_FIFO 99 whatever the realtime
    config; everything that caller started afterwards (a training pool, a whole test session)
    then ran at it and could starve a 2-core machine."""
    before = scheduling()
    assert before != (os.SCHED_FIFO, 99), "already raised: an earlier franky connection leaked it"
    try:
        raw = franky.Robot(sim, realtime_config=franky.RealtimeConfig.Ignore)
        raised = scheduling()
        del raw
    finally:
        os.sched_setscheduler(0, before[0], os.sched_param(before[1]))
    if raised == before:
        pytest.skip("this machine refuses SCHED_FIFO, so libfranka cannot raise anything here")
    assert raised == (os.SCHED_FIFO, 99)                            # the leak this guards against
    with franka(sim) as driver:
        run(driver, [0.2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], 0.2)     # franky's control thread, the hand's
        assert scheduling() == before
        assert {scheduling(int(t)) for t in os.listdir("/proc/self/task")} == {before}


def test_the_urdf_forward_kinematics_reproduce_o_t_ee_at_several_postures(sim):
    with franka(sim) as driver:
        model = ArmModel.of(driver.description)
        errors = [fk_error(model, settle(driver, 0.1))]
        for qdot in ([0.4, 0.3, -0.3, -0.3, 0.4, 0.3, 0.6], [-0.6, -0.4, 0.5, 0.4, -0.5, -0.4, -0.8],
                     [0.3, 0.2, 0.3, 0.3, 0.6, -0.3, 0.4]):
            _, moving = run(driver, qdot, 0.4)
            errors += [fk_error(model, moving), fk_error(model, settle(driver, 0.15))]
        assert max(e for e, _ in errors) < 1e-3, errors             # < 1 mm, moving or still
        assert max(r for _, r in errors) < 1e-3, errors             # < 1 mrad


def test_the_lifecycle_refuses_what_its_mode_does_not_allow(sim):
    with franka(sim, activate=False) as driver:
        with pytest.raises(DriverError, match="before configure"):
            driver.read()
        assert not driver.activate().ok and driver.mode == "unconfigured"
        assert driver.configure().ok and driver.mode == "inactive"
        q0 = driver.read().q
        refused = driver.write([0.5] * 7, OPEN)
        assert not refused.ok and "inactive" in refused.message and not refused.qdot_sent.any()
        time.sleep(0.2)
        assert np.abs(driver.read().q - q0).max() < STILL          # nothing moved it
        assert driver.activate().ok and driver.mode == "active"
        assert not driver.configure().ok
        run(driver, [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.8], 0.3)
        t = time.monotonic()
        assert driver.deactivate().ok and driver.mode == "inactive"
        assert time.monotonic() - t < driver.config.stop_timeout_s
        at_stop = driver.read().q                                   # deactivate waited for rest itself
        time.sleep(0.3)
        assert np.abs(driver.read().q - at_stop).max() < STILL
        assert driver.recover().ok and driver.activate().ok         # recover without a fault is harmless


def test_a_write_moves_the_arm_and_returns_what_was_sent(sim):
    with franka(sim) as driver:
        before = settle(driver, 0.1)
        written, moving = run(driver, [0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], 0.5)
        assert written.ok and written.qdot_sent.tolist() == [0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        assert moving.qd[0] == pytest.approx(0.3, abs=0.05)
        robot_s = moving.t - before.t                               # robot time: the sim may run slow
        assert 0.3 * robot_s - 0.05 < moving.q[0] - before.q[0] < 0.3 * robot_s + 0.01
        # asynchronous: no `move` waits out the motion's hold (how long one takes: `cascade bench franka`)
        # (one descheduling on a loaded host may hold one call: at most one, and the typical far less)
        hold, moves = driver.config.command_hold_s, sorted(driver.move_s)
        assert len(moves) > 10 and moves[len(moves) // 2] < hold / 4 and moves[-2] < hold, moves
        fast, _ = run(driver, [-5.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], 0.5)   # beyond v_max: scaled into it
        assert fast.ok and "v_max" in fast.limited
        assert fast.qdot_sent[0] == pytest.approx(-driver.description.v_max[0])


def test_zero_and_silence_both_stop_the_arm(sim):
    with franka(sim) as driver:
        run(driver, [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.6], 0.3)
        still = settle(driver, 0.3)                                 # zero, ramped within the limits
        time.sleep(0.2)
        assert np.abs(driver.read().q - still.q).max() < STILL
        run(driver, [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -0.6], 0.3)
        time.sleep(driver.config.command_hold_s + 0.4)             # no write at all: the hold runs out
        quiet = driver.read()                                       # and franky ramps it to zero
        time.sleep(0.2)
        assert np.abs(driver.read().q - quiet.q).max() < STILL
        assert driver.mode == "active" and not driver.fault        # the motion ended; no fault


def test_the_gripper_closes_and_opens_with_the_width_read_back(sim):
    with franka(sim) as driver:
        opened = settle(driver, 0.1).gripper_width
        deadline = time.monotonic() + 10.0   # the hand takes ~1 s; a loaded machine more
        while (r := run(driver, np.zeros(7), 0.1, CLOSE)[1]).gripper_width > 0.005 and time.monotonic() < deadline:
            pass
        assert r.gripper_width < 0.005, (opened, r.gripper_width)
        written = driver.write(np.zeros(7), OPEN)
        assert written.gripper_sent == OPEN
        deadline = time.monotonic() + 10.0   # the hand takes ~1 s; a loaded machine more
        while (r := run(driver, np.zeros(7), 0.1, OPEN)[1]).gripper_width < 0.07 and time.monotonic() < deadline:
            pass
        assert r.gripper_width > 0.07
        reads = driver.hand_read_s()
        time.sleep(0.2)                                             # no driver call meanwhile
        assert reads and driver.hand_read_s() != reads              # read on its own thread, every period


@pytest.mark.parametrize("fail", ["move", "poll"])
def test_a_reflex_faults_the_driver_until_recover(sim, fail):
    doubles = []

    def connect(cfg):
        robot, _ = connect_franky(FrankaConfig(**{**cfg.__dict__, "gripper": False}))
        doubles.append(ReflexingRobot(robot, fail))
        return doubles[-1], None

    with franka(sim, connect=connect) as driver:
        run(driver, [0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], 0.2)
        doubles[-1].armed = True
        if fail == "move":
            written = driver.write([0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], OPEN)
            assert not written.ok and "hardware fault" in written.message and not written.qdot_sent.any()
        else:
            with pytest.raises(DriverError, match="reflex"):
                driver.read()
        assert driver.mode == "inactive" and "cartesian_reflex" in driver.fault
        assert driver.read().q.shape == (7,)                        # still connected: states go on
        refused = driver.activate()
        assert not refused.ok and "recover" in refused.message
        assert driver.recover().ok and doubles[-1].recoveries == 1 and not driver.fault
        assert driver.activate().ok
        assert run(driver, np.zeros(7), 0.1)[0].ok


def test_a_franky_without_the_robot_model_is_a_clear_start_up_error(sim):
    # A franky built against libfranka 0.9 (a Panda's) has no `model_urdf`: a bare AttributeError.
    def connect(cfg):
        robot, _ = connect_franky(FrankaConfig(**{**cfg.__dict__, "gripper": False}))
        return Passthrough(robot, missing="model_urdf"), None

    with pytest.raises(FrankaUnavailable, match="no robot model .*Franka Research 3, not a Panda"):
        FrankaDriver(config(), connect=connect)


def test_the_pilot_guiding_the_arm_while_active_faults_the_driver(sim):
    # Only Reflex, UserStopped and Other counted: Guiding, which aborts a running motion, did not.
    doubles = []

    class Guided(Passthrough):
        @property
        def state(self):
            real = self._real.state
            return Passthrough(real, robot_mode=franky.RobotMode.Guiding) if doubles[0]["guiding"] else real

    def connect(cfg):
        robot, _ = connect_franky(FrankaConfig(**{**cfg.__dict__, "gripper": False}))
        doubles.append({"guiding": False})
        return Guided(robot), None

    with franka(sim, connect=connect) as driver:
        assert driver.read().q.shape == (7,)
        doubles[0]["guiding"] = True
        with pytest.raises(DriverError, match="mode Guiding"):
            driver.read()
        assert driver.mode == "inactive"


def test_nothing_at_the_host_is_a_clear_start_up_error():
    with pytest.raises(FrankaUnavailable, match="cannot connect to the Franka at 127.0.0.39.*franka-sim"):
        FrankaDriver(FrankaConfig(host="127.0.0.39", realtime_config="ignore"))


def test_a_hand_width_a_hair_below_zero_reads_as_zero():
    # A real hand closed on nothing may read -1e-5 m: a state with a negative width cannot be sent,
    # and the node would stop on it. franky-sim's never goes below zero, so its gripper stands in.
    from robots.franka.hand import Hand

    class Closed:
        max_width, width = 0.08, -1e-5

    hand = Hand(Closed(), FrankaConfig(host="h"))
    try:
        assert hand.width == 0.0
        Closed.width = 0.0805                       # and never wider than the hand opens
        wait_for(lambda: hand.width == 0.08, 2, what="the next width read")
    finally:
        hand.close()


def test_an_arm_that_takes_the_connection_and_never_answers_is_unavailable_within_the_timeout():
    # libfranka's timeout does not cover its handshake: this held the driver (and Ctrl-C) for good.
    import socket

    silent = socket.create_server(("127.0.0.40", 1337))      # FCI's port, accepting and saying nothing
    accepted = []
    threading.Thread(target=lambda: accepted.append(silent.accept()), daemon=True).start()
    try:
        started = time.monotonic()
        with pytest.raises(FrankaUnavailable, match="127.0.0.40 did not answer within 1 s"):
            FrankaDriver(FrankaConfig(host="127.0.0.40", realtime_config="ignore", gripper=False,
                                      connect_timeout_s=1.0))
        assert time.monotonic() - started < 10.0 and accepted     # it was connected, then gave up
    finally:
        for conn, _ in accepted:
            conn.close()
        silent.close()


def test_recover_with_a_hand_that_takes_the_connection_and_never_answers_fails_within_the_timeout(sim):
    # The Hand's handshake has no timeout either: `recover` after a hand fault held the node's loop for good.
    import socket

    silent = socket.create_server(("127.0.0.39", 1338))      # the Hand's port, accepting and saying nothing
    accepted = []
    threading.Thread(target=lambda: accepted.append(silent.accept()), daemon=True).start()
    with franka(sim) as driver:
        assert driver.deactivate().ok                 # recover is a transition from inactive
        driver.config = dataclasses.replace(driver.config, host="127.0.0.39", connect_timeout_s=1.0)
        driver._hand.error = "the hand faulted"       # what Hand's thread sets when franky raises
        started = time.monotonic()
        result = driver.recover()
        took = time.monotonic() - started
        assert not result.ok and "Franka Hand at 127.0.0.39 did not answer within 1 s" in result.message, result
        assert took < 10.0 and accepted, took                 # it was connected, then gave up
    for conn, _ in accepted:
        conn.close()
    silent.close()

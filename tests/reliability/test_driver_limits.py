"""Issue 11, item 1 (driver side): a `cascade driver --kind mock` process limits what it sends,
whoever commands it. The mock reports the motion that happened, so its state's joint
velocities must never change faster than a_max (and, at 1 kHz, j_max) allows: not when a
command asks for a velocity step, and not when the command's time-to-live runs out."""

import numpy as np
import pytest

from robots.panda.config import PandaConfig
from tests.processes import wait_for
from tests.wire import driver

ARM = PandaConfig()
SLACK = 1 + 1e-6
STEP = [ARM.v_max[0], 0.0, -ARM.v_max[2], 0.0, 0.0, 0.0, 0.0]   # 0 -> 2.175 rad/s: 43.5 rad/s^2 in one 50 ms tick


def consecutive(states) -> tuple[np.ndarray, float]:
    """The joint velocities of the longest run of states with consecutive seqs, and its period."""
    best, run = [], []
    for s in states:
        run = run + [s] if run and s.seq == run[-1].seq + 1 else [s]
        best = max(best, run, key=len)
    return np.array([s.joints.velocity for s in best]), best[1].t - best[0].t


def assert_within_limits(qd: np.ndarray, dt: float, jerk: bool = False) -> None:
    a = np.diff(qd, axis=0) / dt
    assert np.all(np.abs(a) <= np.array(ARM.a_max) * SLACK), np.abs(a).max(axis=0)
    if jerk:
        j = np.diff(a, axis=0) / dt
        assert np.all(np.abs(j) <= np.array(ARM.j_max) * SLACK), np.abs(j).max(axis=0)


def test_a_velocity_step_ramps_up_and_ttl_expiry_ramps_down_within_a_max(tmp_path):
    with driver("--rate", "20", log=tmp_path / "driver.log") as (_, _, peer):
        first = peer.last_state().seq
        peer.command(STEP, seq=1, ttl_s=0.5)
        # 0.5 s of command, then its expiry: the ramp down must be over well within a second after.
        wait_for(lambda: (s := [s for s in peer.states() if s.seq > first]) and len(s) > 30
                 and not any(s[-1].joints.velocity), 10, what="the arm to move and stop again")
        qd, dt = consecutive([s for s in peer.states() if s.seq > first])
        assert abs(dt - 0.05) < 1e-9
        assert_within_limits(qd, dt)
        assert np.abs(qd[:, 0]).max() == pytest.approx(ARM.v_max[0])      # the command was reached ...
        last_top = np.flatnonzero(qd[:, 0] > ARM.v_max[0] - 1e-9)[-1]
        down = qd[last_top + 1:, 0]
        assert list(down[down > 1e-9]) == pytest.approx([2.175 - 0.75, 2.175 - 1.5])   # ... and left at a_max
        status = wait_for(lambda: (s := peer.status()).expired >= 1 and s, 5, what="the expiry counted")
        assert status.limited.get("a_max", 0) >= 4 and status.commands == 1


def test_at_1_khz_the_jerk_limit_shapes_the_ramps_too(tmp_path):
    """Lockstep at 1 kHz, each state answered: a step, held, then zero."""
    with driver("--lockstep", "--rate", "1000", "--lockstep-timeout", "2.0", log=tmp_path / "driver.log") \
            as (_, _, peer):
        answered = []

        def answer(state):
            if state.mode != "active" or len(answered) >= 600:
                return
            answered.append(state)
            peer.command(STEP if len(answered) <= 300 else [0.0] * 7, seq=len(answered), ttl_s=0.5,
                         state_seq=state.seq)

        peer.on_state = answer
        wait_for(lambda: len(answered) >= 600, 60, what="600 lockstep states")
        qd, dt = consecutive(answered)
        assert abs(dt - 0.001) < 1e-9 and len(qd) > 500
        assert_within_limits(qd, dt, jerk=True)
        assert np.abs(qd[:, 0]).max() == pytest.approx(ARM.v_max[0]) and np.abs(qd[-1]).max() < 1e-9
        assert peer.status().limited.get("j_max", 0) > 0
        assert not peer.faults()                                           # nothing refused on the way

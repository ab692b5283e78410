"""A lockstep sim that waits long for its answers (`cascade eval` through the service gives it
30 s) publishes the restored scene as soon as a sim/reset is served, instead of sitting out the
wait it was in: an episode's first observation is the restored scene, at once."""

from robots.protocol import keys
from robots.protocol import messages as m
from robots.protocol.session import ZenohSettings, open_session
from tests.processes import free_endpoint, spawn, wait_for
from tests.wire import ROBOT, Peer

LONG_WAIT_S = 60.0      # the lockstep timeout: a state left unanswered holds the sim this long


def test_a_reset_publishes_the_restored_scene_at_once_and_holds_it(tmp_path):
    endpoint = free_endpoint()
    with open_session(ZenohSettings("router", listen=(endpoint,))) as session:
        peer = Peer(session)
        with spawn("sim", "--robot", ROBOT, "--task", "ketchup", "--lockstep", "--lockstep-timeout", str(LONG_WAIT_S),
                   "--connect", endpoint, log=tmp_path / "sim.log"):
            first = wait_for(lambda: next((s for s in peer.states() if s.mode == "active"), None), 120,
                             what="an active state")          # ... now unanswered, for LONG_WAIT_S
            replies = list(session.get(keys.robot_key(ROBOT, keys.SIM_RESET),
                                       payload=m.encode(m.SimReset(demo_state=1)), timeout=20.0))
            assert len(replies) == 1 and replies[0].ok is not None
            def restored():
                after = [s for s in peer.states() if s.seq > first.seq]
                return after if len(after) >= 3 else None

            # Well inside LONG_WAIT_S: held, the restored scene goes out again and again.
            held = wait_for(restored, LONG_WAIT_S / 4, what="the restored scene, republished")
            assert len({s.t for s in held}) == 1            # time stands still until a controller answers
            assert held[0].joints.position != first.joints.position   # demo state 1 is not the start


SLOW_S = 0.08           # a controller slower than the held state's republishing (HOLD_REPUBLISH_S)


def test_a_refused_reset_changes_nothing_and_a_slow_controller_ends_the_hold(tmp_path):
    import threading
    import time

    from robots.node import HOLD_REPUBLISH_S

    assert SLOW_S > HOLD_REPUBLISH_S
    endpoint = free_endpoint()
    with open_session(ZenohSettings("router", listen=(endpoint,))) as session:
        peer = Peer(session)
        with spawn("sim", "--robot", ROBOT, "--task", "ketchup", "--lockstep", "--lockstep-timeout", "2",
                   "--connect", endpoint, log=tmp_path / "sim.log"):
            before = wait_for(lambda: next((s for s in peer.states() if s.mode == "active"), None), 120,
                              what="an active state")
            replies = list(session.get(keys.robot_key(ROBOT, keys.SIM_RESET),
                                       payload=m.encode(m.SimReset(demo_state=99)), timeout=20.0))
            assert len(replies) == 1 and replies[0].err is not None
            assert "demo state 99 does not exist" in replies[0].err.payload.to_bytes().decode()
            seen = peer.states()[-1].seq
            after = wait_for(lambda: next((s for s in peer.states() if s.seq > seen), None), 10,
                             what="the next state (unanswered: within the 2 s lockstep timeout)")
            # Nothing moved: the expert was not run in the live world for a state that does not exist.
            moved = max(abs(a - b) for a, b in zip(after.joints.position, before.joints.position))
            assert moved < 1e-3 and after.t - before.t < 1.0, (moved, after.t - before.t)   # held still: µrad

            sent = [0]

            def answer_late(state):
                def answer():
                    time.sleep(SLOW_S)
                    sent[0] += 1
                    peer.command([0.05] * 7, seq=sent[0], ttl_s=0.5, state_seq=state.seq)
                threading.Thread(target=answer, daemon=True).start()

            replies = list(session.get(keys.robot_key(ROBOT, keys.SIM_RESET),
                                       payload=m.encode(m.SimReset(demo_state=0)), timeout=20.0))
            assert replies[0].ok is not None
            peer.on_state = answer_late
            held_t = wait_for(lambda: (peer.states() or [None])[-1], 5, what="a state").t
            # Each answer names a state the hold republished 50 ms earlier; it ends the hold all the same.
            moving = wait_for(lambda: [s for s in peer.states() if s.t > held_t + 0.5] or None, 20,
                              what="time moving on under the slow controller")
            assert moving[-1].joints.position != before.joints.position


def test_a_reset_keeps_the_restored_scenes_hand_not_the_last_commands(tmp_path):
    # The node's latched gripper command outlived the reset: a hand closed by the last command
    # closed on nothing in the restored open scene (and an open one let go of a grasped object).
    import time

    endpoint = free_endpoint()
    with open_session(ZenohSettings("router", listen=(endpoint,))) as session:
        peer = Peer(session)
        with spawn("sim", "--robot", ROBOT, "--task", "ketchup", "--connect", endpoint, log=tmp_path / "sim.log"):
            opened = wait_for(lambda: next((s for s in peer.states() if s.mode == "active"), None), 120,
                              what="an active state").gripper_width
            peer.gripper(1.0, seq=1)                                     # closed, alone
            wait_for(lambda: peer.states()[-1].gripper_width < opened - 0.02, 10, what="the hand closing")
            replies = list(session.get(keys.robot_key(ROBOT, keys.SIM_RESET),
                                       payload=m.encode(m.SimReset(demo_state=0)), timeout=60.0))
            assert replies[0].ok is not None
            time.sleep(1.0)                                              # no command: the scene as restored
            assert peer.states()[-1].gripper_width > opened - 0.005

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

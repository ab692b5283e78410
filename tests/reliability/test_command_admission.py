"""Issue 11, item 9: commands nobody can replay or forge into motion. Against a real
`cascade driver --kind mock` process: stale, future, duplicate-seq, lower-seq and second-sender
commands are refused with their codes on driver/fault and move nothing; the holder's fresh ones
do; the holder's process killed with SIGKILL frees the robot for another sender; a flood of
refusals is counted in full but reported a few a second."""

import os
import re
import signal

import numpy as np

from tests.processes import wait_for
from tests.wire import driver, holder_process

HOLDER, INTRUDER = "service-a", "intruder"
GO = [0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
ELSEWHERE = [0.0, -0.5, 0.0, 0.0, 0.0, 0.0, 0.0]     # what a refused command asks: joint 2 must never move
CODES = {"STALE_COMMAND": 1, "FUTURE_COMMAND": 1, "REPLAYED_COMMAND": 2, "NOT_HOLDER": 2}


def moving_as(peer, velocity):
    return wait_for(lambda: np.allclose(peer.last_state().joints.velocity, velocity, atol=1e-12), 5,
                    what=f"the arm moving at {velocity}")


def test_replayed_and_forged_commands_are_refused_and_move_nothing(tmp_path):
    with driver(log=tmp_path / "driver.log") as (_, _, peer):
        peer.command(GO, seq=10**9, sender=HOLDER, ttl_s=1.0)
        moving_as(peer, GO)
        first_refused = peer.states()[-1].seq
        width = peer.last_state().gripper_width
        peer.command(ELSEWHERE, seq=10**9 + 1, sender=HOLDER, offset_s=-3600.0)    # stamped an hour ago
        peer.command(ELSEWHERE, seq=10**9 + 2, sender=HOLDER, offset_s=86400.0)    # stamped a day ahead
        peer.command(ELSEWHERE, seq=10**9, sender=HOLDER)                           # the same seq again
        peer.command(ELSEWHERE, seq=0, sender=HOLDER)                               # seq 0 after 10^9
        peer.command(ELSEWHERE, seq=10**12, sender=INTRUDER)                        # a second sender
        peer.gripper(1.0, seq=10**12 + 1, sender=INTRUDER)                          # ... closing the hand
        wait_for(lambda: sum(CODES.values()) <= len(peer.faults()), 5, what="a fault for every refusal")
        assert {code: len(peer.faults(code)) for code in CODES} == CODES
        assert all("refused" in f.message for f in peer.faults())
        status = peer.status()
        assert status.refused == CODES and status.holder == HOLDER
        # A state published after every refusal was reported, so that the window checked below is
        # not empty on a machine too busy to publish one while they were sent.
        refused_by = peer.states()[-1].seq
        wait_for(lambda: peer.states()[-1].seq > refused_by, 5, what="a state after the refusals")

        peer.command(ELSEWHERE, seq=10**9 + 3, sender=HOLDER)                       # the holder, fresh: taken
        moving_as(peer, ELSEWHERE)
        refused_window = [s for s in peer.states() if s.seq > first_refused]
        before_holder = refused_window[:next(i for i, s in enumerate(refused_window) if s.joints.velocity[1] != 0)]
        assert before_holder and all(s.joints.velocity[0] > 0 for s in before_holder)   # GO held ...
        assert all(s.gripper_width >= width for s in peer.states())                       # ... the hand never closed


def test_a_killed_holder_frees_the_robot_for_another_sender(tmp_path):
    with driver(log=tmp_path / "driver.log") as (endpoint, _, peer), \
            holder_process(endpoint, HOLDER, GO, tmp_path / "holder.log") as holder:
        moving_as(peer, GO)
        assert peer.status().holder == HOLDER
        peer.command(ELSEWHERE, seq=1, sender=INTRUDER, ttl_s=1.0)
        wait_for(lambda: peer.faults("NOT_HOLDER"), 5, what="the second sender refused")
        os.kill(holder.pid, signal.SIGKILL)
        holder.wait(5)
        wait_for(lambda: peer.status().holder is None, 5, what="the robot freed")
        moving_as(peer, [0.0] * 7)                                # its last command ran out: the arm stopped
        peer.command(ELSEWHERE, seq=2, sender=INTRUDER, ttl_s=1.0)
        moving_as(peer, ELSEWHERE)
        assert peer.status().holder == INTRUDER


def test_a_holder_that_releases_the_robot_lets_the_next_sender_take_it(tmp_path):
    """The service's last command of a goal says `release`: then, e.g., an evaluator may hold the arm still."""
    with driver(log=tmp_path / "driver.log") as (_, _, peer):
        peer.command(GO, seq=1, sender=HOLDER, ttl_s=1.0)
        moving_as(peer, GO)
        peer.command([0.0] * 7, seq=2, sender=HOLDER, ttl_s=1.0, release=True)
        moving_as(peer, [0.0] * 7)
        assert peer.status().holder is None
        peer.command(ELSEWHERE, seq=1, sender=INTRUDER, ttl_s=1.0)
        moving_as(peer, ELSEWHERE)


def test_a_flood_of_refusals_is_counted_in_full_and_reported_a_few_a_second(tmp_path):
    with driver(log=tmp_path / "driver.log") as (_, _, peer):
        for seq in range(500):
            peer.command(ELSEWHERE, seq=seq, offset_s=-3600.0)
        status = wait_for(lambda: (s := peer.status()).refused.get("STALE_COMMAND") == 500 and s, 30,
                          what="all 500 refusals counted")
        assert status.holder is None and not any(peer.last_state().joints.velocity)
        summary = wait_for(lambda: [f for f in peer.faults() if "held back in" in f.message], 5,
                           what="the summary of the faults held back")
        faults = peer.faults("STALE_COMMAND")
        assert len(faults) < 20                                   # 3 a second, and the summaries
        summaries = [f for f in faults if re.match(r"\d+ more ", f.message)]
        held = sum(int(n) for f in faults for n in re.findall(r"(\d+) more STALE_COMMAND held back", f.message))
        assert len(faults) - len(summaries) + held == 500, [f.message for f in summary]

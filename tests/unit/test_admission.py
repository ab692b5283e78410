"""Which commands a driver takes (robots/admission.py): fresh, in order, from the holder only;
and refusals reported a few a second per code, none of them lost from the count."""

import pytest

from robots.admission import FUTURE, NOT_HOLDER, REPLAYED, STALE, Admission, FaultThrottle

NOW = 1_800_000_000 * 10**9
VELOCITY, GRIPPER = "cmd/joint_velocity", "cmd/gripper"


def admit(admission, sender="svc", seq=1, key=VELOCITY, age_s=0.0):
    refusal = admission.admit(sender, key, seq, NOW - int(age_s * 1e9), NOW)
    return None if refusal is None else refusal.code


@pytest.mark.parametrize("age_s, code", [(3600.0, STALE), (0.51, STALE), (-86400.0, FUTURE), (-0.51, FUTURE),
                                         (0.49, None), (-0.49, None)])
def test_only_commands_stamped_within_the_window_are_taken(age_s, code):
    assert admit(Admission(0.5), age_s=age_s) == code


def test_absurd_stamps_are_refused_not_raised():
    """A timestamp of 1e300 s (Time.sec has no upper bound) once overflowed the float conversion."""
    a = Admission()
    assert a.admit("svc", VELOCITY, 1, 10**300 * 10**9, NOW).code == FUTURE
    assert a.admit("svc", VELOCITY, 2, 0, NOW).code == STALE


def test_the_window_is_configurable_for_hosts_whose_clocks_differ():
    assert admit(Admission(5.0), age_s=3.0) is None


def test_seq_must_rise_per_sender_and_key():
    a = Admission()
    assert admit(a, seq=10**9) is None
    assert admit(a, seq=10**9) == REPLAYED                       # a duplicate
    assert admit(a, seq=0) == REPLAYED                           # lower
    assert admit(a, seq=5, key=GRIPPER) is None                  # the other key counts on its own
    assert admit(a, seq=10**9 + 1) is None


def test_the_first_sender_taken_holds_the_robot_until_released():
    a = Admission()
    assert admit(a, "svc") is None and a.holder == "svc"
    assert admit(a, "intruder", seq=100) == NOT_HOLDER
    assert admit(a, "svc", seq=2) is None
    a.release()                                                  # a transition, or the holder let go
    assert admit(a, "other", seq=1) is None and a.holder == "other"
    assert admit(a, "svc", seq=2) == NOT_HOLDER


def test_the_holders_liveliness_going_frees_the_robot_and_its_stragglers_stay_out():
    a = Admission()
    a.sender_alive("svc", True)
    assert admit(a, "svc") is None
    assert a.sender_alive("other", False) is False               # someone else's token: no change
    assert a.holder == "svc"
    assert a.sender_alive("svc", False) is True                  # the node drops its stored command
    assert a.holder is None
    assert admit(a, "svc", seq=2) == NOT_HOLDER                  # in flight when it died
    assert admit(a, "new", seq=1) is None and a.holder == "new"
    a.sender_alive("svc", True)                                  # back (a lease that lapsed): a sender again
    assert admit(a, "svc", seq=3) == NOT_HOLDER and "'new' holds" in a.admit("svc", VELOCITY, 4, NOW, NOW).message


def test_a_refused_command_does_not_take_the_robot_or_move_the_seq():
    a = Admission()
    assert admit(a, "svc", seq=7, age_s=10.0) == STALE
    assert a.holder is None
    assert admit(a, "svc", seq=7) is None


def test_the_throttle_sends_a_few_per_code_and_counts_the_rest():
    throttle = FaultThrottle(burst=3, period_s=1.0)
    sent = [throttle.admit(STALE, "m", 0.001 * i) for i in range(100)]
    assert sent[:3] == ["m"] * 3 and sent[3:] == [None] * 97
    assert throttle.admit(REPLAYED, "r", 0.5) == "r"             # each code has its own share
    assert throttle.held_back(0.5) == []                         # its period is not over yet
    assert throttle.admit(STALE, "m", 1.2) == f"m (97 more {STALE} held back before this one)"
    for i in range(5):
        throttle.admit(STALE, "m", 1.3 + 0.01 * i)
    (code, message), = throttle.held_back(2.5)
    assert code == STALE and message.startswith(f"3 more {STALE} held back")
    assert throttle.held_back(3.0) == []


def test_a_holder_without_a_token_lets_go_once_it_stops_commanding():
    # A script's command with no token (or sender "") held the robot until the next transition:
    # every command of the service after it was refused NOT_HOLDER.
    from robots.admission import TOKENLESS_HOLD_S

    a = Admission()
    assert a.admit("", VELOCITY, 1, NOW, NOW) is None and a.holder == ""
    later = NOW + int((TOKENLESS_HOLD_S - 0.1) * 1e9)
    assert a.admit("svc", VELOCITY, 1, later, later).code == NOT_HOLDER       # still commanding, as far as anyone knows
    quiet = NOW + int((TOKENLESS_HOLD_S + 0.1) * 1e9)
    assert a.admit("svc", VELOCITY, 2, quiet, quiet) is None and a.holder == "svc"
    a.sender_alive("svc", True)                                  # a holder with a token keeps the robot
    much_later = quiet + int(10 * TOKENLESS_HOLD_S * 1e9)
    assert a.admit("other", VELOCITY, 1, much_later, much_later).code == NOT_HOLDER


def test_a_jump_of_the_wall_clock_does_not_free_a_tokenless_holder():
    # The quiet time was measured on the wall clock: an NTP step of 3 s freed the holder at once.
    a = Admission()
    steady = 10**12
    assert a.admit("", VELOCITY, 1, NOW, NOW, steady) is None
    jumped = NOW + 3 * 10**9
    assert a.admit("svc", VELOCITY, 1, jumped, jumped, steady + 10**8).code == NOT_HOLDER

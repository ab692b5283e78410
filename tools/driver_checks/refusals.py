"""Commands a driver must refuse, and the faults it must publish for them.

Each is sent once, at rest, answering the newest state (so a lockstep driver would step on it),
with min(0.2 rad/s, v_max / 4) on the kit's joint so that taking it would show:

    wrong length  one velocity more than the arm has joints           -> INVALID_COMMAND
    NaN           null (JSON's NaN) on another joint                  -> INVALID_COMMAND
    stale         a valid command stamped 60 s ago                    -> STALE_COMMAND

A refusal counts once in DriverStatus.refused[code], moves nothing (every joint within 5 mrad
while it would have held) and goes out on driver/fault with its code.
"""

import re
import time

import numpy as np

from tools.driver_checks.motion import HELD_TOLERANCE, one_joint, watch_window
from tools.driver_checks.probe import Probe
from tools.driver_checks.result import Result, verdict

STALE_S = 60.0
INVALID, STALE = "INVALID_COMMAND", "STALE_COMMAND"
CODE = re.compile(r"^[A-Z][A-Z0-9_]{2,63}\Z")
FAULT_WAIT_S = 1.5


def refusals(probe: Probe, info, joint: int, sign: int) -> list[Result]:
    n = len(info.joint_names)
    velocity = one_joint(n, joint, sign * min(0.2, 0.25 * info.v_max[joint]))
    other = (joint + 1) % n
    nan = [None if i == other else float(v) for i, v in enumerate(velocity)]
    return [
        _refused(probe, info, "commands: wrong length refused", INVALID,
                 lambda seq: probe.raw_command([float(v) for v in velocity] + [0.0], seq), f"{n + 1} velocities"),
        _refused(probe, info, "commands: NaN refused", INVALID, lambda seq: probe.raw_command(nan, seq),
                 f"null for joint {other + 1}"),
        _refused(probe, info, "commands: stale stamp refused", STALE,
                 lambda seq: probe.command(velocity, seq, offset_s=-STALE_S), f"stamped {STALE_S:g} s ago"),
    ]


def _refused(probe: Probe, info, name: str, code: str, send, what: str) -> Result:
    expected = f"refused[{code}] +1, no joint moves {HELD_TOLERANCE:g} rad"
    probe.velocity = None                 # nothing else answers the state the bad command answers
    time.sleep(0.02)
    before = probe.mode().refused.get(code, 0)
    first = probe.fresh_state()
    if first is None:
        probe.idle()
        return verdict(name, False, "no state", expected)
    mark = probe.mark()
    send(first.seq)
    time.sleep(watch_window(info, probe))
    got = probe.states(mark) or [first]
    probe.idle()
    counted = probe.mode().refused.get(code, 0) - before
    q = np.array([s.joints.position for s in got])
    moved = float(np.max(np.abs(q - np.asarray(first.joints.position))))
    return verdict(name, counted == 1 and moved < HELD_TOLERANCE,
                   f"{what}: refused[{code}] +{counted}, q moved {moved:.2g} rad", expected)


def faults(probe: Probe, since: int, robot: str) -> Result:
    """driver/fault carried a typed fault for each refusal above (2 INVALID_COMMAND, 1 STALE_COMMAND)."""
    want = {INVALID: 2, STALE: 1}
    expected = "driver/fault: " + ", ".join(f"{n} {code}" for code, n in want.items()) + \
        ", each naming this robot, codes UPPER_SNAKE"
    deadline = time.monotonic() + FAULT_WAIT_S
    while True:
        got = probe.faults(since)
        counts = {code: sum(f.code == code for f in got) for code in want}
        if all(counts[c] >= n for c, n in want.items()) or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    untyped = [f.code for f in got if not CODE.match(f.code) or f.robot != robot]
    seen = ", ".join(f"{n} {code}" for code, n in counts.items())
    others = sorted({f.code for f in got} - set(want))
    return verdict("faults: typed codes", all(counts[c] >= n for c, n in want.items()) and not untyped,
                   f"{seen}" + (f"; also {', '.join(others)}" if others else "")
                   + (f"; untyped or for another robot: {untyped}" if untyped else ""), expected)

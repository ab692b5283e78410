"""driver/mode: the lifecycle of robots/driver.py, as a driver must answer it.

From the mode it is in, a wrong transition (`configure` when configured, `activate` when active,
`deactivate` when inactive) is refused (ok False) and changes nothing; `deactivate` takes an
active driver to inactive, and then a velocity command moves nothing and is not counted;
`recover` is accepted while inactive; `activate` makes it active again. The checks leave the
driver active: tools/driver_check.py restores the mode it found at the end.
"""

import time

import numpy as np

from robots.driver import ACTIVE, INACTIVE
from tools.driver_checks.motion import HELD_TOLERANCE, one_joint, pick_joint, watch_window
from tools.driver_checks.probe import Probe
from tools.driver_checks.result import Result, verdict

WRONG = {ACTIVE: ("configure", "activate"), INACTIVE: ("configure", "deactivate")}


def lifecycle(probe: Probe, info, model=None) -> list[Result]:
    """The lifecycle checks, from the driver's mode now (inactive or active); ends active."""
    results = [_wrong_transitions(probe)]
    if probe.mode().mode == ACTIVE:
        results.append(_transition(probe, "deactivate", INACTIVE, "lifecycle: deactivate"))
    if probe.mode().mode == INACTIVE:
        results.append(_inactive_ignores_commands(probe, info, model))
        results.append(_transition(probe, "recover", INACTIVE, "lifecycle: recover while inactive"))
    results.append(_transition(probe, "activate", ACTIVE, "lifecycle: activate"))
    return results


def _wrong_transitions(probe: Probe) -> Result:
    mode = probe.mode().mode
    seen = []
    ok = True
    for transition in WRONG[mode]:
        reply = probe.mode(transition)
        after = probe.mode().mode
        ok &= not reply.ok and reply.mode == mode and after == mode
        seen.append(f"{transition}: ok={reply.ok}, mode {reply.mode} then {after}")
    return verdict("lifecycle: wrong transition refused", ok, f"in {mode}: " + "; ".join(seen),
                   f"each refused (ok False), mode stays {mode}")


def _transition(probe: Probe, transition: str, end: str, name: str) -> Result:
    reply = probe.mode(transition)
    mark = probe.mark()
    states = probe.wait_states(mark, 1, 2.0, until=lambda got: got[-1].mode == end)
    said = states[-1].mode if states else "no state"
    return verdict(name, reply.ok and reply.mode == end and said == end,
                   f"{transition}: ok={reply.ok}, mode {reply.mode}, next state says {said}"
                   + (f" ({reply.message})" if not reply.ok and reply.message else ""),
                   f"ok, mode {end}, states say {end}")


def _inactive_ignores_commands(probe: Probe, info, model) -> Result:
    name, expected = "lifecycle: inactive ignores commands", (
        f"q moves < {HELD_TOLERANCE:g} rad, DriverStatus.commands unchanged")
    first = probe.fresh_state()
    if first is None:
        return verdict(name, False, "no state while inactive", expected)
    joint, sign, _ = pick_joint(info, first.joints.position, model)
    before = probe.mode().commands
    velocity = one_joint(len(info.joint_names), joint, sign * min(0.2, 0.2 * info.v_max[joint]))
    mark = probe.mark()
    probe.velocity = velocity
    time.sleep(watch_window(info, probe))
    probe.idle()
    got = probe.states(mark) or [first]
    moved = float(np.max(np.abs(np.array([s.joints.position for s in got]) - first.joints.position)))
    counted = probe.mode().commands - before
    return verdict(name, moved < HELD_TOLERANCE and counted == 0,
                   f"commanded joint {joint + 1} at {velocity[joint]:+.2f} rad/s: q moved {moved:.2g} rad, "
                   f"{counted} commands counted", expected)

"""The driver conformance kit: does a running driver honour the contract the service relies on?

`check_driver(session, robot)` talks to the driver over Zenoh only, as the service would, and
returns a Report: one Result per check (tools/driver_checks/result.py). In order:

    description   driver/info decodes and service.plausibility.arm_model accepts it; a_max/j_max (WARN)
    liveliness    the driver/alive token
    lifecycle     wrong transitions refused; deactivate; commands ignored while inactive; recover;
                  activate (tools/driver_checks/lifecycle.py)
    states        rate, seq, robot time, plausibility, joint names, mode (passive.py)
    commands      direction, v_max clipping, wrong length / NaN / stale refused (motion.py, refusals.py)
    silence       the arm at rest within ttl + ramp-down + a period + a tolerance
    faults        typed driver/fault codes for the refusals
    gripper       close then open changes gripper_width (SKIP: no gripper seen)
    restore       the moved joint back where it was, the mode found at the start

A description the service would refuse ends the run after the states: the kit commands nothing
it could not make sense of. An unconfigured driver gets the description and liveliness only.

The kit moves the arm: one joint, a few tenths of a radian, then back; and it closes and opens
the gripper. Run it on an arm that is free to move, with nothing in its hand, and no service
goal running (a goal's sender holds the robot: the motion checks then fail with NOT_HOLDER).
"""

import time

from robots.driver import ACTIVE, INACTIVE, UNCONFIGURED
from tools.driver_checks import lifecycle, motion, passive, refusals
from tools.driver_checks.probe import Probe, ProbeError
from tools.driver_checks.result import Report, Result, skip, verdict

DEFAULT_DURATION_S = 2.0
DEFAULT_WAIT_S = 10.0


def check_driver(session, robot: str, duration: float = DEFAULT_DURATION_S, wait_s: float = DEFAULT_WAIT_S) -> Report:
    """Run every check against the driver of `robot` reachable through `session`."""
    with Probe(session, robot) as probe:
        _wait_for_driver(probe, wait_s)
        results, info, model = passive.description(probe)
        results.append(passive.liveliness(probe))
        if info is None:
            return Report(robot, "", "", tuple(results))
        probe.describe(info)
        try:
            found = probe.mode()
        except ProbeError as e:
            results.append(verdict("lifecycle", False, str(e), "driver/mode answers"))
            return Report(robot, info.driver, info.stepping, tuple(results))
        if found.mode == UNCONFIGURED:
            results.append(skip("lifecycle", "the driver is unconfigured: nothing but `configure` can be asked "
                                "of it, and the kit cannot undo that; configure it and run again"))
            return Report(robot, info.driver, info.stepping, tuple(results))
        if model is None:       # nothing the kit could command would mean anything
            results += _guarded("states", lambda: passive.states(probe, info, None, duration))
            results.append(skip("lifecycle", "the description was refused: the service would not drive this "
                                "arm, so neither does the kit (no lifecycle, command or silence checks)"))
            return Report(robot, info.driver, info.stepping, tuple(results))
        try:
            results += _guarded("lifecycle", lambda: lifecycle.lifecycle(probe, info, model))
            if probe.mode().mode == ACTIVE:
                results += _guarded("states", lambda: passive.states(probe, info, model, duration))
                results += _guarded("commands", lambda: _commands(probe, info, model))
            else:
                results.append(skip("states", "the driver did not become active: states and commands not checked"))
        finally:
            results.append(_restore(probe, found.mode))
    return Report(robot, info.driver, info.stepping, tuple(results))


def _commands(probe: Probe, info, model) -> list[Result]:
    start = probe.fresh_state()
    if start is None:
        return [verdict("commands", False, "no state", "states while active")]
    joint, sign, reach = motion.pick_joint(info, start.joints.position, model)
    faults_from = probe.fault_mark()
    results = [motion.direction(probe, info, joint, sign, reach)]
    held = probe.mode().holder
    if held not in (None, probe.sender):
        results.append(verdict("commands: robot free", False, f"sender {held!r} holds the robot: a service goal? "
                               "stop it and run the kit again", f"the kit's sender {probe.sender!r} holds it"))
        return results
    results.append(motion.over_limit(probe, info, joint, -sign))
    results += refusals.refusals(probe, info, joint, sign)
    results.append(motion.silence(probe, info, joint, sign))
    results.append(refusals.faults(probe, faults_from, probe.robot))
    results.append(motion.gripper(probe))
    results.append(motion.return_to(probe, start.joints.position, joint))
    return results


def _guarded(phase: str, run) -> list[Result]:
    """The phase's results; a driver that stops answering, or answers what the kit cannot use
    (a state with fewer joints than described, ...), fails it, naming why."""
    try:
        return run()
    except ProbeError as e:
        return [verdict(phase, False, f"the driver stopped answering: {e}", "driver/mode and driver/info answer")]
    except Exception as e:     # the driver's doing, whatever it was: a report, not a traceback
        return [verdict(phase, False, f"the kit could not go on: {type(e).__name__}: {e}",
                        "messages consistent with the description")]


def _restore(probe: Probe, mode: str) -> Result:
    """Release the robot and put the driver back in the mode it was found in."""
    expected = f"driver back in mode {mode}"
    try:
        motion.halt(probe)
        probe.velocity = None
        probe.command([0.0] * probe.n_joints, release=True)
        now = probe.mode().mode
        if now != mode:
            probe.mode({ACTIVE: "activate", INACTIVE: "deactivate"}[mode])
        now = probe.mode().mode
    except ProbeError as e:
        return verdict("restore: mode", False, str(e), expected)
    return verdict("restore: mode", now == mode, f"mode {now}", expected)


def _wait_for_driver(probe: Probe, wait_s: float) -> None:
    """Until driver/alive or driver/info answers, at most `wait_s` (a driver connecting takes ~0.5 s)."""
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline:
        try:
            if probe.driver_alive():
                return
        except Exception:
            pass
        time.sleep(0.2)

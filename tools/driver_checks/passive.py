"""What a driver shows without being commanded: its description, its liveliness, its states.

Thresholds:
    rate        the median period between states (arrival, wall clock) within 10 % of
                1 / rate_hz; lockstep: the median robot-time step within 10 % of the period
                (its wall-clock rate is the controller's). Jitter p50 / p99 are reported.
    seq         strictly rising (gaps are reported, not failed: a loaded link may drop one)
    robot time  never backwards
    plausible   every state passes the service's own check (service/plausibility.check): unit
                quaternion, joints within limits + 0.05 rad, |qd| within 2 v_max, the measured
                end-effector position within 2 cm + 6 sensor sigmas of the FK of the measured joints
"""

import time

import numpy as np

from robots.protocol import messages as m
from service.plausibility import arm_model, check
from tools.driver_checks.probe import Probe, ProbeError
from tools.driver_checks.result import WARN, Result, skip, verdict

RATE_TOLERANCE = 0.10


def description(probe: Probe) -> tuple[list[Result], m.DriverInfo | None, object]:
    """driver/info answers, decodes, and the service's `arm_model` accepts it; (results, info, model)."""
    try:
        info = probe.info()
    except ProbeError as e:
        return [verdict("description", False, str(e), "driver/info answers with a DriverInfo")], None, None
    expected = "driver/info decodes, names this robot, and service.plausibility.arm_model accepts it"
    model, why = arm_model(info)
    if info.robot != probe.robot:
        model, why = None, f"it names robot {info.robot!r}"
    if model is None:
        results = [verdict("description", False, f"refused: {why}", expected)]
    else:
        results = [verdict("description", True, f"{info.driver}: {len(info.joint_names)} joints, ee frame "
                           f"{info.ee_frame!r}, {info.rate_hz:g} Hz {info.stepping}, URDF parses, limits "
                           "within the URDF's", expected)]
    missing = [name for name in ("a_max", "j_max") if not getattr(info, name)]
    limits = "a_max and j_max given: the command path limits acceleration and jerk"
    if missing:
        results.append(Result("description: motion limits", WARN, f"{' and '.join(missing)} missing: nothing "
                              "limits the acceleration (or jerk) the arm is commanded; a real arm may abort",
                              limits))
    else:
        results.append(verdict("description: motion limits", True, "a_max " + _short(info.a_max) + ", j_max "
                               + _short(info.j_max), limits))
    return results, info, model


def liveliness(probe: Probe) -> Result:
    try:
        alive = probe.driver_alive()
    except Exception as e:     # a liveliness query that cannot go out at all
        return verdict("liveliness", False, f"query failed: {e}", "a driver/alive liveliness token")
    return verdict("liveliness", alive, "driver/alive token present" if alive else "no driver/alive token",
                   "a driver/alive liveliness token while the node runs")


def states(probe: Probe, info: m.DriverInfo, model, duration: float) -> list[Result]:
    """Watch `duration` s of states (a lockstep driver answered with zero velocity meanwhile)."""
    mode_before = probe.mode().mode
    start = probe.mark()
    time.sleep(duration)
    arrived = probe.arrivals(start)
    mode_after = probe.mode().mode
    if len(arrived) < 3:
        why = f"{len(arrived)} states in {duration:g} s (mode {mode_before})"
        return [verdict(f"states: {name}", False, why, "states while configured")
                for name in ("rate", "seq", "robot time", "plausible", "joint names", "mode")]
    wall = np.array([a for a, _ in arrived])
    got = [s for _, s in arrived]
    return [_rate(info, wall, got), _seq(got), _robot_time(got), _plausible(got, model, info),
            _names(got, info), _mode(got, mode_before, mode_after)]


def _rate(info: m.DriverInfo, wall: np.ndarray, got: list[m.RobotState]) -> Result:
    period = 1.0 / info.rate_hz
    wall_periods = np.diff(wall)
    wall_rate = 1.0 / float(np.median(wall_periods))
    if info.stepping == "lockstep":
        steps = np.diff([s.t for s in got])
        expected = f"lockstep: median robot-time step within {RATE_TOLERANCE:.0%} of {period * 1e3:.2f} ms"
        median = float(np.median(steps))
        jitter = np.abs(steps - period)
        return verdict("states: rate", abs(median - period) <= RATE_TOLERANCE * period,
                       f"robot-time step median {median * 1e3:.2f} ms (jitter p50 {np.percentile(jitter, 50) * 1e3:.2f}"
                       f" p99 {np.percentile(jitter, 99) * 1e3:.2f} ms); wall-clock {wall_rate:.1f} states/s, "
                       "set by the answers", expected)
    median = float(np.median(wall_periods))
    jitter = np.abs(wall_periods - period)
    return verdict("states: rate", abs(median - period) <= RATE_TOLERANCE * period,
                   f"{wall_rate:.1f} Hz: median period {median * 1e3:.2f} ms, jitter p50 "
                   f"{np.percentile(jitter, 50) * 1e3:.2f} ms p99 {np.percentile(jitter, 99) * 1e3:.2f} ms, "
                   f"{len(got)} states",
                   f"median period within {RATE_TOLERANCE:.0%} of {period * 1e3:.2f} ms ({info.rate_hz:g} Hz)")


def _seq(got: list[m.RobotState]) -> Result:
    steps = np.diff([s.seq for s in got])
    bad = int(np.sum(steps <= 0))
    gaps = int(np.sum(steps > 1))
    return verdict("states: seq", bad == 0, f"{bad} repeated or backwards, {gaps} gaps in {len(got)} states",
                   "seq strictly rising")


def _robot_time(got: list[m.RobotState]) -> Result:
    steps = np.diff([s.t for s in got])
    back = int(np.sum(steps < 0))
    return verdict("states: robot time", back == 0,
                   f"{back} steps backwards; t {got[0].t:.3f} -> {got[-1].t:.3f} s", "t never decreases")


def _plausible(got: list[m.RobotState], model, info: m.DriverInfo) -> Result:
    expected = "every state passes service.plausibility.check (FK of q vs measured ee pose, limits, quaternion)"
    if model is None:
        return skip("states: plausible", "no kinematic model: the description was refused", expected)
    reasons = [why for why in (check(s, model, info, None) for s in got) if why]
    return verdict("states: plausible", not reasons,
                   f"{len(reasons)} of {len(got)} implausible" + (f", first: {reasons[0]}" if reasons else ""),
                   expected)


def _names(got: list[m.RobotState], info: m.DriverInfo) -> Result:
    wrong = [s for s in got if list(s.joints.name) != list(info.joint_names)]
    return verdict("states: joint names", not wrong,
                   f"{len(wrong)} of {len(got)} differ" + (f", e.g. {wrong[0].joints.name}" if wrong else ""),
                   "joints.name equals the description's joint_names, in order")


def _mode(got: list[m.RobotState], before: str, after: str) -> Result:
    modes = sorted({s.mode for s in got})
    return verdict("states: mode", before == after and modes == [before],
                   f"states say {', '.join(modes)}; driver/mode said {before} before, {after} after",
                   "every state reports the driver's mode")


def _short(values) -> str:
    return "[" + ", ".join(f"{v:g}" for v in values) + "]"

"""Commands that move one joint a little, and what the driver must make of them.

The kit moves one joint only, of those with 0.8 rad to spare both ways the one whose motion
moves the end effector least by the description's FK (on a Panda the wrist's roll: 0 cm at
the grasp target), up to ~0.6 rad one way and the other, and returns it to where it found it
at the end. Thresholds:

    direction   0.5 s at min(0.2 rad/s, v_max / 4): the joint moves that way by at least half the
                commanded distance, its measured qd reaches 80 % of the command, no other joint
                moves more than a fifth as far (+ 5 mrad)
    v_max       2 v_max commanded until v_max could be reached within a_max and j_max (+ one period):
                DriverStatus.limited["v_max"] rises, the speed from the positions (|dq| / dt between
                states, robot time) stays within v_max + 2 % (a measured qd may overshoot: franky-sim's
                does by 5 % while its q does not)
    silence     0.3 s at min(0.3 rad/s, 0.3 v_max), then nothing: at rest within ttl + the
                ramp-down + one period + a tolerance (one more period + 100 ms: the node notices an
                expired ttl at its next tick), and not before ttl - one period - 20 ms (a driver
                that drops a command before its ttl is out jerks the arm between commands). At
                rest: from that state on every joint stays within 5 mrad for max(0.1 s, 3 periods),
                judged from the positions (a measured qd can chatter around zero, as franky-sim's
                does by 0.08 rad/s, while q stands still).
                The ramp-down is what robots.motion_limits.limit takes from that speed to zero
                under the description's a_max and j_max (every driver's `write` applies it).
                Lockstep: in robot time, from the last state answered; no ttl (an unanswered
                state is a zero-velocity step)
    gripper     close then open on cmd/gripper, each must change gripper_width by 2 mm within
                3 s; SKIP when neither does (an arm without a gripper, or one whose width is not
                measured: the description cannot say which), FAIL when only one does
    restore     the joint back within 5 mrad of where the kit found it, at rest
"""

import time

import numpy as np

from robots.motion_limits import Motion, MotionLimits, limit
from tools.driver_checks.probe import Probe
from tools.driver_checks.result import Result, skip, verdict

HELD_TOLERANCE = 5e-3     # rad a joint may read differently while nothing drives it: franky-sim's idle FR3
                          # creeps ~1 mrad per 0.2 s (2.1 mrad once failed a refusal check in CI); a
                          # refused command applied instead would move it tens of mrad in the window
REST_HOLD_S = 0.1         # at rest: every joint within HELD_TOLERANCE for this long (robot time), 3 periods at least
ROOM = 0.8                # rad a joint needs to its limits both ways to be the one moved
RETURN_TOLERANCE = 5e-3   # rad
EXCURSION = 0.6           # rad: about the most the checks move it from where it started
V_MAX_SLACK = 0.02
SILENCE_SLACK_S = 0.1
EARLY_SLACK_S = 0.02
GRIP_CHANGE = 0.002       # m
GRIP_TIMEOUT_S = 3.0
GRIP_SETTLED = 2e-4       # m per 0.1 s: the fingers have stopped


def pick_joint(info, q, model=None) -> tuple[int, int, float | None]:
    """(joint, direction of its first move, m the end effector moves over +-EXCURSION of it): of
    the joints with ROOM both ways, the one that moves the end effector least (the model's FK;
    without a model the last); with none that roomy, the roomiest."""
    q = np.asarray(q, dtype=float)
    room = [min(q[j] - info.q_min[j], info.q_max[j] - q[j]) for j in range(len(q))]
    roomy = [j for j in range(len(q)) if room[j] >= ROOM] or [int(np.argmax(room))]
    reach = {j: _reach(model, q, j) for j in roomy} if model is not None else {}
    joint = min(reversed(roomy), key=lambda j: round(reach.get(j, 0.0), 4))
    sign = 1 if info.q_max[joint] - q[joint] >= q[joint] - info.q_min[joint] else -1
    return joint, sign, reach.get(joint)


def _reach(model, q, joint: int) -> float:
    p0, _ = model.fk(q)
    step = np.zeros(len(q))
    step[joint] = EXCURSION
    return max(float(np.linalg.norm(model.fk(np.clip(q + s * step, model.q_min, model.q_max))[0] - p0))
               for s in (-1.0, 1.0))


def watch_window(info, probe: Probe) -> float:
    """Wall-clock seconds to watch for a command's effect: its ttl and three periods, 0.3 s at least."""
    return max(0.3, probe.ttl_s + 3.0 / info.rate_hz)


def one_joint(n: int, joint: int, speed: float) -> np.ndarray:
    """Velocity `speed` on `joint` of `n`, zero on the others."""
    v = np.zeros(n)
    v[joint] = speed
    return v


def drive(probe: Probe, velocity, seconds: float) -> list:
    """Answer states with `velocity` until robot time has moved `seconds`; the states meanwhile.
    `velocity` stays set: `halt` or silence ends it."""
    mark = probe.mark()
    probe.velocity = np.asarray(velocity, dtype=float)
    first = probe.wait_states(mark, 1, 2.0)
    if not first:
        return []
    t0 = first[0].t
    return probe.wait_states(mark, 1, 3.0 * seconds + 2.0, until=lambda got: got[-1].t - t0 >= seconds)


def rest_hold(probe: Probe) -> float:
    return max(REST_HOLD_S, 3.0 * probe.period)


def at_rest(states, hold: float) -> bool:
    """Has every joint stayed within HELD_TOLERANCE over the last `hold` s of robot time? From the
    positions: a measured qd may chatter around zero (franky-sim's does, by 0.08 rad/s) while the
    arm stands still."""
    if not states:
        return False
    end = states[-1].t
    for start in range(len(states) - 1, -1, -1):
        if end - states[start].t >= hold:
            q = np.array([s.joints.position for s in states[start:]])
            return float(np.max(np.ptp(q, axis=0))) < HELD_TOLERANCE
    return False


def rest_from(states, hold: float) -> int | None:
    """The first state from which every joint stays within HELD_TOLERANCE of it for `hold` s."""
    q = np.array([s.joints.position for s in states])
    t = np.array([s.t for s in states])
    for i in range(len(states)):
        window = (t >= t[i]) & (t <= t[i] + hold)
        if t[-1] - t[i] < hold:
            return None
        if float(np.max(np.abs(q[window] - q[i]))) < HELD_TOLERANCE:
            return i
    return None


def q_speed(states, joint: int) -> float:
    """The joint's peak speed from its positions, |dq| / dt between states (robot time)."""
    q = np.array([s.joints.position[joint] for s in states])
    dt = np.diff([s.t for s in states])
    moving = dt > 0
    return float(np.max(np.abs(np.diff(q)[moving]) / dt[moving])) if moving.any() else 0.0


def halt(probe: Probe, timeout: float = 3.0):
    """Command zero until the arm is at rest; then idle. The state at rest, or None."""
    mark = probe.mark()
    hold = rest_hold(probe)
    probe.velocity = np.zeros(probe.n_joints)
    got = probe.wait_states(mark, 2, timeout, until=lambda g: at_rest(g, hold))
    probe.idle()
    return got[-1] if at_rest(got, hold) else None


def return_to(probe: Probe, q_target, joint: int, timeout: float = 5.0) -> Result:
    """Bring `joint` back to `q_target[joint]` (0.3 rad/s at most), halt, and say how close it got."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        state = probe.fresh_state()
        if state is None:
            break
        error = q_target[joint] - state.joints.position[joint]
        if abs(error) < RETURN_TOLERANCE / 10:
            break
        probe.velocity = one_joint(probe.n_joints, joint, float(np.clip(5.0 * error, -0.3, 0.3)))
    still = halt(probe)
    expected = f"joint {joint + 1} within {RETURN_TOLERANCE:g} rad of where the kit found it, at rest"
    if still is None:
        return verdict("restore: position", False, "not at rest after returning", expected)
    error = float(still.joints.position[joint] - q_target[joint])
    return verdict("restore: position", abs(error) < RETURN_TOLERANCE, f"joint {joint + 1} {error:+.4f} rad off",
                   expected)


def direction(probe: Probe, info, joint: int, sign: int, reach: float | None = None) -> Result:
    name = "commands: direction"
    speed = sign * min(0.2, 0.25 * info.v_max[joint])
    seconds = 0.5
    expected = (f"joint {joint + 1} moves {'+' if sign > 0 else '-'} by >= {abs(speed) * seconds / 2:.3f} rad, "
                f"qd reaches {0.8 * abs(speed):.3f} rad/s, other joints a fifth as far")
    got = drive(probe, one_joint(probe.n_joints, joint, speed), seconds)
    halt(probe)
    if len(got) < 2:
        return verdict(name, False, f"{len(got)} states while commanded", expected)
    q = np.array([s.joints.position for s in got])
    qd = np.array([s.joints.velocity for s in got])
    moved = q[-1] - q[0]
    peak = float(np.max(sign * qd[:, joint]))
    others = float(np.max(np.abs(np.delete(moved, joint)))) if len(moved) > 1 else 0.0
    along = float(sign * moved[joint])
    ok = along >= abs(speed) * seconds / 2 and peak >= 0.8 * abs(speed) and others <= along / 5 + HELD_TOLERANCE
    return verdict(name, ok, f"joint {joint + 1} commanded {speed:+.3f} rad/s for {seconds:g} s: moved "
                   f"{moved[joint]:+.4f} rad, peak qd {sign * peak:+.3f} rad/s, other joints <= {others:.2g} rad"
                   + (f" (joint {joint + 1} moves the end effector <= {reach * 100:.1f} cm over +-{EXCURSION:g} rad)"
                      if reach is not None else ""), expected)


def over_limit(probe: Probe, info, joint: int, sign: int) -> Result:
    name = "commands: clipped to v_max"
    v_max = info.v_max[joint]
    period = 1.0 / info.rate_hz
    reach = v_max / info.a_max[joint] if info.a_max else 0.0
    reach += info.a_max[joint] / info.j_max[joint] if info.a_max and info.j_max else 0.0
    seconds = min(reach + period, 0.3)
    before = probe.mode().limited.get("v_max", 0)
    got = drive(probe, one_joint(probe.n_joints, joint, sign * 2.0 * v_max), seconds)
    halt(probe)
    limited = probe.mode().limited.get("v_max", 0) - before
    expected = f"DriverStatus.limited['v_max'] rises, |dq/dt| <= {v_max * (1 + V_MAX_SLACK):.3f} rad/s"
    if not got:
        return verdict(name, False, "no state while commanded", expected)
    peak = q_speed(got, joint)
    reported = float(np.max(np.abs([s.joints.velocity[joint] for s in got])))
    return verdict(name, limited > 0 and peak <= v_max * (1 + V_MAX_SLACK),
                   f"joint {joint + 1} commanded {sign * 2 * v_max:+.3f} rad/s for {seconds:.3f} s: peak speed "
                   f"{peak:.3f} rad/s from q (reported qd {reported:.3f}; v_max {v_max:g}), limited['v_max'] "
                   f"+{limited}", expected)


def ramp_down_s(info, velocity: np.ndarray) -> float:
    """How long robots.motion_limits takes from `velocity` (steady) to zero under the description's limits."""
    period = 1.0 / info.rate_hz
    limits = MotionLimits.of(info.v_max, info.a_max, info.j_max, period)
    motion = Motion(np.asarray(velocity, dtype=float), np.zeros(len(velocity)), np.zeros(len(velocity), dtype=bool))
    for step in range(1, 100_000):
        motion = limit(np.zeros(len(velocity)), motion, limits).motion
        if not np.any(motion.velocity):
            return step * period
    return float("inf")


def silence(probe: Probe, info, joint: int, sign: int) -> Result:
    name = "silence: stops after ttl"
    period, hold = probe.period, rest_hold(probe)
    speed = sign * min(0.3, 0.3 * info.v_max[joint])
    velocity = one_joint(probe.n_joints, joint, speed)
    ramp = ramp_down_s(info, velocity)
    ttl = 0.0 if probe.lockstep else probe.ttl_s
    budget = ttl + ramp + period + period + SILENCE_SLACK_S
    # Not before the ttl is out either (less a period, and the 5 mrad the band takes at that speed).
    earliest = 0.0 if probe.lockstep else max(0.0, ttl - period - EARLY_SLACK_S)
    expected = (f"at rest (every joint within {HELD_TOLERANCE:g} rad for {hold:g} s) after {earliest:.3f} s and "
                f"within {budget:.3f} s = ttl {ttl:g} + ramp {ramp:.3f} + period {period:.3f} + tolerance "
                f"{period + SILENCE_SLACK_S:.3f}" + (" (robot time)" if probe.lockstep else ""))
    got = drive(probe, velocity, 0.3)
    if len(got) < 2 or q_speed(got[-3:], joint) < 0.5 * abs(speed):
        halt(probe)
        return verdict(name, False, f"never moving at {speed:+.3f} rad/s before the silence", expected)
    probe.velocity = None
    time.sleep(0.02)                      # a state's answer may be on its way
    silent_at, answered = probe.last_sent, probe.last_answered
    mark = probe.mark()
    # Not much past the budget: a driver that keeps going is stopped soon. Lockstep: each
    # unanswered state first waits out the node's lockstep timeout (0.1 s by default).
    wait = 2 * budget + hold
    wall_timeout = 0.25 * (wait / period + 2) if probe.lockstep else wait + 0.3
    after = probe.wait_states(mark, 2, wall_timeout, until=lambda g: at_rest(g, hold))
    arrivals = probe.arrivals(mark)
    first = rest_from([s for _, s in arrivals], hold) if at_rest(after, hold) else None
    if first is None:
        moving = q_speed(after[-3:], joint) if len(after) > 1 else float("nan")
        halt(probe)
        return verdict(name, False, f"still moving at {moving:.3f} rad/s {wall_timeout:.1f} s after the last "
                       "command", expected)
    if probe.lockstep:
        t_answered = next((s.t for s in probe.states() if s.seq == answered), None)
        took = float("inf") if t_answered is None else arrivals[first][1].t - t_answered
    else:
        took = arrivals[first][0] - silent_at
    probe.idle()
    since = "the last state answered" if probe.lockstep else "the last command"
    return verdict(name, earliest <= took <= budget,
                   f"joint {joint + 1} at {speed:+.3f} rad/s: at rest {took:.3f} s after {since}", expected)


def gripper(probe: Probe) -> Result:
    name = "gripper: close then open"
    expected = f"each command changes gripper_width by {GRIP_CHANGE * 1e3:g} mm within {GRIP_TIMEOUT_S:g} s"
    start = probe.fresh_state()
    if start is None:
        return verdict(name, False, "no state", expected)
    w0 = start.gripper_width
    closed, w_closed = _grip(probe, 1.0, lambda w: w < w0 - GRIP_CHANGE)
    opened, w_open = _grip(probe, -1.0, lambda w: w > w_closed + GRIP_CHANGE)
    if not closed and not opened:
        return skip(name, f"gripper_width stayed at {w0:.4f} m after close and after open: an arm without a "
                    "gripper (or one not measured)?", expected)
    return verdict(name, closed and opened, f"width {w0:.4f} m, close -> {w_closed:.4f} m"
                   f"{'' if closed else ' (unchanged)'}, open -> {w_open:.4f} m{'' if opened else ' (unchanged)'}",
                   expected)


def _grip(probe: Probe, command: float, changed) -> tuple[bool, float]:
    """Send `command`; (whether the width `changed` within the timeout, the width once it settled)."""
    deadline = time.monotonic() + GRIP_TIMEOUT_S
    mark = probe.mark()
    probe.gripper_command(command)
    got = probe.wait_states(mark, 1, GRIP_TIMEOUT_S, until=lambda g: changed(g[-1].gripper_width))
    if not got or not changed(got[-1].gripper_width):
        return False, got[-1].gripper_width if got else float("nan")
    width = got[-1].gripper_width
    while time.monotonic() < deadline:      # until it stops moving (the fingers closed, or on an object)
        time.sleep(0.1)
        state = probe.fresh_state()
        if state is None or abs(state.gripper_width - width) < GRIP_SETTLED:
            break
        width = state.gripper_width
    return True, width

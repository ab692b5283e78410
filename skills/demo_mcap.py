"""A demonstration recorded on a robot: an MCAP file of its states, read as a Demo.

`cascade record --from-robot R` writes such a file (tools/robot_record.py). The messages are
found by their schema, the wire protocol's type names, whatever the topics are called:

    cascade.RobotState              one robot's states (a file with states on several topics is
                                    refused: one robot per demonstration): positions and
                                    orientations (xyzw) from `ee_pose`, time from `t` (robot time)
    cascade.GripperCommand          `command`, and the `gripper` field of
    cascade.JointVelocityCommand    joint-velocity commands, on topics beside the states' (the
                                    same parent): each holds from the next state recorded after
                                    it (file order); before the first, the gripper is open (a
                                    driver starts open)

A recording without gripper commands (a person worked the hand) takes the gripper from
`gripper_width`, with hysteresis: closed once the width falls below 35 % of its recorded range,
open again above 65 %; a width that never changes by MIN_WIDTH_RANGE is open throughout.

Then states whose robot time does not advance (a paused lockstep driver republishes its state)
are dropped, the still frames at the start and the end are trimmed (joints within STILL_RAD of
the first or last state, gripper unchanged; one still frame is kept at each end), and a
recording whose states are unevenly spaced (some were lost) is resampled to its median period.
"""

import json
from pathlib import Path

import numpy as np

from skills.demo import CLOSE, OPEN, Demo, continuous
from skills.demo_gripper import MIN_WIDTH_RANGE     # a width that never changes by this much says nothing
from skills.errors import DemoError, SkillError
from skills.mcap_file import McapFile, message

STATE_SCHEMA = "cascade.RobotState"
GRIPPER_SCHEMA = "cascade.GripperCommand"
VELOCITY_SCHEMA = "cascade.JointVelocityCommand"
STILL_RAD = 1e-3            # a joint that moved less than this since the first state has not moved
CLOSE_BELOW, OPEN_ABOVE = 0.35, 0.65   # the hysteresis band, as fractions of the recorded width range
UNEVEN = 0.1                # a period off the median by more than this fraction: resample
MAX_RESAMPLED = 10          # resampled frames per state at most: more is a clock jump


def read_mcap_demo(path, index: int = 0) -> Demo:
    """The demonstration of an MCAP recording; DemoError naming the file and what is missing."""
    path = Path(path)
    if index != 0:
        raise DemoError(f"{path}: an MCAP recording holds one demonstration; index {index} does not exist "
                        "(available: 0)")
    try:
        topic, states, commands = _collect(path)
    except DemoError:
        raise
    except SkillError as e:       # not an MCAP file, empty: the log reader's words
        raise DemoError(str(e)) from None
    where = f"{path} [{topic}]"
    t, q, pos, quat, width, seqs = _decode_states(states, where)
    keep = _advancing(t, q, seqs, where)
    norms = np.linalg.norm(quat, axis=1)         # before resampling, which would make any quaternion unit
    if np.any(np.abs(norms - 1.0) > 1e-3):
        bad = int(np.argmax(np.abs(norms - 1.0) > 1e-3))
        raise DemoError(f"{where}: the orientation of state {bad} is not a unit quaternion (norm {norms[bad]:.4g})")
    t, q, pos, quat, width = t[keep], q[keep], pos[keep], quat[keep], width[keep]
    gripper = _gripper_from_commands(commands, keep) if commands else _gripper_from_width(width)
    first, last = _moving_span(q, gripper, where)
    t, pos, quat, gripper = t[first:last + 1], pos[first:last + 1], quat[first:last + 1], gripper[first:last + 1]
    width = width[first:last + 1]
    dt, t, pos, quat, gripper, width = _uniform(t, pos, quat, gripper, width, where)
    return Demo(positions=pos, orientations=quat, gripper=gripper, dt=dt, source=where, fingers=width)


def _collect(path: Path):
    """(the state topic, its state messages, [(position among the states, command)] in file order)."""
    states: dict[str, list] = {}
    topics: dict[str, str] = {}
    pending = []                  # (index of the message in the file, topic, schema, data)
    log = McapFile(path)
    if log.being_written:   # its end is not there yet, and recover refuses it
        raise DemoError(f"{path}: it is still being recorded (its writer has it open); train on it once "
                        "the recording has ended")
    for n, msg in enumerate(message(*record) for record in log.records()):
        topics.setdefault(msg.topic, msg.schema_name)
        if msg.schema_name == STATE_SCHEMA:
            states.setdefault(msg.topic, []).append((n, msg))
        elif msg.schema_name in (GRIPPER_SCHEMA, VELOCITY_SCHEMA):
            pending.append((n, msg))
    holes = log.skipped or [s for s in log.metadata().get("recovered", {}).get("skipped", "").split("; ") if s]
    if holes:           # states missing in the middle would be interpolated over, a gripper event with them
        raise DemoError(f"{path}: states are missing from the recording ({'; '.join(holes)}): its file is damaged"
                        f"{'' if log.skipped else ' (this is a recovered copy)'}; record the demonstration again")
    if log.stopped:     # a teach cut short would train as if the demo ended there
        raise DemoError(f"{path}: {log.stopped}; the recording is cut short (its recorder was killed?). "
                        f"`cascade log recover {path}` writes what is there as a whole file, to train on "
                        "if it holds the demo you want")
    if not states:
        found = ", ".join(f"{t} ({s or 'no schema'})" for t, s in sorted(topics.items())) or "none"
        raise DemoError(f"{path}: no state messages ({STATE_SCHEMA}); topics found: {found}")
    if len(states) > 1:
        raise DemoError(f"{path}: states of {len(states)} robots ({', '.join(sorted(states))}); a demonstration is "
                        "one robot's: record one robot per file (cascade record --from-robot R)")
    (topic, recorded), = states.items()
    head, slash, _ = topic.rpartition("/")
    parent = head + slash          # "" for a state topic without one: every command is the robot's
    order = np.array([n for n, _ in recorded])
    commands = []
    for n, msg in pending:
        if not msg.topic.startswith(parent):
            continue
        value = _command_value(msg, path)
        if value is not None:
            # It holds from the first state recorded after it.
            commands.append((int(np.searchsorted(order, n)), value))
    return topic, [msg for _, msg in recorded], commands


def _command_value(msg, path: Path) -> float | None:
    try:
        payload = json.loads(msg.data)
        value = payload["command"] if msg.schema_name == GRIPPER_SCHEMA else payload.get("gripper")
    except (ValueError, TypeError, KeyError, AttributeError, RecursionError):
        raise DemoError(f"{path}: the {msg.schema_name} on {msg.topic} at log time {msg.log_time_ns} ns is not "
                        "a valid command (no JSON object with its gripper field)") from None
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not -1.0 <= value <= 1.0:
        raise DemoError(f"{path}: the {msg.schema_name} on {msg.topic} at log time {msg.log_time_ns} ns has "
                        f"gripper {str(value)[:40]}, not a number from -1 to 1")
    return CLOSE if value > 0 else OPEN


def _decode_states(states: list, where: str):
    t, q, pos, quat, width, seqs = [], [], [], [], [], []
    for k, msg in enumerate(states):
        try:
            s = json.loads(msg.data)
            pose = s["ee_pose"]["pose"]
            p, o = pose["position"], pose["orientation"]
            t.append(float(s["t"]))
            q.append([float(v) for v in s["joints"]["position"]])
            pos.append([float(p["x"]), float(p["y"]), float(p["z"])])
            quat.append([float(o["x"]), float(o["y"]), float(o["z"]), float(o["w"])])
            width.append(float(s["gripper_width"]))
            seqs.append(int(s.get("seq", k)))
        except (ValueError, TypeError, KeyError, AttributeError, OverflowError, RecursionError) as e:
            raise DemoError(f"{where}: state {k} (log time {msg.log_time_ns} ns) is not a robot state: "
                            f"{type(e).__name__} {e}") from None
    if len({len(row) for row in q}) != 1 or not q[0]:
        raise DemoError(f"{where}: the states do not all have the same number of joints, at least one")
    arrays = [np.array(a, dtype=np.float64) for a in (t, q, pos, quat, width)]
    for name, a in zip(("t", "joints", "ee_pose position", "ee_pose orientation", "gripper_width"), arrays):
        if not np.all(np.isfinite(a)):
            bad = int(np.argwhere(~np.isfinite(a.reshape(len(a), -1)))[0, 0])
            raise DemoError(f"{where}: {name} is not finite in state {bad}")
    return (*arrays, seqs)


def _advancing(t: np.ndarray, q: np.ndarray, seqs: list, where: str) -> np.ndarray:
    """Indices of the states whose robot time advances (a republished, paused state does not;
    one whose joints moved while its time stood still is a clock that does not run)."""
    keep, last = [], -np.inf
    for i, ti in enumerate(t.tolist()):
        if ti > last:
            keep.append(i)
            last = ti
        elif ti == last and not np.allclose(q[i], q[keep[-1]], rtol=0.0, atol=1e-9):
            raise DemoError(f"{where}: robot time stands at {ti:.3f} s while the joints move (state seq "
                            f"{seqs[i]}): the driver's clock does not run; record with one that does")
        elif ti < last - 1e-9:
            raise DemoError(f"{where}: robot time goes back from {last:.3f} s to {ti:.3f} s at state seq {seqs[i]}: "
                            "the recording spans a driver restart or a scene reset; record one demonstration "
                            "per file")
    return np.array(keep, dtype=int)


def _gripper_from_commands(commands: list, keep: np.ndarray) -> np.ndarray:
    """The command in force at each kept state: each command holds from the state after it."""
    n_all = int(keep[-1]) + 1 if len(keep) else 0
    at = np.full(n_all + 1, np.nan)
    for position, value in commands:
        at[min(position, n_all)] = value       # the last command before a state wins
    at[0] = OPEN if np.isnan(at[0]) else at[0]
    for i in range(1, len(at)):                # hold the last command forward
        if np.isnan(at[i]):
            at[i] = at[i - 1]
    return at[keep]


def _gripper_from_width(width: np.ndarray) -> np.ndarray:
    lo, hi = float(width.min()), float(width.max())
    if hi - lo < MIN_WIDTH_RANGE:
        return np.full(len(width), OPEN)
    close_below, open_above = lo + CLOSE_BELOW * (hi - lo), lo + OPEN_ABOVE * (hi - lo)
    state = CLOSE if width[0] < (lo + hi) / 2 else OPEN
    out = np.empty(len(width))
    for i, w in enumerate(width.tolist()):
        if state == OPEN and w < close_below:
            state = CLOSE
        elif state == CLOSE and w > open_above:
            state = OPEN
        out[i] = state
    return out


def _moving_span(q: np.ndarray, gripper: np.ndarray, where: str) -> tuple[int, int]:
    """First and last frame to keep: one still frame before the first motion and after the last."""
    moved_from_start = (np.abs(q - q[0]).max(axis=1) > STILL_RAD) | (gripper != gripper[0])
    moved_from_end = (np.abs(q - q[-1]).max(axis=1) > STILL_RAD) | (gripper != gripper[-1])
    if not moved_from_start.any():
        raise DemoError(f"{where}: the arm never moved: all {len(q)} states are within {STILL_RAD:g} rad of the "
                        "first and the gripper never changed; guide the arm (or give --script) while recording")
    first = max(int(np.argmax(moved_from_start)) - 1, 0)
    last = min(len(q) - 1 - int(np.argmax(moved_from_end[::-1])) + 1, len(q) - 1)
    return first, last


def _uniform(t, pos, quat, gripper, width, where: str):
    """(dt, and the frames at a fixed step): the median period; resampled where states are missing."""
    steps = np.diff(t)
    dt = float(np.median(steps)) if len(steps) else 1.0
    if len(steps) == 0 or np.abs(steps - dt).max() <= UNEVEN * dt:
        return dt, t, pos, quat, gripper, width
    frames = (t[-1] - t[0]) / dt + 1
    if not frames <= MAX_RESAMPLED * len(t):
        raise DemoError(f"{where}: robot time runs {t[-1] - t[0]:.6g} s over {len(t)} states at a median step of "
                        f"{dt:.6g} s: a clock jump, not missing states")
    grid = t[0] + dt * np.arange(int(np.floor(frames - 1 + 1e-9)) + 1)
    pos = np.stack([np.interp(grid, t, pos[:, k]) for k in range(3)], axis=1)
    aligned = continuous(quat)                 # one hemisphere, so that interpolation takes the short way
    quat = np.stack([np.interp(grid, t, aligned[:, k]) for k in range(4)], axis=1)
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    gripper = gripper[np.searchsorted(t, grid + 1e-9, side="right") - 1]
    return dt, grid, pos, quat, gripper, np.interp(grid, t, width)

"""A Demo from the arrays a reader found: shapes and finiteness checked, orientations made
unit, and the gripper command taken from the action, the fingers or the reader's own column.

The gripper command comes from the sign of the action's last column (> 0 closed, else open);
without actions, from the finger opening; with neither, it is open throughout. When a demo has
both, they must agree (`sign`): "check" refuses a demo whose action and fingers disagree on
more frames than they agree, naming both keys; "invert" flips the action's sign (and still
checks it); "trust" takes the action as it is, unchecked.
"""

import numpy as np

from skills.demo import CLOSE, OPEN, Demo, check_frames
from skills.demo_libero import check_rows as _check_rows
from skills.errors import DemoError

MAX_OPENING = 0.3         # m: finger columns beyond it are not a parallel gripper's opening in metres
MIN_WIDTH_RANGE = 0.002
MIN_GRASP_RANGE = 0.01    # m of finger travel that is a grasp, not fingertips deflected by a push
GRIPPER_SIGNS = ("check", "invert", "trust")
ACTION_WIDTH = 7        # robomimic's and LIBERO's actions: position, rotation, gripper
MIN_AGREEMENT = 0.5   # "check": the action's open/close must match the fingers' on at least this fraction


def build_demo(where, n, pos, quat, qpos, actions, gripper, dt, sign="check", qpos_key="robot0_gripper_qpos",
               actions_key="actions", action_width: int | None = ACTION_WIDTH) -> Demo:
    """`action_width`: the actions' columns (robomimic's and LIBERO's 7, the gripper last), or
    None where a field map chose the columns (lerobot)."""
    check_frames(n, where)     # before the gripper is read from the fingers of no frames
    if quat is not None:                          # made unit by Demo (within 1e-3 of it, else refused)
        _check_rows(quat, 4, "orientations (xyzw)", where, n)
    if gripper is not None:
        if gripper.shape != (n,):
            raise DemoError(f"{where}: gripper must have shape ({n},), got {gripper.shape}")
        _check_finite(gripper, "gripper", where)
        values = set(np.unique(gripper).tolist())
        if not (values <= {-1.0, 1.0} or values <= {0.0, 1.0}):     # finger widths in metres read as closed
            raise DemoError(f"{where}: gripper must hold commands, -1 / +1 or 0 / 1 (open / close); it holds "
                            f"{len(values)} other values, e.g. {sorted(values)[:3]}")
    if actions is not None:
        if (actions.ndim != 2 or actions.shape[0] != n or actions.shape[1] < 1
                or action_width is not None and actions.shape[1] != action_width):
            raise DemoError(f"{where}: {actions_key} must have shape ({n}, {action_width or 'k'}) (the gripper "
                            f"last), got {actions.shape}")
        _check_finite(actions, actions_key, where)
    if qpos is not None:
        if qpos.ndim != 2 or qpos.shape != (n, qpos.shape[1]) or qpos.shape[1] not in (1, 2):
            raise DemoError(f"{where}: {qpos_key} must have shape ({n}, 2) (finger joints) "
                            f"or ({n}, 1) (opening), got {qpos.shape}")
        _check_finite(qpos, qpos_key, where)
    if gripper is not None or actions is not None:
        said, column = (gripper, "gripper") if gripper is not None else (actions[:, -1], f"{actions_key}[:, -1]")
        command = np.where(said > 0, 1.0, -1.0) * (-1.0 if sign == "invert" else 1.0)
        if qpos is not None and sign != "trust":
            _check_gripper_sign(command, qpos, sign, where, qpos_key, column)
    elif qpos is not None:
        command = _command_from_qpos(qpos)
    else:
        command = np.full(n, OPEN)
    grip = np.where(command > 0, CLOSE, OPEN)
    return Demo(positions=pos, orientations=quat, gripper=grip, dt=float(dt), source=where,
                fingers=opening_in_metres(qpos))


def opening_in_metres(qpos: np.ndarray | None) -> np.ndarray | None:
    """The hand's opening, where the finger columns read as metres; None where they do not (a
    dataset's gripper in other units still gives its command, but no width to check a grasp by)."""
    if qpos is None:
        return None
    width = _opening(np.asarray(qpos, dtype=np.float64))
    return width if np.all(np.abs(width) <= MAX_OPENING) else None


def _opening(qpos: np.ndarray) -> np.ndarray:
    """The hand's width: robosuite reports the fingers as (q, -q), franka_ros as (q, q)."""
    return qpos[:, 0] if qpos.shape[1] == 1 else np.abs(qpos[:, 0]) + np.abs(qpos[:, 1])


def _command_from_qpos(qpos: np.ndarray) -> np.ndarray:
    width = _opening(qpos)
    lo, hi = float(width.min()), float(width.max())
    if hi - lo < MIN_WIDTH_RANGE:
        return np.full(len(width), OPEN)
    return np.where(width < (lo + hi) / 2, CLOSE, OPEN)


def _check_gripper_sign(command, qpos, sign, where, qpos_key, column) -> None:
    """Refuse an action gripper column that says closed where the fingers are open, and back.
    Fingers that hardly move say nothing; a lag of a few frames after each toggle is tolerated."""
    fingers = _command_from_qpos(qpos) > 0
    if _opening(qpos).max() - _opening(qpos).min() < MIN_WIDTH_RANGE:
        return
    said = command > 0
    # Each of the fingers' states on its own: a command that never closes agrees with the open
    # frames alone, which are most of a pick-and-place.
    closed_agree = float(np.mean(said[fingers])) if fingers.any() else 1.0
    open_agree = float(np.mean(~said[~fingers])) if (~fingers).any() else 1.0
    travel = float(_opening(qpos).max() - _opening(qpos).min())
    if min(closed_agree, open_agree) >= MIN_AGREEMENT or (
            max(closed_agree, open_agree) >= MIN_AGREEMENT and travel < MIN_GRASP_RANGE):
        return
    flipped = " (after --gripper-sign invert)" if sign == "invert" else ""
    looks = ("the action's gripper sign looks inverted (training would open the hand at the grasp)"
             if max(closed_agree, open_agree) < MIN_AGREEMENT else
             "the action does not follow the fingers (training would not grasp where the demo did)")
    raise DemoError(
        f"{where}: the gripper command in {column}{flipped} (+1 close) disagrees with the finger "
        f"opening {qpos_key}: the action says closed on {int(said.sum())} of {len(said)} frames, the fingers "
        f"are closed on {int(fingers.sum())}; it says closed on {100 * closed_agree:.0f} % of the fingers' closed "
        f"frames and open on {100 * open_agree:.0f} % of their open ones; {looks}. "
        + ("Check the data, or pass --gripper-sign trust to use the action unchecked"
           if sign == "invert" else
           "Pass --gripper-sign invert to flip it (gripper_sign='invert'), or --gripper-sign trust to use it "
           "as it is"))


def _check_finite(a: np.ndarray, key: str, where: str) -> None:
    if not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(a.reshape(len(a), -1)))[0, 0]
        raise DemoError(f"{where}: {key} contain NaN or Inf (first bad frame {int(bad)})")

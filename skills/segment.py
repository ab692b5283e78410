"""Split a demonstration at its gripper events into segments, each ending at its subgoal."""

from dataclasses import dataclass

import numpy as np

from skills.demo import Demo
from skills.errors import InvalidArgument

DEFAULT_MIN_HOLD = 3


@dataclass(frozen=True)
class Segment:
    """Frames start..end (inclusive) of a demo; the subgoal is frame `end`.

    gripper: the command to perform on arrival at the subgoal (-1 open, +1 close), or 0 for the
    final segment when the demo ends without a gripper event there.
    """

    start: int
    end: int
    subgoal: np.ndarray
    orientation: np.ndarray | None
    gripper: float

    @property
    def frames(self) -> int:
        return self.end - self.start + 1


def gripper_events(gripper: np.ndarray, min_hold: int = DEFAULT_MIN_HOLD) -> list[int]:
    """Frames where the gripper command toggles and then holds for at least `min_hold` frames.

    A toggle that flips back sooner is noise: the flicker is ignored and the command before it
    stays in force. The returned frame is the first frame of the new command.
    """
    if min_hold < 1:
        raise InvalidArgument(f"min_hold must be >= 1 frame, got {min_hold}")
    events, state, n = [], gripper[0], len(gripper)
    i = 1
    while i < n:
        if gripper[i] != state:
            run_end = i
            while run_end < n and gripper[run_end] == gripper[i]:
                run_end += 1
            if run_end - i >= min_hold or run_end == n:
                events.append(i)
                state = gripper[i]
            i = run_end
        else:
            i += 1
    return events


def segment(demo: Demo, min_hold: int = DEFAULT_MIN_HOLD) -> list[Segment]:
    """Segments of `demo`: one per gripper event, plus the final one ending at the last frame.

    Subgoal k is the position (and orientation) at the frame of event k; segment k + 1 starts
    there. A demo whose gripper never toggles gives one segment. An event on the last frame
    ends the final segment itself (no empty trailing segment).
    """
    events = gripper_events(demo.gripper, min_hold)
    last = demo.frames - 1
    ends = [e for e in events if e > 0]
    actions = [float(demo.gripper[e]) for e in ends]
    if not ends or ends[-1] != last:
        ends.append(last)
        actions.append(0.0)
    segments, start = [], 0
    for end, action in zip(ends, actions):
        if end - start < 1:
            continue
        q = None if demo.orientations is None else demo.orientations[end].copy()
        segments.append(Segment(start, end, demo.positions[end].copy(), q, action))
        start = end
    return segments


def summary(demo: Demo, segments: list[Segment]) -> str:
    """One line that says what segmentation found, including the no-toggle case."""
    if len(segments) == 1:
        return f"{demo.source}: the gripper never toggles: one segment ending at the last frame"
    return f"{demo.source}: {len(segments)} segments, subgoals at frames {[s.end for s in segments]}"


def held_width(demo: Demo, segments: list[Segment], k: int) -> float | None:
    """The hand's opening while it held what segment k's grasp took (m): the median over the
    second half of the next segment, once the fingers settled on it; None where segment k does
    not close the hand, nothing follows it, or the demo has no finger opening."""
    if demo.fingers is None or segments[k].gripper <= 0 or k + 1 >= len(segments):
        return None
    after = segments[k + 1]
    return max(0.0, float(np.median(demo.fingers[after.start + after.frames // 2:after.end + 1])))

"""Why a robot refuses an invocation, decided before anything starts: each refusal carries the
wire's ErrorReply code (docs/protocol.md) and a message, and the refused goal changes nothing."""

from robots.protocol import messages as m
from service.goal import Goal
from service.limits import Box, outside
from skills.cascade import Cascade
from skills.errors import ArtifactCorrupt, NotFound, SkillError

# The store's errors in the wire's spelling, most specific first (SignatureRefused is an ArtifactCorrupt).
WIRE_CODES = ((NotFound, "NOT_FOUND"), (ArtifactCorrupt, "ARTIFACT_CORRUPT"), (SkillError, "INVALID_ARGUMENT"))


class Refused(Exception):
    """An invocation the robot cannot take; `code` is an ErrorReply code."""

    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code = code


def load_skill(catalog, skill: str, version: int) -> Cascade:
    """The stored cascade, or Refused with the store's reason."""
    try:
        return catalog.load(skill, version)
    except SkillError as e:
        raise Refused(next(code for kind, code in WIRE_CODES if isinstance(e, kind)), str(e)) from None


def check_ready(robot: str, goal: Goal | None, alive: bool, info: m.DriverInfo | None, info_error: str,
                mode: str, silence: str = "", refused_states: str = "") -> None:
    """Refused unless the robot is idle (`goal` None) and its driver alive, described, active and
    heard from (`silence`: why not, "" if it was); `refused_states` says why a driver alive but of
    unknown mode is: its states are refused."""
    if goal is not None:
        raise Refused("INVALID_STATE", f"{robot} is busy with goal {goal.id} ({goal.skill})")
    if not alive:
        raise Refused("DRIVER_UNAVAILABLE", f"no driver for {robot} is alive")
    if info_error:
        raise Refused("INVALID_STATE", f"the driver of {robot} describes itself inconsistently: {info_error}")
    if info is None:
        raise Refused("INVALID_STATE", f"the driver of {robot} has not described itself yet (driver/info): "
                                       "its arm is unknown")
    if silence:
        raise Refused("DRIVER_UNAVAILABLE", f"the driver of {robot} is alive but {silence}")
    if mode != "active":
        because = f": its states are refused ({refused_states})" if mode == "unknown" and refused_states else ""
        raise Refused("INVALID_STATE", f"the driver of {robot} is {mode}, not active{because}")


def check_start(skill: str, cascade: Cascade, start_segment: int) -> None:
    if start_segment >= len(cascade.segments):
        raise Refused("INVALID_ARGUMENT", f"start_segment {start_segment}: {skill} has "
                                          f"{len(cascade.segments)} segments")


def check_reachable(skill: str, cascade: Cascade, start_segment: int, workspace: Box) -> None:
    """Refused if a subgoal the goal would run to lies outside the workspace: commands never carry
    the end effector there, so the goal could only stand at the face until its segment timed out."""
    for k, segment in enumerate(cascade.segments[start_segment:], start_segment):
        if outside(segment.subgoal[:3], workspace):
            where = ", ".join(f"{float(v):.3f}" for v in segment.subgoal[:3])
            raise Refused("INVALID_ARGUMENT", f"{skill}'s subgoal of segment {k} ({where}) m is outside "
                                              f"limits.workspace (low {list(workspace.low)}, high {list(workspace.high)})")


def refused_states(reasons) -> str:
    """The commonest codes of the states a robot refused (a Counter), for a refusal's message."""
    return ", ".join(f"{code} x{n}" for code, n in reasons.most_common(3))

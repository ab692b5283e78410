"""`cascade replay FILE --rerun`: a goal's recorded observations through its skill's executor, offline.

The log holds, per goal, what it ran with (executor/config: skill, version, ExecutorConfig),
every state the driver sent and every decision the executor took on one (executor/trace,
naming the state's seq). Feeding the same states to a fresh executor must give the same
commands bit for bit — the executor is a pure function of its observations — so the first
step that differs points at the bug (or at a skill version that changed under the log).
A log from another release of the executor may differ in the last bits of its arithmetic:
`tolerance` (rad/s) accepts joint velocities that differ by at most that much; segment, phase
and gripper must still be equal.
"""

import math
from dataclasses import dataclass

import msgspec
import numpy as np

from robots.errors import ProtocolError, check_number
from robots.kinematics import ArmModel
from robots.protocol import keys
from robots.protocol import messages as m
from service.catalog import Catalog
from service.executor import Executor, ExecutorConfig, resumed_state
from service.observation import observation
from skills.mcap_file import McapFile, message
from service.logfile import Decisions, is_gap, lost_records
from skills.errors import InvalidArgument, NotFound


@dataclass(frozen=True)
class Divergence:
    step: int
    t: float
    state_seq: int
    logged: dict          # segment, phase, gripper, qdot as recorded
    rerun: dict           # the same, as the executor computes them now


@dataclass(frozen=True)
class RerunReport:
    goal_id: str
    skill: str
    version: int
    steps: int            # decisions compared
    divergence: Divergence | None
    tolerance: float = 0.0
    largest_difference: float = 0.0   # rad/s, over the joint velocities of the matching decisions
    dropped: int = 0      # records the service dropped during the goal: decisions are compared up to the first gap
    log_damage: str = ""  # what the log's reading skipped and where it stopped ("" read whole)
    other_artifact: str = ""   # how the store's version differs from the one the goal ran ("" the same, or not logged)
    cut_at_gap: bool = False   # the decisions were compared up to a gap within the goal (dropped or damaged)

    @property
    def matches(self) -> bool:
        return self.divergence is None


def _decisions(path, goal_id: str | None):
    """The goal's config and its decisions, each (trace, the state it answered or None), up to the
    first gap within the goal (a note of records dropped or damaged, or a damaged stretch the
    reading skipped); the records the service lost at its gaps; the log's damage; whether the
    decisions were cut at a gap."""
    config, decisions, traces, gaps, seen = None, Decisions(), [], [], []     # gaps: (decisions before it, records lost)
    log, skips = McapFile(path), 0
    for record in (message(*r) for r in log.records()):
        if len(log.skipped) > skips:      # a damaged stretch of the file was passed over just now
            skips = len(log.skipped)
            if config is not None:
                gaps.append((len(traces), 0))
        try:
            key = keys.parse(record.topic)
        except ProtocolError:
            continue
        if config is not None and key.robot == config.robot and is_gap(record):
            gaps.append((len(traces), lost_records(record)))    # what follows no longer follows from what came before
        if key.topic == keys.EXECUTOR_CONFIG and config is None:
            candidate = m.decode(record.data, m.GoalConfig)
            seen.append(candidate.goal_id)
            if goal_id in (None, candidate.goal_id):
                config = candidate
        elif (decision := decisions.take(key, record)) is not None:
            traces.append(decision)
    if config is None:
        found = f"goals found: {', '.join(seen)}" if seen else "no goal started in it"
        cut = "; it is still being written" if log.being_written else \
            f"; the log is cut short ({log.damage})" if log.damage else ""
        raise NotFound(f"{path}: no goal {goal_id or ''} recorded in this log ({found}{cut})".replace("  ", " "))
    ours = [(t, state) for t, state in traces if t.goal_id == config.goal_id]
    if not ours:      # else "0 decisions compared: every command matches", of a log cut short
        raise NotFound(f"{path}: goal {config.goal_id} has no decision in this log (it ended before its first "
                       "state, or the log was cut short: `cascade log info` says)")
    last = max(n for n, (t, _) in enumerate(traces) if t.goal_id == config.goal_id)
    gaps = [(at, lost) for at, lost in gaps if at <= last]       # within the goal, not a later one's
    decisions = ours if not gaps else [(t, s) for t, s in traces[:gaps[0][0]] if t.goal_id == config.goal_id]
    return config, decisions, sum(lost for _, lost in gaps), log.damage, bool(gaps)


def _decision(segment, phase, gripper, qdot, abort="") -> dict:
    return {"segment": segment, "phase": phase, "gripper": gripper, "qdot": list(qdot), "abort": abort}


def check_tolerance(tolerance) -> float:
    return check_number(tolerance, "--tolerance (rad/s)", InvalidArgument, low_ok=True)


def _same(logged: dict, now: dict, tolerance: float) -> tuple[bool, float]:
    """Equal decisions (joint velocities within `tolerance`), and their largest qdot difference.
    With a tolerance (a log of another release) an abort is compared by its code: the words
    after it may have changed between releases."""
    if len(logged["qdot"]) != len(now["qdot"]):
        return False, math.inf
    difference = max((abs(a - b) for a, b in zip(logged["qdot"], now["qdot"])), default=0.0)
    same = all(logged[k] == now[k] for k in ("segment", "phase", "gripper"))
    aborts = (logged["abort"], now["abort"]) if tolerance == 0 else (_code(logged["abort"]), _code(now["abort"]))
    return same and aborts[0] == aborts[1] and difference <= tolerance, difference


def _code(abort: str) -> str:
    return abort.split(":", 1)[0]


def logged_settings(executor: dict) -> dict:
    """The ExecutorConfig a goal ran with, as its GoalConfig logged it. A log written before the
    executor had the contact test (service/contact.py) has no `contact` key: that executor
    switched at eps alone, so it is rerun with the test off, not with today's default."""
    return executor if "contact" in executor else dict(executor, contact={"radius_factor": 0.0})


def rerun(path, store, goal_id: str | None = None, tolerance: float = 0.0) -> RerunReport:
    tolerance = check_tolerance(tolerance)
    config, decisions, dropped, damage, cut = _decisions(path, goal_id)
    cascade = Catalog(store).load(config.skill, config.version)
    other = other_artifact(config, cascade)
    # The arm the goal ran on, from the driver's description the service logged with it.
    model = ArmModel.of(config.driver) if config.driver is not None else ArmModel.panda()
    executor = Executor(cascade, model, msgspec.convert(logged_settings(config.executor), ExecutorConfig))
    if config.start_segment:
        executor.state = resumed_state(cascade, config.start_segment)
    largest = 0.0
    for n, (trace, state) in enumerate(decisions):
        logged = _decision(trace.segment, trace.phase, trace.gripper, trace.qdot, trace.abort)
        if state is None:
            return RerunReport(config.goal_id, config.skill, config.version, n,
                               Divergence(n, trace.t, trace.state_seq, logged, {"missing": "state not in the log"}),
                               dropped=dropped, log_damage=damage, other_artifact=other, cut_at_gap=cut)
        command = executor.step(observation(state))
        now = _decision(command.segment, command.phase, command.gripper, command.qdot.tolist(), command.abort)
        same, difference = _same(logged, now, tolerance)
        if not same:
            return RerunReport(config.goal_id, config.skill, config.version, n + 1,
                               Divergence(n, state.t, state.seq, logged, now), tolerance, largest, dropped, damage,
                               other, cut)
        largest = max(largest, difference)
    return RerunReport(config.goal_id, config.skill, config.version, len(decisions), None, tolerance, largest,
                       dropped, damage, other, cut)


def other_artifact(config: m.GoalConfig, cascade) -> str:
    """How the stored version differs from the artifact the goal ran ("" if it does not, or if
    the log does not say): retrained after the store was emptied, restored from elsewhere, or
    another store given on purpose."""
    ran, stored = config.manifest_sha256, cascade.manifest.get("manifest_sha256", "")
    return f"manifest {stored[:12]}, the log's {ran[:12]}" if ran and ran != stored else ""


def describe(report: RerunReport) -> str:
    return "\n".join([_verdict(report), *_notes(report)])


def _notes(report: RerunReport) -> list[str]:
    """What the verdict does not cover: decisions past a gap, a log read short of its end, a
    store whose version is not the artifact the goal ran (a divergence is then no fault of the code)."""
    notes = []
    if report.other_artifact:
        notes.append(f"note: the store's {report.skill} v{report.version} is another artifact than the one the "
                     f"goal ran ({report.other_artifact}): retrained or copied since, a divergence is expected")
    if report.dropped:
        notes.append(f"note: the service dropped {report.dropped} records of this goal (its log writer was "
                     f"behind); only the {report.steps} decisions before the first gap were compared")
    elif report.cut_at_gap:
        notes.append(f"note: records of this goal are missing (a damaged log, or a copy `cascade log recover` "
                     f"made of one); only the {report.steps} decisions before the first gap were compared")
    if report.log_damage:
        notes.append(f"note: the log is cut short or damaged ({report.log_damage})")
    return notes


def _verdict(report: RerunReport) -> str:
    head = f"goal {report.goal_id}: {report.skill} v{report.version}, {report.steps} decisions compared"
    if report.matches and report.tolerance == 0:
        return f"{head}: every command matches the log"
    if report.matches:
        return (f"{head}: every command matches the log within {report.tolerance:g} rad/s "
                f"(largest difference {report.largest_difference:.3g} rad/s)")
    d = report.divergence
    lines = [f"{head}: first divergence at decision {d.step} (t = {d.t:.3f} s, state seq {d.state_seq})"]
    for name, decision in (("logged", d.logged), ("rerun", d.rerun)):
        shown = {k: (np.round(v, 6).tolist() if k == "qdot" else v) for k, v in decision.items()}
        lines.append(f"  {name:6s} {shown}")
    return "\n".join(lines)

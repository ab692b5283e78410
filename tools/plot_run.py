"""`cascade plot LOG.mcap`: one goal of a session log as PNGs, to see what a run did.

path.png     the executor's filtered estimate of the end effector (what it switched on), the
             measured positions faint beside it, the subgoals, and the demo when the skill is
             in `--store`; xy / xz / yz.
signals.png  against robot time: the estimate per axis with the current subgoal's coordinate,
             the distance to the current subgoal, the segment and phase, the gripper command
             and the measured finger width.

Both are titled with the goal's outcome as the log last recorded it (", aborted: <reason>"), so
the plot of a failed run says how it ended. Without `--store` (or with a store whose version is
not the artifact the goal ran) the subgoals shown are where the executor found each one reached (its estimate at the first gripping or done tick of the segment).
"""

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from robots.errors import ProtocolError
from robots.protocol import keys
from robots.protocol import messages as m
from robots.protocol.description import ee_pose_of
from service.logfile import Decisions, GoalInfo, info, note_goal, read_messages
from service.catalog import Catalog
from service.rerun import other_artifact
from skills.cascade import Cascade
from skills.errors import NotFound
from skills.mcap_file import being_written
from tools.plots import AXES, DEMO, ROLLOUT, SUBGOAL, _save, new_figure, plot_paths, suptitle

PHASES = ("moving", "gripping", "done")


@dataclass
class GoalRun:
    config: m.GoalConfig
    t: list = field(default_factory=list)
    estimate: list = field(default_factory=list)
    measured: list = field(default_factory=list)
    width: list = field(default_factory=list)
    segment: list = field(default_factory=list)
    phase: list = field(default_factory=list)
    gripper: list = field(default_factory=list)
    status: GoalInfo | None = None     # the goal's last status in the log
    being_written: bool = False        # its writer still has the log open: no end yet is no loss


def read_goal(log: Path, goal_id: str | None = None) -> GoalRun:
    """The (first, or `goal_id`'s) goal of a session log, tick by tick."""
    runs, decisions, goals = {}, Decisions(), {}
    for record in read_messages(log):
        note_goal(goals, record)
        try:
            key = keys.parse(record.topic)
        except ProtocolError:
            continue
        if key.topic == keys.EXECUTOR_CONFIG:
            config = m.decode(record.data, m.GoalConfig)
            runs.setdefault(config.goal_id, GoalRun(config))
        elif (decision := decisions.take(key, record)) is not None:
            trace, state = decision
            run = runs.get(trace.goal_id)
            if run is None or state is None:
                continue
            run.t.append(trace.t)
            run.estimate.append(trace.estimate)
            run.measured.append(ee_pose_of(state)[0])
            run.width.append(state.gripper_width)
            run.segment.append(trace.segment)
            run.phase.append(trace.phase)
            run.gripper.append(trace.gripper)
    chosen = runs.get(goal_id) if goal_id else next((r for r in runs.values() if r.t), None)
    if chosen is None or not chosen.t:
        found = ", ".join(runs) or "none"
        raise NotFound(f"{log}: no executed goal {goal_id or ''} in this log (goals found: {found})".replace("  ", " "))
    chosen.status = goals.get((chosen.config.robot, chosen.config.goal_id))
    chosen.being_written = being_written(log)
    return chosen


def _subgoals(run: GoalRun, cascade: Cascade | None) -> np.ndarray:
    if cascade is not None:
        return np.array([s.subgoal for s in cascade.segments])
    reached = {}
    for k, phase, x in zip(run.segment, run.phase, run.estimate):
        if phase in ("gripping", "done"):
            reached.setdefault(k, x)
    return np.array([reached[k] for k in sorted(reached)]) if reached else np.zeros((0, 3))


def plot_run(log: Path, out: Path, store: Path | None = None, goal_id: str | None = None) -> tuple[list[Path], str]:
    """The PNGs, and a note when the store's version is not the artifact the goal ran: its demo
    and subgoals would be another skill's, so the plots are drawn as without `--store`."""
    run = read_goal(log, goal_id)
    c = run.config
    cascade, note = Catalog(store).load(c.skill, c.version) if store is not None else None, ""
    if cascade is not None and other_artifact(c, cascade):
        note = (f"note: the store's {c.skill} v{c.version} is another artifact than the one the goal ran "
                f"({other_artifact(c, cascade)}): plotted without its demo and subgoals")
        cascade = None
    subgoals = _subgoals(run, cascade)
    estimate, measured = np.array(run.estimate), np.array(run.measured)
    demo = cascade.demo_positions if cascade is not None else None
    title = f"{c.robot}: {c.skill} v{c.version}, goal {c.goal_id}{_described(run.status, run.being_written)}"
    path = plot_paths(demo, [estimate], subgoals, f"{title}: executed (filtered estimate)", out / "path.png",
                      label="executed (estimate)", faint=measured)
    return [path, _plot_signals(run, estimate, subgoals if cascade is not None else None, title, out / "signals.png")], note


def outcome(log: Path, goal_id: str) -> str:
    """", aborted: <reason>" (the last status the log holds for the goal), so a failed run says so."""
    log_info = info(log)
    return _described(next((g for g in log_info.goals if g.goal_id == goal_id), None), log_info.being_written)


def _described(goal: GoalInfo | None, being_written: bool) -> str:
    return f", {goal.outcome(being_written)}" if goal is not None else ""


def _plot_signals(run: GoalRun, estimate: np.ndarray, subgoals, title: str, file: Path) -> Path:
    t, segment = np.array(run.t), np.array(run.segment)
    fig = new_figure(1, size=9.0)
    fig.set_size_inches(10, 9)
    rows = 4
    ax = fig.add_subplot(rows, 1, 1)
    for i, colour in zip(range(3), ("tab:red", "tab:green", "tab:blue")):
        ax.plot(t, estimate[:, i], color=colour, lw=1.2, label=f"{AXES[i]} estimate")
        if subgoals is not None:
            ax.step(t, subgoals[np.minimum(segment, len(subgoals) - 1), i], where="post", color=colour, ls="--",
                    lw=0.8, label=f"{AXES[i]} subgoal")
    ax.set_ylabel("position (m)")
    ax.legend(fontsize=7, ncol=2, loc="best")
    ax = fig.add_subplot(rows, 1, 2)
    if subgoals is not None:
        target = subgoals[np.minimum(segment, len(subgoals) - 1)]
        ax.plot(t, 1e3 * np.linalg.norm(estimate - target, axis=1), color=ROLLOUT)
        ax.set_ylabel("to subgoal (mm)")
    else:
        ax.plot(t, 1e3 * np.linalg.norm(np.diff(estimate, axis=0, prepend=estimate[:1]), axis=1), color=ROLLOUT)
        ax.set_ylabel("step (mm)")
    ax = fig.add_subplot(rows, 1, 3)
    ax.step(t, segment, where="post", color=SUBGOAL, label="segment (from 0)")
    ax.step(t, [PHASES.index(p) * 0.25 - 0.75 if p in PHASES else -0.75 for p in run.phase], where="post",
            color=DEMO, label="phase: moving -0.75, gripping -0.5, done -0.25")
    ax.set_ylabel("segment / phase")
    ax.legend(fontsize=7, loc="best")
    ax = fig.add_subplot(rows, 1, 4)
    ax.step(t, run.gripper, where="post", color=SUBGOAL, label="gripper command (+1 close)")
    ax2 = ax.twinx()
    width = 1e3 * np.array(run.width)
    ax2.plot(t, width, color=DEMO, label="finger width (mm)")
    ax2.set_ylim(0.0, 1.1 * max(float(width.max()), 1.0))   # from closed: a steady hand looks steady
    ax.set_ylabel("command")
    ax2.set_ylabel("width (mm)")
    ax.set_xlabel("robot time (s)")
    ax.legend(fontsize=7, loc="upper left")
    ax2.legend(fontsize=7, loc="upper right")
    for a in fig.axes:
        a.grid(alpha=0.3)
    suptitle(fig, title)
    fig.tight_layout()
    return _save(fig, file)

"""The evaluation's table, in the layout of the paper's Table 1, and its rollout plots.

One block per condition; a row per method; per task the success rate of each subgoal and of
the whole task, as mean ± std over training seeds (each seed's rate over its episodes), and
the average of the task totals over the tasks.
"""

from pathlib import Path

import numpy as np

from tools.plots import plot_paths


def _rate(episodes, seed, pick) -> float:
    mine = [pick(e) for e in episodes if e.seed == seed]
    return float(np.mean(mine)) if mine else float("nan")


def _cell(episodes, seeds, pick) -> tuple[float, float]:
    rates = [_rate(episodes, s, pick) for s in seeds]
    return 100 * float(np.mean(rates)), 100 * float(np.std(rates))


def table(episodes: list, cfg) -> str:
    seeds = sorted({e.seed for e in episodes})
    lines = []
    for condition in cfg.conditions:
        header = ["method"]
        for task in cfg.tasks:
            k = _subgoals(episodes, task)
            header += [f"{task} sg{i + 1}" for i in range(k)] + [f"{task} total"]
        header.append("avg total")
        lines += [f"### {condition}", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for method in cfg.methods:
            row, totals = [method], []
            for task in cfg.tasks:
                mine = [e for e in episodes if (e.task, e.method, e.condition) == (task, method, condition)]
                for i in range(_subgoals(episodes, task)):
                    row.append("{:.0f} ± {:.0f}".format(*_cell(mine, seeds, lambda e, i=i: e.subgoal_success[i])))
                mean, std = _cell(mine, seeds, lambda e: e.task_success)
                totals.append(mean)
                row.append(f"**{mean:.0f} ± {std:.0f}**")
            row.append(f"{np.mean(totals):.0f}")
            lines.append("| " + " | ".join(row) + " |")
        lines.append("")
    lines.append(f"Success in %, mean ± std over {len(seeds)} training seeds of the rate over "
                 f"{cfg.episodes} episodes (deterministic: 1 episode, since noise-free episodes are identical); "
                 "max 1000 control steps per subgoal; a timed-out subgoal resets the scene to the demo's "
                 "state there, and the task then counts as failed.")
    return "\n".join(lines)


def _subgoals(episodes, task) -> int:
    return max(len(e.subgoal_success) for e in episodes if e.task == task)


def plot_episodes(episodes: list, demos: dict, subgoals: dict, out: Path) -> list[Path]:
    """Per task, method and condition: the demo vs the seed-0 episodes' end-effector paths."""
    files = []
    for (task, method, condition) in sorted({(e.task, e.method, e.condition) for e in episodes}):
        paths = [np.array(e.path) for e in episodes
                 if (e.task, e.method, e.condition, e.seed) == (task, method, condition, 0)]
        title = f"{task}: {method}, {condition} ({len(paths)} episodes, seed 0)"
        files.append(plot_paths(demos[task], paths, subgoals[task], title,
                                out / "plots" / f"{task}_{method}_{condition}.png"))
    return files

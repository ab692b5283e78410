"""The evaluation's table, in the layout of the paper's Table 1, and its rollout plots.

One block per condition; a row per method; per task the success rate of each subgoal and of
the whole task, as mean ± std over (training seed, demo seed) pairs (each pair's rate over its
episodes), and the average of the task totals over the tasks. With more than one demo seed, a
second table gives the task success of every scene (task, demo seed), so failing scenes show.
"""

from pathlib import Path

import numpy as np

from tools.conditions import CONDITIONS
from tools.plots import plot_paths


def _rate(episodes, pair, pick) -> float:
    mine = [pick(e) for e in episodes if (e.seed, e.demo_seed) == pair]
    return float(np.mean(mine)) if mine else float("nan")


def _cell(episodes, pairs, pick) -> tuple[float, float]:
    rates = [_rate(episodes, pair, pick) for pair in pairs]
    return 100 * float(np.mean(rates)), 100 * float(np.std(rates))


def _task_success(e) -> bool:
    return e.task_success


def table(episodes: list, cfg) -> str:
    pairs = sorted({(e.seed, e.demo_seed) for e in episodes})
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
                    row.append("{:.0f} ± {:.0f}".format(*_cell(mine, pairs, lambda e, i=i: e.subgoal_success[i])))
                mean, std = _cell(mine, pairs, _task_success)
                totals.append(mean)
                row.append(f"**{mean:.0f} ± {std:.0f}**")
            row.append(f"{np.mean(totals):.0f}")
            lines.append("| " + " | ".join(row) + " |")
        lines.append("")
    lines.append(_footnote(cfg, pairs))
    lines += _contact_note(episodes, cfg)
    demo_seeds = sorted({e.demo_seed for e in episodes})
    if len(demo_seeds) > 1:
        lines += ["", *_by_scene(episodes, cfg, demo_seeds)]
    return "\n".join(lines)


def _footnote(cfg, pairs) -> str:
    seeds = sorted({s for s, _ in pairs})
    demo_seeds = sorted({d for _, d in pairs})
    single = [c for c in cfg.conditions if not CONDITIONS[c].random]
    one_episode = f" ({', '.join(single)}: 1, since its episodes are identical)" if single else ""
    return (f"Success in %, mean ± std (population) over {_count(len(pairs), '(training seed, demo seed) pair')} "
            f"({_count(len(seeds), 'training seed')} x {_count(len(demo_seeds), 'demo seed')}: "
            f"{seed_list(demo_seeds)}) of each pair's success rate over its episodes, {cfg.episodes} per "
            f"pair and condition{one_episode}; avg total: the mean of the task totals; max 1000 control "
            "steps per subgoal; a timed-out subgoal resets the scene to the demo's state there, and the "
            "task then counts as failed.")


def _contact_note(episodes, cfg) -> list[str]:
    """How many of the subgoals reached were reached by the contact test (service/contact.py) and
    not within eps, per method and condition, where any were: these count as reached."""
    counts = []
    for method in cfg.methods:
        for condition in cfg.conditions:
            mine = [e for e in episodes if (e.method, e.condition) == (method, condition)]
            reached = sum(sum(e.subgoal_success) for e in mine)
            by_contact = sum(sum(ok and c for ok, c in zip(e.subgoal_success, e.subgoal_contact)) for e in mine)
            if by_contact:
                counts.append(f"{method} {condition} {by_contact:,} of {reached:,}")
    if not counts:
        return []
    return ["", "Subgoals reached by contact (the hand held back near a gripper subgoal, "
            "service/contact.py) rather than within eps, of those reached: " + "; ".join(counts) + "."]


def _by_scene(episodes, cfg, demo_seeds) -> list[str]:
    """Task success per scene: a row per (task, method, condition), a column per demo seed."""
    lines = ["### task success by demo seed", "",
             "| task | method | condition | " + " | ".join(f"d{d}" for d in demo_seeds) + " |",
             "|" + "---|" * (3 + len(demo_seeds))]
    for task in cfg.tasks:
        for method in cfg.methods:
            for condition in cfg.conditions:
                row = [task, method, condition]
                for d in demo_seeds:
                    mine = [e for e in episodes if (e.task, e.method, e.condition, e.demo_seed)
                            == (task, method, condition, d)]
                    pairs = sorted({(e.seed, d) for e in mine})
                    row.append(f"{_cell(mine, pairs, _task_success)[0]:.0f}" if mine else "-")
                lines.append("| " + " | ".join(row) + " |")
    lines += ["", "Task success in % of each scene (task, demo seed dN), mean over its training seeds of "
              "the rate over their episodes; the table above averages these scenes."]
    return lines


def seed_list(seeds: list[int]) -> str:
    """Sorted seeds with their runs collapsed: [0, 1, 2, 5] -> '0-2, 5'."""
    runs = []
    for s in seeds:
        if runs and s == runs[-1][1] + 1:
            runs[-1][1] = s
        else:
            runs.append([s, s])
    return ", ".join(str(a) if a == b else f"{a}-{b}" for a, b in runs)


def _count(n: int, what: str) -> str:
    return f"{n} {what}" + ("" if n == 1 else "s")


def _subgoals(episodes, task) -> int:
    return max(len(e.subgoal_success) for e in episodes if e.task == task)


def plot_episodes(episodes: list, demos: dict, subgoals: dict, out: Path, demo_seed: int = 0) -> list[Path]:
    """Per task, method and condition: the demo of scene (task, `demo_seed`) vs the end-effector
    paths of its training-seed-0 episodes and that cascade's subgoals (`subgoals[task, method,
    demo seed]`: a split segment adds one); one plot each, however many scenes were evaluated."""
    files = []
    for (task, method, condition) in sorted({(e.task, e.method, e.condition) for e in episodes}):
        paths = [np.array(e.path) for e in episodes
                 if (e.task, e.method, e.condition, e.seed, e.demo_seed) == (task, method, condition, 0, demo_seed)]
        title = f"{task}: {method}, {condition} ({len(paths)} episodes, seed 0, demo seed {demo_seed})"
        files.append(plot_paths(demos[task, demo_seed], paths, subgoals[task, method, demo_seed], title,
                                out / "plots" / f"{task}_{method}_{condition}.png"))
    return files

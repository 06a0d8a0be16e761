"""Table 1 at equal budgets and its learning curves, from the plan (`silo.experiments.plans.table1`).

`table` writes each task x meta cell from the runs recorded for its seeds (`records.find_run`):
mean success (coverage), the success min-max, recorded/planned seeds, "not run" for none, the
paper's figure beside, the task's one budget in its column head. `curves` draws held-out success
against env steps per task, each meta policy's mean and min-max band over seeds, the paper's
figure dashed: from the sweep's runs where any is recorded, else from the earlier recorded runs
(`results_common.EARLIER_RUNS`); `curves_text` says which, per line.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import matplotlib.pyplot as plt
from results_common import (
    COLORS,
    EARLIER_RUNS,
    METAS,
    PAPER,
    PAPER_TEXT,
    STEPS_K,
    TASK_TITLES,
    TASKS,
    budget,
    final_text,
    fmt_steps,
    group_command,
    plot_band,
    summary_of,
)

from silo.experiments.plans import Sweep
from silo.experiments.summary import GroupSummary, RunRecord, mean_curve, read_run

MARK = ("<!-- table1-sweep -->", "<!-- /table1-sweep -->")
CURVES_MARK = ("<!-- curves -->", "<!-- /curves -->")


def summaries(results: Path, sweep: Sweep) -> dict[tuple[str, str], GroupSummary]:
    """(task, meta) -> the recorded runs of that cell's seeds."""
    out = {}
    for task in TASKS:
        for meta, _label in METAS:
            out[(task, meta)] = summary_of(results, sweep.group(f"{task}/{meta}"))
    return out


def paper_text(task: str, meta: str) -> str:
    p = PAPER.get((task, meta))
    return PAPER_TEXT.get((task, meta)) or (f"{p[0]:.2f} ({p[1]:.3f})" if p else "-")


def filled(cells: dict[tuple[str, str], GroupSummary]) -> bool:
    """Whether every cell has a recorded run for each of its seeds."""
    return all(s.recorded == s.planned for s in cells.values())


def table(results: Path, sweep: Sweep) -> str:
    """The markdown table and its re-create commands."""
    cells = summaries(results, sweep)
    steps = {task: sweep.group(f"{task}/learned").cells[0].steps for task in TASKS}
    head = "| | " + " | ".join(f"{TASK_TITLES[t]}, {fmt_steps(steps[t])} env steps | (paper)" for t in TASKS) + " |"
    lines = [head, "|---" * (1 + 2 * len(TASKS)) + "|"]
    for meta, label in METAS:
        row = [label]
        for task in TASKS:
            row += [final_text(cells[(task, meta)]), paper_text(task, meta)]
        lines.append("| " + " | ".join(row) + " |")
    recreate = "Re-create every cell with `make table1` (missing demo files are made first), or one cell:"
    commands = ["", recreate, "", "```bash"]
    for task in TASKS:
        commands.append(f"# {TASK_TITLES[task]}, {fmt_steps(steps[task])} env steps")
        commands += [group_command(sweep.group(f"{task}/{meta}")) for meta, _ in METAS]
    return "\n".join([*lines, *commands, "```"])


@dataclass(frozen=True)
class Line:
    """One meta policy's runs on a task's curve, and where they come from."""

    meta: str
    runs: tuple[RunRecord, ...]
    source: str


def curve_lines(results: Path, sweep: Sweep, task: str) -> list[Line]:
    """Each meta policy's runs for `task`'s curve: the sweep's recorded ones, else the earlier."""
    lines = []
    for meta, _label in METAS:
        planned = summary_of(results, sweep.group(f"{task}/{meta}"))
        if planned.runs:
            lines.append(Line(meta, planned.runs, f"the sweep's runs, {planned.recorded}/{planned.planned} seeds"))
            continue
        earlier = tuple(read_run(results / task / name) for name in EARLIER_RUNS.get((task, meta), ()))
        if earlier:
            seeds = f"{len(earlier)} seed" + ("s" if len(earlier) > 1 else "")
            steps = budget([r.env_steps for r in earlier])
            lines.append(Line(meta, earlier, f"earlier runs, {seeds}, {steps}"))
    return lines


def draw_curve(task: str, lines: list[Line], budget_steps: int, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    for line in lines:
        label = dict(METAS)[line.meta]
        color = COLORS[line.meta]
        plot_band(ax, mean_curve(line.runs), f"{label} ({len(line.runs)})", color)
        paper = PAPER.get((task, line.meta))
        if paper is not None:
            ax.axhline(paper[0], color=color, ls="--", lw=0.8)
    ax.axvline(budget_steps, color="0.5", lw=0.6, ls=":")
    ax.set_xlabel("environment steps")
    ax.xaxis.set_major_formatter(STEPS_K)
    ax.set_ylabel("held-out success rate")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(f"{TASK_TITLES[task]} (dashed: paper; dotted: {fmt_steps(budget_steps)} budget)", fontsize=9)
    ax.legend(fontsize=7, title="meta (seeds)", title_fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def curves(results: Path, sweep: Sweep, out: Path) -> list[str]:
    """Draw `out/curve-<task>.png` for each task with runs; the names written."""
    written = []
    for task in TASKS:
        lines = curve_lines(results, sweep, task)
        if lines:
            path = out / f"curve-{task}.png"
            draw_curve(task, lines, sweep.group(f"{task}/learned").cells[0].steps, path)
            written.append(path.name)
    return written


def curves_text(results: Path, sweep: Sweep) -> str:
    """The curves' images and, under each, where each line's runs come from."""
    parts = [
        "Held-out success against env steps (the periodic evaluations on the first 20 held-out demos, the last "
        "point all of them): each meta policy's mean over seeds, the band its min-max, the paper's Table 1 "
        "figure dashed in the same colour, the task's Table 1 budget dotted; where seeds differ in length, the "
        "mean is over those that reached the step. Lines come from the equal-budget "
        "sweep's runs where any is recorded, otherwise from the earlier runs of the mixed-budget table.",
    ]
    for task in TASKS:
        lines = curve_lines(results, sweep, task)
        if not lines:
            continue
        where = "; ".join(f"{dict(METAS)[ln.meta]}: {ln.source}" for ln in lines)
        parts += [f"![{TASK_TITLES[task]}](img/curve-{task}.png)", f"{TASK_TITLES[task]}: {where}."]
    return "\n\n".join(parts)

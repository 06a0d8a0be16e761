"""The paper's two ablations (Sec. 4.4, Fig. 5), from the plan (`silo.experiments.plans.ablations`).

Meta window: held-out success against env steps of the `window/*` groups (mean and min-max band
over seeds) and a table of their final figures and of the env steps at which the periodic
evaluations first reached `LEVELS`. Demo count: final success and coverage against the number of
training demonstrations of the `demos/<N>` groups (mean and min-max over the recorded seeds; a
count with no recorded run has no point and reads "not run"), the paper's 0.87 at 10 marked.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
from results_common import (
    STEPS_K,
    final_text,
    fmt_range,
    fmt_steps,
    group_command,
    legend_or_note,
    plot_band,
    seeds_text,
    summary_of,
)

from silo.experiments.plans import DEMO_COUNT_POOL, Group, Sweep
from silo.experiments.summary import GroupSummary, mean_curve, spread, steps_to

MARK = ("<!-- ablations -->", "<!-- /ablations -->")
LEVELS = (0.5, 0.8)
PAPER_DEMOS = (10, 0.87)
"""The paper's Obstacle push success with 10 training demonstrations (Sec. 4.4)."""
WINDOW_COLORS = ("C2", "C3", "C4")


def window_groups(sweep: Sweep) -> list[Group]:
    return [g for g in sweep.groups if g.key.startswith("window/")]


def demo_groups(sweep: Sweep) -> list[tuple[int, Group]]:
    """(training demos, group) of the demo-count ablation, by count."""
    return sorted((int(g.key.split("/", 1)[1]), g) for g in sweep.groups if g.key.startswith("demos/"))


def reach_text(summary: GroupSummary, level: float) -> str:
    """`17K (15-20K), 3/3`: env steps to `level`, mean (min-max) over the seeds that reached it,
    reached/recorded; `not reached (0/3)`; `not run`."""
    if not summary.runs:
        return "not run"
    hits = [s for s in (steps_to(r.rows, level) for r in summary.runs) if s is not None]
    reached = f"{len(hits)}/{summary.recorded}"
    s = spread(hits)
    if s is None:
        return f"not reached ({reached})"
    low, high = fmt_steps(s.low), fmt_steps(s.high)
    return f"{fmt_steps(s.mean)}, {reached}" if low == high else f"{fmt_steps(s.mean)} ({low}-{high}), {reached}"


def eval_every_text(summaries: list[GroupSummary]) -> str:
    """`every 10K env steps`: the periodic evaluations' spacing in the recorded runs."""
    every = sorted({r.eval_every for s in summaries for r in s.runs})
    return "every " + " or ".join(fmt_steps(e) for e in every) + " env steps" if every else "periodic"


def window_table(results: Path, sweep: Sweep) -> str:
    groups = window_groups(sweep)
    summaries = [summary_of(results, g) for g in groups]
    head = ["setting", "task", "env steps", "final: success (coverage), success min-max, seeds"]
    head += [f"env steps to {lv:g}" for lv in LEVELS]
    lines = ["| " + " | ".join(head) + " |", "|---" * len(head) + "|"]
    for group, summary in zip(groups, summaries, strict=True):
        cell = group.cells[0]
        row = [group.label, f"`{cell.task}`", fmt_steps(cell.steps), final_text(summary)]
        row += [reach_text(summary, lv) for lv in LEVELS]
        lines.append("| " + " | ".join(row) + " |")
    lines += [
        "",
        f"Env steps to a level: the first periodic evaluation ({eval_every_text(summaries)}, the first 20 "
        "held-out demos) at or above it, mean (min-max) over the seeds that reached it, and how many did; "
        "the evaluations' spacing bounds how finely two settings can be told apart.",
    ]
    return "\n".join(lines)


def demos_table(results: Path, sweep: Sweep) -> str:
    head = ["training demos", "final: success (coverage), success min-max, seeds", "coverage min-max"]
    lines = ["| " + " | ".join(head) + " |", "|---" * len(head) + "|"]
    for count, group in demo_groups(sweep):
        summary = summary_of(results, group)
        cov = summary.coverage
        lines.append(f"| {count} | {final_text(summary)} | {fmt_range(cov) if cov else '-'} |")
    return "\n".join(lines)


def commands(sweep: Sweep, groups: list[Group]) -> list[str]:
    return ["```bash", *(group_command(g) for g in groups), "```"]


def text(results: Path, sweep: Sweep) -> str:
    """The section between `MARK`: both ablations' text, tables, figures and commands."""
    window = window_groups(sweep)
    counts = demo_groups(sweep)
    push_steps = counts[0][1].cells[0].steps
    parts = [
        "### Meta window",
        "The paper: Pick-and-place with the Sawyer's reach reduced, so that 5-9 consecutive demonstration "
        "frames must be skipped (1-4 with the default reach), trained with a window of 10: training curves "
        "similar to window 5 on the default reach, shifted right by about 2K env steps. Here the reduced reach "
        "is `pick-and-place-short-reach` (`silo/PickAndPlaceShortReach-v1`, the same demonstrations): the "
        "arm reaches |y| <= 0.06 m instead of 0.10 m, which puts 5-8 consecutive frames of each demonstration "
        "out of reach. Window 5 on the default reach is Table 1's meta-policy Pick-and-place cell; window 5 "
        "on the reduced reach is a window too small to step over 5 unreachable frames.",
        window_table(results, sweep),
        "![meta window ablation](img/ablation-window.png)",
        "Re-create every cell of both ablations with `make ablations` (missing demo files are made first), "
        "or one setting:",
        "\n".join(commands(sweep, window)),
        "### Training demonstrations",
        "The paper: Obstacle push's meta policy trained on 10 to 100 demonstrations, 0.87 success with 10 and "
        "marginal differences between counts. Here: the first N demonstrations of a 100-demonstration pool "
        f"(`{DEMO_COUNT_POOL}`, generator seed 0; its first 20 are the default training split, so the "
        f"20-demo setting is Table 1's meta-policy Obstacle push cell), {fmt_steps(push_steps)} env steps each, "
        "evaluated on the same 100 held-out demonstrations.",
        demos_table(results, sweep),
        "![demo count ablation](img/ablation-demos.png)",
        "\n".join(commands(sweep, [g for _, g in counts])),
    ]
    return "\n\n".join(parts)


def draw_window(results: Path, sweep: Sweep, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(6, 3.8))
    for color, group in zip(WINDOW_COLORS, window_groups(sweep), strict=False):
        summary = summary_of(results, group)
        if summary.runs:
            plot_band(ax, mean_curve(summary.runs), f"{group.label} ({seeds_text(summary)})", color)
    ax.set_xlabel("environment steps")
    ax.xaxis.set_major_formatter(STEPS_K)
    ax.set_ylabel("held-out success rate")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title("Pick-and-place: meta window and reach (mean, min-max band)", fontsize=9)
    legend_or_note(ax)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def draw_demos(results: Path, sweep: Sweep, path: Path) -> None:
    counts = demo_groups(sweep)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.5))
    for ax, key in zip(axes, ("success", "coverage"), strict=True):
        xs, mean, low, high = [], [], [], []
        for count, group in counts:
            s = getattr(summary_of(results, group), key)
            if s is not None:
                xs.append(count)
                mean.append(s.mean)
                low.append(s.mean - s.low)
                high.append(s.high - s.mean)
        if xs:
            ax.errorbar(xs, mean, yerr=[low, high], fmt="o-", color="C2", capsize=3, label="ours (mean, min-max)")
        else:
            ax.text(0.5, 0.5, "no run recorded yet", ha="center", va="center", transform=ax.transAxes, color="0.4")
        if key == "success":
            ax.plot(*PAPER_DEMOS, "k*", ms=10, label=f"paper, {PAPER_DEMOS[0]} demos")
        ax.set_xticks([c for c, _ in counts])
        ax.set_xlim(0, counts[-1][0] + 5)
        ax.set_xlabel("training demonstrations")
        ax.set_ylabel(f"held-out {key}")
        ax.set_ylim(-0.02, 1.02)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.suptitle("Obstacle push: number of training demonstrations", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def figures(results: Path, sweep: Sweep, out: Path) -> list[str]:
    """Draw both ablations' figures into `out`; the names written."""
    draw_window(results, sweep, out / "ablation-window.png")
    draw_demos(results, sweep, out / "ablation-demos.png")
    return ["ablation-window.png", "ablation-demos.png"]

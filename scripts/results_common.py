"""What the generators of docs/results.md share: the paper's figures, names, formats, markers,
the `silo train` command of a sweep group, and a mean-and-band curve plot.

Imported by scripts/make_results.py, scripts/results_table1.py and scripts/results_ablations.py
(they run with scripts/ on sys.path).
"""

from __future__ import annotations

from functools import cache
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
from matplotlib.ticker import FuncFormatter

from silo.experiments.plans import Group
from silo.experiments.summary import GroupSummary, MeanCurve, Spread, summarize
from silo.experiments.sweep_plan import config_flags

STEPS_K = FuncFormatter(lambda x, _pos: f"{x / 1000:g}K" if x else "0")
"""Env-step axis labels in thousands (20K, 140K), so that long runs' ticks do not run together."""

PAPER = {  # Table 1 of the paper: success (coverage)
    ("obstacle-push", "sequential"): (0.00, 0.424),
    ("obstacle-push", "random-skip"): (0.13, 0.173),
    ("obstacle-push", "learned"): (0.70, 0.496),
    ("pick-and-place", "sequential"): (0.00, 0.676),
    ("pick-and-place", "random-skip"): (0.23, 0.567),
    ("pick-and-place", "learned"): (0.95, 0.811),
    ("furniture-assembly", "sequential"): (0.00, 0.30),
    ("furniture-assembly", "random-skip"): (0.10, 0.20),
    ("furniture-assembly", "learned"): (0.40, 0.41),
    ("obstacle-push-real", "random-skip"): (0.1, 0.195),
    ("obstacle-push-real", "learned"): (0.25, 0.496),
}
PAPER_TEXT = {
    ("pick-and-place", "pos-pred"): "comparable to state (Fig. 5)",
    ("obstacle-push-real", "sequential"): "N/A",
}
TASKS = ("obstacle-push", "pick-and-place", "furniture-assembly", "obstacle-push-real")
METAS = (("sequential", "Sequential"), ("random-skip", "Random-skip"), ("learned", "Meta policy (ours)"))
TASK_TITLES = {
    "obstacle-push": "Obstacle push",
    "pick-and-place": "Pick-and-place",
    "furniture-assembly": "Furniture assembly",
    "obstacle-push-real": "Real twin",
}
COLORS = {"sequential": "C0", "random-skip": "C1", "learned": "C2"}

EARLIER_RUNS: dict[tuple[str, str], tuple[str, ...]] = {
    ("obstacle-push", "sequential"): ("sequential-s0", "sequential-s1", "sequential-s2"),
    ("obstacle-push", "random-skip"): ("random-skip-s0", "random-skip-s1", "random-skip-s2"),
    ("obstacle-push", "learned"): (
        "learned-w7-s0-dist2-warm578k-452k",
        "learned-w7-s1-dist2-warm575k-404k",
        "learned-w7-s2-dist2-802k",
    ),
    ("pick-and-place", "sequential"): ("sequential-s0", "sequential-s1", "sequential-s2"),
    ("pick-and-place", "random-skip"): ("random-skip-s0", "random-skip-s1", "random-skip-s2"),
    ("pick-and-place", "learned"): ("learned-s0-50k", "learned-s1", "learned-s2"),
    ("pick-and-place", "pos-pred"): (
        "learned-pospredref-s0-60k",
        "learned-pospredref-s1-60k",
        "learned-pospredref-s2-60k",
    ),
    ("furniture-assembly", "sequential"): ("sequential-s0",),
    ("furniture-assembly", "random-skip"): ("random-skip-s0",),
    ("furniture-assembly", "learned"): ("learned-s0", "learned-s1-400k", "learned-s2-400k"),
    ("obstacle-push-real", "sequential"): ("sequential-s0", "sequential-s1"),
    ("obstacle-push-real", "random-skip"): ("random-skip-s0", "random-skip-s1"),
    ("obstacle-push-real", "learned"): ("learned-w10-s3-dist2-400k",),
}
"""The earlier recorded runs (`results/runs/<task>/<name>/`) of each Table 1 cell, mixed budgets:
each seed's latest cut."""


@cache
def summary_of(results: Path, group: Group) -> GroupSummary:
    """`summarize(results, group)`, read once per run of the script (tables and figures share it)."""
    return summarize(results, group)


def fmt_steps(steps: float) -> str:
    """`30K`, `1M`, `1.2M`: an env-step count, short."""
    if steps >= 1_000_000:
        return f"{steps / 1e6:.3g}M"
    return f"{steps / 1000:.3g}K"


def budget(steps: list[int]) -> str:
    """`30K`, `30-50K`, `0.4-0.56M`: the env-step budget of a cell's runs, to 2 significant digits."""
    lo, hi = min(steps), max(steps)
    if hi >= 1_000_000 or (hi >= 400_000 and hi != lo):
        a, b = (f"{v / 1e6:.2g}" + ("" if "." in f"{v / 1e6:.2g}" else ".0") for v in (lo, hi))
        return f"{a}M" if a == b else f"{a}-{b}M"
    a, b = f"{lo / 1000:.0f}", f"{hi / 1000:.0f}"
    return f"{a}K" if a == b else f"{a}-{b}K"


def fmt_range(s: Spread, digits: int = 2) -> str:
    """`0.91-0.97`: a figure's min-max over seeds."""
    return f"{s.low:.{digits}f}-{s.high:.{digits}f}"


def seeds_text(summary: GroupSummary) -> str:
    """`2/3 seeds`: recorded runs of the group's planned cells."""
    return f"{summary.recorded}/{summary.planned} seeds"


def final_text(summary: GroupSummary) -> str:
    """`0.98 (0.73), 0.96-1.00, 3/3 seeds` (mean success (coverage), success min-max), or
    `not run (0/3 seeds)`."""
    succ, cov = summary.success, summary.coverage
    if succ is None or cov is None:
        return f"not run (0/{summary.planned} seeds)"
    return f"{succ.mean:.2f} ({cov.mean:.2f}), {fmt_range(succ)}, {seeds_text(summary)}"


def group_command(group: Group) -> str:
    """The `silo train` commands of a group's cells: one `for s in ...` loop over its seeds (the
    cells differ in seed only), `--out runs/<task>/<cell name>`."""
    first = group.cells[0]
    seeds = [c.seed for c in group.cells]
    if any(
        (c.task, c.meta, c.steps, c.fields) != (first.task, first.meta, first.steps, first.fields) for c in group.cells
    ):
        raise ValueError(f"group {group.key}: its cells differ in more than the seed")
    seed = "$s" if len(seeds) > 1 else str(first.seed)
    flags = config_flags(first)
    flags[flags.index("--seed") + 1] = seed
    name = first.name.replace(f"-s{first.seed}-", f"-s{seed}-")
    command = " ".join(["silo train", *flags, "--out", f"runs/{first.task}/{name}"])
    return f"for s in {' '.join(map(str, seeds))}; do {command}; done" if len(seeds) > 1 else command


def plot_band(ax: Any, curve: MeanCurve, label: str, color: str) -> None:
    """The mean line of `curve` and, where seeds differ, its min-max band, in `color`."""
    ax.plot(curve.steps, curve.mean, color=color, label=label)
    if curve.low != curve.high:
        ax.fill_between(curve.steps, curve.low, curve.high, color=color, alpha=0.2, linewidth=0)


def legend_or_note(ax: Any) -> None:
    """The axes' legend, or "no run recorded yet" across them when nothing is labelled."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
    else:
        ax.text(0.5, 0.5, "no run recorded yet", ha="center", va="center", transform=ax.transAxes, color="0.4")


def replace_between(text: str, marks: tuple[str, str], body: str, doc: str = "docs/results.md") -> str:
    """`text` with what lies between the lines `marks` replaced by `body`; ValueError naming
    `doc` and the marker when one is missing."""
    if marks[0] + "\n" not in text or marks[1] not in text:
        raise ValueError(f"{doc} lacks the markers {marks[0]} ... {marks[1]}")
    head, rest = text.split(marks[0] + "\n", 1)
    _, tail = rest.split(marks[1], 1)
    return f"{head}{marks[0]}\n{body}\n{marks[1]}{tail}"

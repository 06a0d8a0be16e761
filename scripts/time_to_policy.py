"""Write the "Time to policy" table of docs/results.md from the recorded runs.

    python scripts/time_to_policy.py [--check] [--figures]

For each recorded run of a group in `GROUPS` (SILO runs in `results/runs/<task>/<name>/`, the flat
SAC+HER peer's in `results/peer-flat-her/<task>/<name>/`): the wall-clock seconds and env steps at
which its periodic held-out evaluations first reached each of `LEVELS`, the figure at the task's
wall-clock budget (`Group.budget_s`: the final evaluation on every held-out demo for a run that
ended by then, else its last periodic evaluation by then) and its final evaluation at the end of
its own budget. Wall-clock counts from the run's start and includes its periodic evaluations
(`wall_s` of metrics.csv); "-" = not reached. Runs are single invocations (a resumed run's clock
restarts). `--figures` also draws success against wall-clock and env steps, SILO beside the peer.
`--check` exits 1 when the table in docs/results.md is not what the files give.
"""

from __future__ import annotations

import argparse
import csv
import json
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

LEVELS = (0.5, 0.7, 0.8, 0.95)
PICK_BUDGET_S = 20 * 60.0
PUSH_BUDGET_S = 2 * 3600.0
MARK = ("<!-- time-to-policy -->", "<!-- /time-to-policy -->")


@dataclass(frozen=True)
class Group:
    """Runs of one method and configuration on one task, one row per seed."""

    task: str
    label: str
    root: str
    names: tuple[str, ...]
    budget_s: float
    """The task's wall-clock target (20 min, 2 h): the "at budget" column."""
    same_host: bool = True
    """Whether its runs ran on the host of the others (only then is it on the wall-clock plot)."""


GROUPS = (
    Group(
        "pick-and-place",
        "SILO, paper's settings, 20 min, LeanStep env (after)",
        "results/runs",
        ("learned-20min-lean-s0", "learned-20min-lean-s1", "learned-20min-lean-s2"),
        PICK_BUDGET_S,
    ),
    Group(
        "pick-and-place",
        "SILO, --meta-update-every 5, 20 min, LeanStep env",
        "results/runs",
        ("learned-20min-meta5-s0", "learned-20min-meta5-s1", "learned-20min-meta5-s2"),
        PICK_BUDGET_S,
    ),
    Group(
        "pick-and-place",
        "SILO, paper's settings, 20 min, robosuite step",
        "results/runs",
        ("learned-20min-s0", "learned-20min-s1", "learned-20min-s2"),
        PICK_BUDGET_S,
    ),
    Group(
        "pick-and-place",
        "flat SAC+HER (SB3), final frame as goal, 20 min",
        "results/peer-flat-her",
        ("20min-s0", "20min-s1", "20min-s2"),
        PICK_BUDGET_S,
    ),
    Group(
        "pick-and-place",
        "SILO, paper's settings, env-step budget (before)",
        "results/runs",
        ("learned-s0-50k", "learned-s1", "learned-s2"),
        PICK_BUDGET_S,
        same_host=False,
    ),
    Group(
        "obstacle-push",
        "SILO, w = 7, distributed 1 actor, 2 h, LeanStep env (after)",
        "results/runs",
        ("learned-w7-s0-dist1-2h", "learned-w7-s1-dist1-2h", "learned-w7-s2-dist1-2h"),
        PUSH_BUDGET_S,
    ),
    Group(
        "obstacle-push",
        "SILO, w = 7, distributed 2 actors, env-step budget (before)",
        "results/runs",
        ("learned-w7-s0-dist2-578k", "learned-w7-s1-dist2-400k"),
        PUSH_BUDGET_S,
        same_host=False,
    ),
    Group(
        "obstacle-push",
        "SILO, paper's settings (w = 5), distributed 2 actors, env-step budget (before)",
        "results/runs",
        ("learned-s0-dist2-400k", "learned-s1-dist2-400k"),
        PUSH_BUDGET_S,
        same_host=False,
    ),
)


def read_rows(folder: Path) -> list[dict[str, float]]:
    """metrics.csv's rows with numeric env_steps, wall_s, success_rate, coverage.

    A row whose wall_s is below the one before it (a final evaluation written by an invocation of
    its own) takes the one before it: the clock of the training it evaluates.
    """
    with (folder / "metrics.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    keys = ("env_steps", "wall_s", "success_rate", "coverage")
    out = [{k: float(r[k]) for k in keys} for r in rows if all(r.get(k) not in (None, "") for k in keys)]
    for before, row in zip(out, out[1:], strict=False):
        row["wall_s"] = max(row["wall_s"], before["wall_s"])
    return out


def first_reach(rows: list[dict[str, float]], level: float) -> tuple[float, float] | None:
    """(wall_s, env_steps) of the first row with success >= `level`; None if none."""
    for r in rows:
        if r["success_rate"] >= level:
            return r["wall_s"], r["env_steps"]
    return None


def at_budget(rows: list[dict[str, float]], final: dict[str, Any], wall_s: float, budget_s: float) -> str:
    """The figure at `budget_s` of wall-clock: the final evaluation (every held-out demo) when the
    run ended by then, else its last periodic evaluation (the first held-out demos) by then."""
    if wall_s <= budget_s:
        return f"{final['success_rate']:.2f} (all demos)"
    by = [r for r in rows if r["wall_s"] <= budget_s]
    if not by:
        return "-"
    last = by[-1]
    return f"{last['success_rate']:.2f} (periodic), {last['env_steps'] / 1000:.0f}K"


def fmt_reach(hit: tuple[float, float] | None) -> str:
    if hit is None:
        return "-"
    return f"{hit[0] / 60:.1f} min, {hit[1] / 1000:.0f}K"


def run_line(group: Group, name: str) -> list[str] | None:
    """One table row, or None when the run is not recorded (yet)."""
    folder = Path(group.root) / group.task / name
    if not (folder / "final_eval.json").is_file():
        return None
    rows = read_rows(folder)
    final: dict[str, Any] = json.loads((folder / "final_eval.json").read_text())
    info: dict[str, Any] = json.loads((folder / "info.json").read_text())
    # a run without its own wall_s (recorded before the time budget existed) may have resumed:
    # its longest invocation's clock is the best figure its rows hold
    wall = float(final.get("wall_s") or max((r["wall_s"] for r in rows), default=0.0))
    steps = int(info.get("env_steps") or (rows[-1]["env_steps"] if rows else 0))
    cells = [group.label, name, *(fmt_reach(first_reach(rows, lv)) for lv in LEVELS)]
    cells.append(at_budget(rows, final, wall, group.budget_s))
    cells += [f"{final['success_rate']:.2f} ({final['coverage']:.2f})", f"{wall / 60:.1f} min, {steps / 1000:.0f}K"]
    found = re.search(r"\(host (\w+)", str(info.get("machine", "")))
    cells.append(str(info.get("host") or (found.group(1) if found else "?")))
    return cells


def table() -> str:
    head = ["method", "run", *(f"to {lv:g}" for lv in LEVELS), "at budget", "final: success (coverage)"]
    head += ["wall, env steps", "host"]
    lines = []
    for task in dict.fromkeys(g.task for g in GROUPS):
        budget = next(g.budget_s for g in GROUPS if g.task == task)
        lines += [f"**{task}** (budget {budget / 60:g} min):", ""]
        lines += ["| " + " | ".join(head) + " |", "|---" * len(head) + "|"]
        lines += [row for group in GROUPS if group.task == task for row in rows_of(group)]
        lines.append("")
    return "\n".join(lines).rstrip()


def rows_of(group: Group) -> list[str]:
    """The table rows of a group's recorded runs."""
    lines = []
    for name in group.names:
        cells = run_line(group, name)
        if cells is not None:
            lines.append("| " + " | ".join(cells) + " |")
    return lines


def write(doc: Path, check: bool) -> bool:
    """Put `table()` between the markers of `doc`; with `check`, only say whether it is there."""
    text = doc.read_text()
    head, rest = text.split(MARK[0] + "\n", 1)
    _, tail = rest.split(MARK[1], 1)
    new = f"{head}{MARK[0]}\n{table()}\n{MARK[1]}{tail}"
    if check:
        return new == text
    doc.write_text(new)
    return True


def figures(out: Path) -> list[str]:
    """Success against wall-clock minutes and env steps, per task, one line per run."""
    import matplotlib.pyplot as plt

    written = []
    for task in sorted({g.task for g in GROUPS}):
        fig, axes = plt.subplots(1, 2, figsize=(11, 4))
        for color, group in zip(("C0", "C3", "C2", "C1", "C7"), [g for g in GROUPS if g.task == task], strict=False):
            for i, name in enumerate(group.names):
                folder = Path(group.root) / task / name
                if not (folder / "metrics.csv").is_file():
                    continue
                rows = read_rows(folder)
                label = group.label if i == 0 else None
                if group.same_host:
                    minutes = [r["wall_s"] / 60 for r in rows]
                    axes[0].plot(minutes, [r["success_rate"] for r in rows], color=color, label=label)
                axes[1].plot(
                    [r["env_steps"] for r in rows], [r["success_rate"] for r in rows], color=color, label=label
                )
        axes[0].set_xlabel("wall-clock (min)")
        axes[1].set_xlabel("env steps")
        for ax in axes:
            ax.set_ylabel("held-out success")
            ax.set_ylim(-0.02, 1.02)
            ax.grid(alpha=0.3)
        axes[1].legend(fontsize=8)
        fig.suptitle(f"{task}: time to policy")
        fig.tight_layout()
        path = out / f"time-to-policy-{task}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(str(path))
    return written


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--docs", default="docs")
    parser.add_argument("--check", action="store_true", help="exit 1 if the table is out of date")
    parser.add_argument("--figures", action="store_true", help="also redraw the curves")
    args = parser.parse_args()
    doc = Path(args.docs) / "results.md"
    if args.check:
        if not write(doc, check=True):
            print(
                "docs/results.md's time-to-policy table is out of date: run python scripts/time_to_policy.py",
                file=sys.stderr,
            )
            return 1
        return 0
    write(doc, check=False)
    print("wrote the time-to-policy table into", doc)
    if args.figures:
        print("figures:", ", ".join(figures(Path(args.docs) / "img")))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Build docs/results.md and its figures from the committed run summaries in results/runs/.

    python scripts/make_results.py [--check] [--figures] [--trajectories RUN_DIR [--num N]]

Writes, between markers: Table 1 at equal budgets from the plan's cells (`results_table1`), the
earlier recorded runs' mixed-budget table (`EARLIER_RUNS`, until every cell of the equal-budget
one is filled), the learning curves' captions, and the ablations section (`results_ablations`);
and draws the curves and the ablation figures into docs/img/. `--check` exits 1 when the text is
not what the run files give (it draws nothing). `--figures` also redraws the distributed runs'
curves. `--trajectories RUN_DIR` re-evaluates the policy of a run folder holding weights (a
released policy or a recorded run) on its task's first N held-out demonstrations and draws the
paper's Fig. 8: demo frames, chosen sub-goals, object paths, the obstacle box if any.
"""

from __future__ import annotations

import argparse
import csv
import json
import re
import sys
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import results_ablations
import results_table1
from matplotlib.patches import Rectangle
from results_common import EARLIER_RUNS, METAS, PAPER, PAPER_TEXT, STEPS_K, TASK_TITLES, TASKS, budget, replace_between

from silo.experiments.plans import ablations, table1
from silo.experiments.records import find_run

ROWS = (*METAS, ("pos-pred", "Meta policy, pos pred"))
MARK = ("<!-- table1 -->", "<!-- /table1 -->")
EARLIER_NOTE = (
    "Obstacle push's meta policy: seeds 0 and 1 are warm starts from their own runs' recorded ~575K weights (so "
    "their budget counts both parts), seed 2 is one run; at about 575-589K, each from one run, the three seeds "
    "average 0.65 (0.538). Pick-and-place's pos-pred row is the 3D position predictor with the predictor "
    "refreshed in the loop (see Differences from the paper)."
)
FILLED_NOTE = (
    "Every cell of Table 1 above comes from its equal-budget runs; [runs.md](runs.md) lists the earlier "
    "recorded runs, at other budgets."
)


def run_record(root: Path, task: str, name: str) -> dict[str, Any]:
    """A recorded run's config, held-out evaluation, info and total env steps (a warm start's
    steps plus those of the run its weights came from)."""
    folder = root / task / name
    info = json.loads((folder / "info.json").read_text())
    steps = int(info["env_steps"])
    if info.get("warm_started_from"):
        steps += int(json.loads((root / task / info["warm_started_from"] / "info.json").read_text())["env_steps"])
    return {
        "name": name,
        "cfg": json.loads((folder / "config.json").read_text()),
        "final": json.loads((folder / "final_eval.json").read_text()),
        "info": info,
        "total_steps": steps,
    }


def cell(runs: list[dict[str, Any]]) -> str:
    s = np.mean([r["final"]["success_rate"] for r in runs])
    c = np.mean([r["final"]["coverage"] for r in runs])
    seeds = f"{len(runs)} seed" + ("s" if len(runs) > 1 else "")
    return f"{s:.2f} ({c:.2f}), {seeds}, {budget([r['total_steps'] for r in runs])}"


def recreate_lines(runs: list[dict[str, Any]]) -> list[str]:
    """The cell's re-create commands: one `for s in ...` loop when the runs differ only in seed."""
    commands = [r["info"]["recreate"] for r in runs]
    seeds = [str(r["cfg"]["seed"]) for r in runs]
    generic = [
        re.sub(rf"--seed {s}\b", "--seed $s", re.sub(rf"-s{s}\b", "-s$s", c))
        for c, s in zip(commands, seeds, strict=True)
    ]
    if len(runs) > 1 and len(set(generic)) == 1:
        return [f"for s in {' '.join(seeds)}; do {generic[0]}; done"]
    return commands


def earlier_table(root: Path) -> str:
    """The earlier recorded runs of each Table 1 cell (`EARLIER_RUNS`, mixed budgets) and their
    re-create commands (each run's own, from its info.json)."""
    head = "| | " + " | ".join(f"{TASK_TITLES[t]} | (paper)" for t in TASKS) + " |"
    lines = [head, "|---" * (1 + 2 * len(TASKS)) + "|"]
    commands = [
        "",
        "Re-create each row (`make data` first; each run's own command is in its info.json):",
        "",
        "```bash",
    ]
    for meta, label in ROWS:
        cells = [label]
        commands.append(f"# {label}")
        for task in TASKS:
            names = EARLIER_RUNS.get((task, meta))
            runs = [run_record(root, task, n) for n in names] if names else []
            cells.append(cell(runs) if runs else "-")
            p = PAPER.get((task, meta))
            cells.append(PAPER_TEXT.get((task, meta)) or (f"{p[0]:.2f} ({p[1]:.3f})" if p else "-"))
            commands += recreate_lines(runs)
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join([*lines, *commands, "```", "", EARLIER_NOTE])


def generated(root: Path, text: str) -> str:
    """docs/results.md's `text` with every generated section rewritten from the run files."""
    plan, abl = table1(), ablations()
    earlier = earlier_table(root) if not results_table1.filled(results_table1.summaries(root, plan)) else FILLED_NOTE
    text = replace_between(text, results_table1.MARK, results_table1.table(root, plan))
    text = replace_between(text, MARK, earlier)
    text = replace_between(text, results_table1.CURVES_MARK, results_table1.curves_text(root, plan))
    return replace_between(text, results_ablations.MARK, results_ablations.text(root, abl))


def figures(root: Path, out: Path) -> list[str]:
    """The figures of the generated sections: Table 1's curves and the ablations'."""
    out.mkdir(parents=True, exist_ok=True)
    return results_table1.curves(root, table1(), out) + results_ablations.figures(root, ablations(), out)


def _finish_success_coverage(
    fig: Any, axes: Any, path: Path, fontsize: int, paper: tuple[float, float] | None = None
) -> None:
    """Label a (success rate, coverage) pair of axes against env steps, the paper's figures dashed
    if given, and save the figure to `path`."""
    for ax, key, ref in zip(axes, ("held-out success rate", "held-out coverage"), paper or (None, None), strict=True):
        if ref is not None:
            ax.axhline(ref, color="k", ls="--", lw=0.8, label="paper")
        ax.set_xlabel("environment steps")
        ax.xaxis.set_major_formatter(STEPS_K)
        ax.set_ylabel(key)
        ax.set_ylim(-0.02, 1.02)
        ax.legend(fontsize=fontsize)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def dist_vs_local(root: Path, out: Path) -> list[str]:
    """For each distributed run `<meta>-s<seed>-distN`, its held-out success and
    coverage curves against env steps beside the local run `<meta>-s<seed>` of the same config."""
    written = []
    for final in sorted(root.glob("*/*-dist*/final_eval.json")):
        dist_dir = final.parent
        local_dir = dist_dir.parent / dist_dir.name.split("-dist")[0]
        if not (local_dir / "metrics.csv").is_file():
            continue
        fig, axes = plt.subplots(1, 2, figsize=(9, 3.5))
        for run_dir, label in ((local_dir, "local (1 process)"), (dist_dir, f"distributed ({dist_dir.name})")):
            with (run_dir / "metrics.csv").open() as f:
                rows = [r for r in csv.DictReader(f) if r.get("source", "eval") != "final"]
            steps = [float(r["env_steps"]) for r in rows]
            for ax, key in zip(axes, ("success_rate", "coverage"), strict=True):
                ax.plot(steps, [float(r[key]) for r in rows], marker="o", label=label)
        fig.suptitle(f"{dist_dir.parent.name}: {local_dir.name}, local vs distributed")
        path = out / f"dist-vs-local-{dist_dir.parent.name}-{dist_dir.name}.png"  # one per distributed run
        _finish_success_coverage(fig, axes, path, fontsize=8)
        written.append(str(path))
    return written


def distributed_curves(root: Path, out: Path) -> list[str]:
    """The long distributed learned-meta runs, one line per (seed, meta window): the longest
    recorded cut of each (a run recorded at 217K, 251K and 400K is one run), its periodic
    held-out success and coverage against env steps, the paper's figure dashed."""
    from silo.release import last_env_steps, weights_source

    written = []
    for task in TASKS:
        longest: dict[tuple[int, int, int], tuple[str, list[dict[str, str]]]] = {}
        for final in sorted(root.glob(f"{task}/learned-*-dist*/final_eval.json")):
            cfg = json.loads((final.parent / "config.json").read_text())
            if cfg.get("embedding", "state") != "state":
                continue
            with (final.parent / "metrics.csv").open() as f:
                rows = list(csv.DictReader(f))
            key = (int(cfg["seed"]), int(cfg["meta_window"]), 0)
            if cfg.get("init_weights"):  # a warm start: its own line, placed after the run it started from
                # its recorded copy here (init_weights may be another machine's path): the steps it had then
                offset = float(last_env_steps(root / task / weights_source(cfg["init_weights"])[1].name))
                rows = [{**r, "env_steps": str(float(r["env_steps"]) + offset)} for r in rows]
                key = (key[0], key[1], 1)
            if key not in longest or float(rows[-1]["env_steps"]) > float(longest[key][1][-1]["env_steps"]):
                longest[key] = (final.parent.name, rows)
        if not longest:
            continue
        fig, axes = plt.subplots(1, 2, figsize=(9, 3.5))
        paper = PAPER.get((task, "learned"))
        for (seed, window, _warm), (name, rows) in sorted(longest.items()):
            steps = [float(r["env_steps"]) for r in rows]
            for ax, column in zip(axes, ("success_rate", "coverage"), strict=True):
                ax.plot(steps, [float(r[column]) for r in rows], label=f"seed {seed}, window {window} ({name})")
        fig.suptitle(f"{task}: distributed learned-meta runs (first 20 held-out demos; last point all)")
        path = out / f"curve-distributed-{task}.png"
        _finish_success_coverage(fig, axes, path, fontsize=7, paper=paper)
        written.append(path.name)
    return written


def trajectories(run_dir: Path, demos: str | None, out: Path, num: int = 8) -> str:
    """Evaluate the policy in `run_dir` (a folder with config.json and weights) on the first `num`
    held-out demonstrations (`demos`, default its task's `data/<task>-test.h5`) and draw each
    episode: demo frames, the sub-goals chosen, the object's path, the obstacle box if the task has
    one. Returns the image's name under `out`."""
    from silo.checkpoint import WEIGHTS
    from silo.demos.format import load_demos
    from silo.envs import make_task
    from silo.evaluate_cli import checkpoint_config, run_eval
    from silo.tasks import task_spec

    if num <= 0:
        raise ValueError(f"--num must be > 0 (got {num})")
    folder, cfg = checkpoint_config(run_dir)
    if not (folder / WEIGHTS).is_file():
        raise ValueError(f"{run_dir}: no {WEIGHTS} (this run was recorded without its weights)")
    demos_file = demos or f"data/{task_spec(cfg.task).demo_task}-test.h5"
    result = run_eval(run_dir, demos_file, num, keep_paths=True)
    demo_pos = [d.positions for d in load_demos(demos_file, cfg.task)[:num]]
    env = make_task(result["task"])
    box = env.obstacle_box()
    env.close()
    cols = min(4, len(demo_pos))
    rows = -(-len(demo_pos) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3 * cols, 3 * rows), sharex=True, sharey=True, squeeze=False)
    for ax, ep, demo in zip(axes.flat, result["episodes"], demo_pos, strict=False):
        if box is not None:
            centre, half = box
            corner = (centre[0] - half[0], centre[1] - half[1])
            ax.add_patch(Rectangle(corner, 2 * half[0], 2 * half[1], color="red", alpha=0.5))
        ax.plot(demo[:, 0], demo[:, 1], ".", color="purple", ms=6, label="demo frames")
        chosen = np.array([demo[g] for g in ep["chosen"]]).reshape(-1, demo.shape[1])
        ax.plot(chosen[:, 0], chosen[:, 1], "o", mfc="none", mec="purple", ms=11, label="chosen sub-goals")
        path = np.array(ep["block_path"])
        ok = ep["success"]
        ax.plot(
            path[:, 0], path[:, 1], "-", color="tab:blue" if ok else "tab:red", lw=2 if ok else 1, label="object path"
        )
        ax.set_aspect("equal")
        ax.set_title("success" if ok else "failure", fontsize=9)
    for ax in axes.flat[len(demo_pos) :]:
        ax.set_visible(False)
    axes.flat[0].legend(fontsize=6, loc="lower left")
    fig.suptitle(f"{result['task']}: {run_dir.name} on held-out demonstrations (x, y in m)")
    fig.tight_layout()
    name = run_dir.name if run_dir.name.startswith(cfg.task) else f"{cfg.task}-{run_dir.name}"
    fig.savefig(out / f"trajectories-{name}.png", dpi=110)
    plt.close(fig)
    return f"trajectories-{name}.png"


def table1_learned_push_run(root: Path) -> Path | None:
    """The first recorded run of Table 1's learned Obstacle push cell (`plans.table1()`), or None."""
    for cell in table1().group("obstacle-push/learned").cells:
        found = find_run(root, cell)
        if found is not None:
            return found
    return None


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", default="results/runs")
    parser.add_argument("--docs", default="docs")
    parser.add_argument("--check", action="store_true", help="exit 1 if results.md is out of date")
    parser.add_argument("--figures", action="store_true", help="also redraw the distributed runs' curves")
    parser.add_argument("--trajectories", type=Path, default=None, help="a run folder with weights: draw its Fig. 8")
    parser.add_argument(
        "--table1-trajectories",
        action="store_true",
        help="draw the Fig. 8 of Table 1's first recorded learned Obstacle push run (if any)",
    )
    parser.add_argument("--demos", default=None, help="held-out demos for --trajectories (default: its task's)")
    parser.add_argument("--num", type=int, default=8, help="held-out demos --trajectories draws")
    args = parser.parse_args()
    root, docs = Path(args.runs), Path(args.docs)
    doc = docs / "results.md"
    try:
        text = doc.read_text()
        new = generated(root, text)
    except (OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.check:
        if new != text:
            print("docs/results.md is out of date: run python scripts/make_results.py", file=sys.stderr)
            return 1
        return 0
    doc.write_text(new)
    print("wrote Table 1, the curves' captions and the ablations into", doc)
    figs = figures(root, docs / "img")
    if args.figures:
        figs += dist_vs_local(root, docs / "img") + distributed_curves(root, docs / "img")
    run_dir = args.trajectories
    if args.table1_trajectories and run_dir is None:
        run_dir = table1_learned_push_run(root)
        if run_dir is None:
            print("no learned Obstacle push run of Table 1 is recorded yet: no trajectory plot")
    if run_dir is not None:
        try:
            figs.append(trajectories(run_dir, args.demos, docs / "img", args.num))
        except (OSError, ValueError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    print("figures:", ", ".join(figs))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Build docs/results.md and its figures from the committed run summaries in results/runs/.

    python scripts/make_results.py [--trajectories]

Table 1 form: success rate (coverage) on the held-out demonstrations, mean over seeds, the
paper's figures beside ours. Learning curves: held-out success rate against env steps (mean
and range over seeds, from each run's metrics.csv; periodic evaluations use the first
`eval_num` held-out demos, the last point all of them). With --trajectories it also
re-evaluates the released Obstacle push policy on a few held-out demonstrations and draws the
paper's Fig. 8: demo frames, chosen sub-goals, block paths, obstacle box.
"""

from __future__ import annotations

import argparse
import csv
import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.ticker import FuncFormatter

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
TASKS = ("obstacle-push", "pick-and-place", "furniture-assembly", "obstacle-push-real")
METAS = (("sequential", "Sequential"), ("random-skip", "Random-skip"), ("learned", "Meta policy (ours)"))


def load_runs(root: Path) -> dict[tuple[str, str], list[dict]]:
    runs: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for final in sorted(root.glob("*/*/final_eval.json")):
        if "-dist" in final.parent.name:  # distributed runs: compared with their local twin in dist_vs_local
            continue
        cfg = json.loads((final.parent / "config.json").read_text())
        if cfg.get("embedding", "state") != "state":  # pos-pred runs have their own section in results.md
            continue
        with (final.parent / "metrics.csv").open() as f:
            rows = list(csv.DictReader(f))
        runs[(cfg["task"], cfg["meta"])].append(
            {"name": final.parent.name, "cfg": cfg, "final": json.loads(final.read_text()), "rows": rows}
        )
    return runs


def table(runs: dict[tuple[str, str], list[dict]]) -> str:
    head = "| | " + " | ".join(f"{t} (ours) | {t} (paper)" for t in TASKS) + " |"
    lines = [head, "|---" * (1 + 2 * len(TASKS)) + "|"]
    for meta, label in METAS:
        cells = [label]
        for task in TASKS:
            rs = runs.get((task, meta), [])
            by_budget: dict[int, list[dict]] = defaultdict(list)
            for r in rs:  # runs of different lengths are reported apart, never averaged together
                by_budget[int(round(float(r["rows"][-1]["env_steps"]), -3))].append(r)
            parts = []
            for budget in sorted(by_budget, reverse=True):
                group = by_budget[budget]
                s = [r["final"]["success_rate"] for r in group]
                c = [r["final"]["coverage"] for r in group]
                seeds = ",".join(str(r["cfg"]["seed"]) for r in group)
                spread = f" [{min(s):.2f}-{max(s):.2f}]" if len(group) > 1 else ""
                parts.append(f"{np.mean(s):.2f} ({np.mean(c):.3f}) {budget // 1000}K s{seeds}{spread}")
            cells.append("; ".join(parts) if parts else "not run")
            p = PAPER.get((task, meta))
            cells.append(f"{p[0]:.2f} ({p[1]:.3f})" if p else "N/A")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def curves(runs: dict[tuple[str, str], list[dict]], out: Path) -> list[str]:
    written = []
    for task in TASKS:
        fig, ax = plt.subplots(figsize=(5, 3.5))
        any_run = False
        for meta, label in METAS:
            longest: dict[int, dict] = {}
            for r in runs.get((task, meta), []):  # a `-60k`-style snapshot is the same seed's run cut short
                seed = int(r["cfg"]["seed"])
                if seed not in longest or len(r["rows"]) > len(longest[seed]["rows"]):
                    longest[seed] = r
            rs = list(longest.values())
            if not rs:
                continue
            any_run = True
            # Seeds may differ in length: average at the env steps (to 1K) all of them evaluated at,
            # each seed's last row at that step (a run's final 100-demo evaluation repeats its last step).
            by_step = [{round(float(x["env_steps"]), -3): float(x["success_rate"]) for x in r["rows"]} for r in rs]
            common = sorted(set.intersection(*(set(b) for b in by_step)))
            steps = np.array(common)
            succ = np.array([[b[k] for k in common] for b in by_step])
            seeds = f"mean of {len(rs)} seeds" if len(rs) > 1 else "1 seed"
            (line,) = ax.plot(steps, succ.mean(0), label=f"{label} ({seeds})")
            if len(rs) > 1:
                ax.fill_between(steps, succ.min(0), succ.max(0), alpha=0.2, color=line.get_color())
            for r in rs:  # each seed in full (they may differ in length)
                seed_steps = [float(x["env_steps"]) for x in r["rows"]]
                seed_succ = [float(x["success_rate"]) for x in r["rows"]]
                ax.plot(seed_steps, seed_succ, color=line.get_color(), alpha=0.35, linewidth=0.8)
        if not any_run:
            plt.close(fig)
            continue
        ax.set_xlabel("environment steps")
        ax.xaxis.set_major_formatter(STEPS_K)
        ax.set_ylabel("held-out success rate")
        ax.set_ylim(-0.02, 1.02)
        ax.set_title(task)
        ax.legend(fontsize=8)
        fig.tight_layout()
        path = out / f"curve-{task}.png"
        fig.savefig(path, dpi=120)
        plt.close(fig)
        written.append(path.name)
    return written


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
    """Issue 4 (e): for each distributed run `<meta>-s<seed>-distN`, its held-out success and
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
        longest: dict[tuple[int, int], tuple[str, list[dict]]] = {}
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
            for ax, key in zip(axes, ("success_rate", "coverage"), strict=True):
                ax.plot(steps, [float(r[key]) for r in rows], label=f"seed {seed}, window {window} ({name})")
        fig.suptitle(f"{task}: distributed learned-meta runs (first 20 held-out demos; last point all)")
        path = out / f"curve-distributed-{task}.png"
        _finish_success_coverage(fig, axes, path, fontsize=7, paper=paper)
        written.append(path.name)
    return written


def trajectories(checkpoint: Path, demos: str, out: Path, num: int = 8) -> str:
    from silo.envs import make_task
    from silo.evaluate_cli import run_eval

    result = run_eval(checkpoint, demos, num, keep_paths=True)
    from silo.demos.format import load_demos

    demo_pos = [d.positions for d in load_demos(demos)[:num]]
    env = make_task(result["task"])
    centre, half = env.obstacle_box()
    env.close()
    cols = 4
    fig, axes = plt.subplots(2, cols, figsize=(3 * cols, 6), sharex=True, sharey=True)
    for ax, ep, demo in zip(axes.flat, result["episodes"], demo_pos, strict=False):
        ax.add_patch(
            plt.Rectangle((centre[0] - half[0], centre[1] - half[1]), 2 * half[0], 2 * half[1], color="red", alpha=0.5)
        )
        ax.plot(demo[:, 0], demo[:, 1], ".", color="purple", ms=6, label="demo frames")
        chosen = np.array([demo[g] for g in ep["chosen"]])
        ax.plot(chosen[:, 0], chosen[:, 1], "o", mfc="none", mec="purple", ms=11, label="chosen sub-goals")
        path = np.array(ep["block_path"])
        ok = ep["success"]
        ax.plot(
            path[:, 0], path[:, 1], "-", color="tab:blue" if ok else "tab:red", lw=2 if ok else 1, label="block path"
        )
        ax.set_aspect("equal")
        ax.set_title("success" if ok else "failure", fontsize=9)
    axes.flat[0].legend(fontsize=6, loc="lower left")
    fig.suptitle(f"{result['task']}: held-out demonstrations (x, y in m)")
    fig.tight_layout()
    name = f"trajectories-{result['task']}.png"
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    return name


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", default="results/runs")
    parser.add_argument("--docs", default="docs")
    parser.add_argument("--trajectories", action="store_true")
    args = parser.parse_args()
    runs = load_runs(Path(args.runs))
    docs = Path(args.docs)
    (docs / "img").mkdir(parents=True, exist_ok=True)
    print(table(runs))
    figs = curves(runs, docs / "img") + dist_vs_local(Path(args.runs), docs / "img")
    figs += distributed_curves(Path(args.runs), docs / "img")
    if args.trajectories and Path("results/obstacle-push/config.json").is_file():
        figs.append(trajectories(Path("results/obstacle-push"), "data/obstacle-push-test.h5", docs / "img"))
    (docs / "results_table.md").write_text(table(runs) + "\n")  # pasted into docs/results.md
    print("figures:", ", ".join(figs))


if __name__ == "__main__":
    main()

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
import sys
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


TABLE1: dict[tuple[str, str], tuple[str, ...]] = {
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
"""The recorded runs (`results/runs/<task>/<name>/`) of each Table 1 cell: each seed's latest cut."""
ROWS = (*METAS, ("pos-pred", "Meta policy, pos pred"))
TASK_TITLES = {
    "obstacle-push": "Obstacle push",
    "pick-and-place": "Pick-and-place",
    "furniture-assembly": "Furniture assembly",
    "obstacle-push-real": "Real twin",
}
PAPER_TEXT = {
    ("pick-and-place", "pos-pred"): "comparable to state (Fig. 5)",
    ("obstacle-push-real", "sequential"): "N/A",
}
MARK = ("<!-- table1 -->", "<!-- /table1 -->")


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


def budget(steps: list[int]) -> str:
    """`30K`, `30-50K`, `0.4-0.56M`: the env-step budget of a cell's runs, to 2 significant digits."""
    lo, hi = min(steps), max(steps)
    if hi >= 1_000_000 or (hi >= 400_000 and hi != lo):
        a, b = (f"{v / 1e6:.2g}" + ("" if "." in f"{v / 1e6:.2g}" else ".0") for v in (lo, hi))
        return f"{a}M" if a == b else f"{a}-{b}M"
    a, b = f"{lo / 1000:.0f}", f"{hi / 1000:.0f}"
    return f"{a}K" if a == b else f"{a}-{b}K"


def cell(runs: list[dict[str, Any]]) -> str:
    s = np.mean([r["final"]["success_rate"] for r in runs])
    c = np.mean([r["final"]["coverage"] for r in runs])
    seeds = f"{len(runs)} seed" + ("s" if len(runs) > 1 else "")
    return f"{s:.2f} ({c:.2f}), {seeds}, {budget([r['total_steps'] for r in runs])}"


def recreate_lines(runs: list[dict[str, Any]]) -> list[str]:
    """The cell's re-create commands: one `for s in ...` loop when the runs differ only in seed."""
    import re

    commands = [r["info"]["recreate"] for r in runs]
    seeds = [str(r["cfg"]["seed"]) for r in runs]
    generic = [
        re.sub(rf"--seed {s}\b", "--seed $s", re.sub(rf"-s{s}\b", "-s$s", c))
        for c, s in zip(commands, seeds, strict=True)
    ]
    if len(runs) > 1 and len(set(generic)) == 1:
        return [f"for s in {' '.join(seeds)}; do {generic[0]}; done"]
    return commands


def table(root: Path) -> str:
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
            names = TABLE1.get((task, meta))
            runs = [run_record(root, task, n) for n in names] if names else []
            cells.append(cell(runs) if runs else "-")
            p = PAPER.get((task, meta))
            cells.append(PAPER_TEXT.get((task, meta)) or (f"{p[0]:.2f} ({p[1]:.3f})" if p else "-"))
            commands += recreate_lines(runs)
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines + commands + ["```"])


def write_table(root: Path, doc: Path, check: bool) -> bool:
    """Put `table(root)` between the markers of `doc`; with `check`, only say whether it is there."""
    text = doc.read_text()
    head, rest = text.split(MARK[0] + "\n", 1)
    _, tail = rest.split(MARK[1], 1)
    new = f"{head}{MARK[0]}\n{table(root)}\n{MARK[1]}{tail}"
    if check:
        return new == text
    doc.write_text(new)
    return True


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
    name = f"trajectories-{checkpoint.name}.png"
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    return name


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", default="results/runs")
    parser.add_argument("--docs", default="docs")
    parser.add_argument("--check", action="store_true", help="exit 1 if docs/results.md's Table 1 is out of date")
    parser.add_argument("--figures", action="store_true", help="also redraw the curves from the runs' metrics.csv")
    parser.add_argument("--trajectories", default=None, help="an Obstacle push checkpoint: draw its Fig. 8")
    args = parser.parse_args()
    root, docs = Path(args.runs), Path(args.docs)
    if args.check:
        if not write_table(root, docs / "results.md", check=True):
            print("docs/results.md's Table 1 is out of date: run python scripts/make_results.py", file=sys.stderr)
            return 1
        return 0
    write_table(root, docs / "results.md", check=False)
    print("wrote Table 1 into", docs / "results.md")
    if args.figures or args.trajectories:
        (docs / "img").mkdir(parents=True, exist_ok=True)
        figs = curves(load_runs(root), docs / "img") + dist_vs_local(root, docs / "img")
        figs += distributed_curves(root, docs / "img")
        if args.trajectories:
            figs.append(trajectories(Path(args.trajectories), "data/obstacle-push-test.h5", docs / "img"))
        print("figures:", ", ".join(figs))
    return 0


if __name__ == "__main__":
    sys.exit(main())

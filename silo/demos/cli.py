"""`silo demos ...`: generate and inspect demonstration files.

    silo demos generate --task obstacle-push --split train [--num N] [--seed S] --out FILE
    silo demos inspect FILE [--json]
    silo demos check-disjoint TRAIN TEST  (no demonstration of TRAIN in TEST: silo.demos.disjoint)
    silo demos record-video INPUT --tag-size-m S --intrinsics fx,fy,cx,cy --out FILE  (silo.demos.video)

`add_demos_subparser` registers both on the `silo` command's subparsers; each handler returns
an exit code. A file that cannot be used prints ``error: <file>: <problem>`` on stderr and
exits 2, without a traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

import numpy as np

from silo.arrays import FloatArray
from silo.demos.format import (
    DEFAULT_SPLITS,
    SPLITS,
    TASK_SPLITS,
    TASKS,
    DemoFileError,
    Demonstration,
    frames_digest,
    load_demos,
    save_demos,
    split_spec,
)
from silo.tasks import task_spec

__all__ = ["add_demos_subparser", "cmd_check_disjoint", "cmd_generate", "cmd_inspect", "summarize"]


def add_demos_subparser(subparsers: Any) -> argparse.ArgumentParser:
    """Add `demos generate`, `inspect`, `check-disjoint` and `record-video` to the `silo` command's subparsers."""
    demos: argparse.ArgumentParser = subparsers.add_parser(
        "demos", help="generate or inspect Baxter demonstration files"
    )
    sub = demos.add_subparsers(dest="demos_command", required=True)

    gen = sub.add_parser("generate", help="record a split of scripted Baxter demonstrations to HDF5")
    gen.add_argument("--task", required=True, choices=TASKS)
    gen.add_argument("--split", required=True, choices=SPLITS)
    defaults = ", ".join(f"{name}: {spec.num} demos, seed {spec.seed}" for name, spec in DEFAULT_SPLITS.items())
    for task, specs in TASK_SPLITS.items():
        defaults += f"; {task}: " + ", ".join(f"{name} {spec.num}" for name, spec in specs.items())
    gen.add_argument("--num", type=int, default=None, help=f"number of demonstrations (default per split; {defaults})")
    gen.add_argument("--seed", type=int, default=None, help="generator seed (default per split)")
    gen.add_argument("--out", required=True, help="HDF5 file to write (atomically)")
    gen.add_argument("--quiet", action="store_true", help="print only the summary line")
    gen.set_defaults(func=cmd_generate)

    ins = sub.add_parser("inspect", help="summarize a demonstration file")
    ins.add_argument("file")
    ins.add_argument("--json", action="store_true", help="print a JSON object")
    ins.set_defaults(func=cmd_inspect)

    dis = sub.add_parser("check-disjoint", help="check that no training demonstration is a held-out one")
    dis.add_argument("train", help="training demo file")
    dis.add_argument("test", help="held-out demo file")
    dis.set_defaults(func=cmd_check_disjoint)

    from silo.demos.video import add_record_video_parser

    add_record_video_parser(sub)  # `demos record-video`: AprilTag videos to a demo file
    return demos


def _error(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 2


def cmd_generate(args: argparse.Namespace) -> int:
    """Record the split and write it; one progress line per demonstration."""
    from silo.demos.splits import generate_split

    uses = task_spec(args.task).demos_of
    if uses is not None:
        return _error(f"{args.task} has no demonstrations of its own: it uses {uses}'s (--task {uses})")
    spec = split_spec(args.task, args.split)
    num = spec.num if args.num is None else args.num
    seed = spec.seed if args.seed is None else args.seed
    if num < 1:
        return _error(f"--num must be >= 1, got {num}")
    start = time.perf_counter()

    def progress(i: int, total: int, demo: Demonstration) -> None:
        if not args.quiet:
            end = demo.positions[-1]
            print(
                f"[{i + 1}/{total}] seed {demo.meta['seed']}: {len(demo)} frames, ends at "
                f"({end[0]:+.3f}, {end[1]:+.3f}, {end[2]:.3f}) m",
                flush=True,
            )

    from silo.demos.baxter import DemoScriptError

    try:
        demos = generate_split(args.task, args.split, num, seed, progress=progress)
    except DemoScriptError as exc:  # the scripted Baxter failed every retry: nothing is written
        print(f"error: {exc}", file=sys.stderr)
        return 1
    path = save_demos(args.out, demos, args.task, args.split, seed)
    elapsed = time.perf_counter() - start
    print(
        f"wrote {len(demos)} {args.task} {args.split} demonstrations (seed {seed}) to {path} "
        f"in {elapsed:.1f} s ({elapsed / len(demos):.2f} s each)"
    )
    return 0


def _range(values: FloatArray) -> dict[str, list[float]]:
    return {
        "min": [round(float(v), 4) for v in values.min(axis=0)],
        "max": [round(float(v), 4) for v in values.max(axis=0)],
    }


def summarize(path: str) -> dict[str, Any]:
    """A JSON-ready summary of a demonstration file (raises `DemoFileError`)."""
    from silo.demos.format import read_header

    header = read_header(path)
    demos = load_demos(path)
    lengths = np.array([len(d) for d in demos])
    paths = np.array([float(np.sum(np.linalg.norm(np.diff(d.positions, axis=0), axis=1))) for d in demos])
    starts = np.array([d.positions[0] for d in demos])
    ends = np.array([d.positions[-1] for d in demos])
    return {
        "file": str(path),
        "task": header["task"],
        "split": header.get("split"),
        "generator_seed": header.get("generator_seed"),
        "demonstrator": header.get("demonstrator"),
        "schema_version": header["schema_version"],
        "frame_spacing_m": header.get("frame_spacing_m"),
        "num_demos": len(demos),
        "frames_sha256": frames_digest(demos),
        "frames_per_demo": {
            "min": int(lengths.min()),
            "mean": round(float(lengths.mean()), 2),
            "max": int(lengths.max()),
        },
        "path_length_m": {
            "min": round(float(paths.min()), 4),
            "mean": round(float(paths.mean()), 4),
            "max": round(float(paths.max()), 4),
        },
        "start_xyz_m": _range(starts),
        "end_xyz_m": _range(ends),
    }


def _fmt(xyz: list[float]) -> str:
    return "(" + ", ".join(f"{v:+.3f}" for v in xyz) + ")"


def cmd_inspect(args: argparse.Namespace) -> int:
    """Print the file's summary (text or `--json`); exit 2 with `error: ...` if it is unusable."""
    try:
        info = summarize(args.file)
    except DemoFileError as exc:
        return _error(str(exc))
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    f, p = info["frames_per_demo"], info["path_length_m"]
    print(
        f"{info['file']}: {info['num_demos']} {info['task']} demonstrations, split {info['split']}, "
        f"generator seed {info['generator_seed']}, demonstrator {info['demonstrator']}"
    )
    print(
        f"  frames per demo  min {f['min']}  mean {f['mean']:.1f}  max {f['max']}  "
        f"(one per {info['frame_spacing_m']} m of block travel)"
    )
    print(f"  path length (m)  min {p['min']:.3f}  mean {p['mean']:.3f}  max {p['max']:.3f}")
    for key, label in (("start_xyz_m", "start"), ("end_xyz_m", "end")):
        print(f"  {label:5s} xyz (m)  {_fmt(info[key]['min'])} .. {_fmt(info[key]['max'])}")
    print(f"  frames sha256    {info['frames_sha256']}")
    return 0


def cmd_check_disjoint(args: argparse.Namespace) -> int:
    """Print `ok: ...` (exit 0) when no demonstration of TRAIN has the generator seed or the frames
    of one of TEST; else `error: ...` naming the first that repeats (exit 1; 2 for a bad file)."""
    from silo.demos.disjoint import check_disjoint

    try:
        problem = check_disjoint(args.train, args.test)
    except DemoFileError as exc:
        return _error(str(exc))
    if problem is not None:
        print(f"error: {problem}", file=sys.stderr)
        return 1
    print(f"ok: no demonstration of {args.train} is in {args.test} (seeds and frames digests differ)")
    return 0

"""The demonstration files a sweep's cells train and evaluate on: made when missing, then checked.

A cell's files are its `train_demos` / `eval_demos` fields, by default the task's default splits
(`data/<demo_task>-{train,test}.h5`, `silo.tasks.task_spec(task).demo_task`). Missing default
splits are recorded by `silo demos generate --task T --split S --out F`; the demo-count pool
(`DEMO_COUNT_POOL`) by `silo demos generate --task obstacle-push --split train --num 100 --seed 0`,
and each count-N file (`demo_count_file(N)`, `demo_count_of`) is the pool's first N demonstrations, meta included,
written by `save_demos` (no simulator). Paths are relative to the working directory.

Before anything runs, `problems` checks every (train, test) pair the cells use with
`silo.demos.disjoint.repeated` (no training demonstration has a held-out one's generator seed or
frames digest) and that the pool starts with the default train split (its 20-demo setting is
that file), so a sweep never trains on what it evaluates on.
"""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from silo.demos.disjoint import check_disjoint, prefix_mismatch
from silo.demos.format import DemoFileError, load_demos, save_demos
from silo.experiments.plans import DEMO_COUNT_POOL, Cell, demo_count_of
from silo.experiments.records import cell_config
from silo.tasks import task_spec

DEMOS_COMMAND = (sys.executable, "-m", "silo", "demos")
"""How demo files are generated: `silo demos generate ...` in a child process."""
POOL_NUM, POOL_SEED = 100, 0
"""The demo-count pool: 100 Obstacle push demonstrations from generator seed 0 (the train split's)."""
POOL_TASK = "obstacle-push"


def demo_pairs(cells: Sequence[Cell]) -> list[tuple[str, str]]:
    """The distinct (train_demos, eval_demos) pairs of `cells`, in cell order."""
    pairs: dict[tuple[str, str], None] = {}
    for cell in cells:
        config = cell_config(cell)
        pairs.setdefault((str(config["train_demos"]), str(config["eval_demos"])))
    return list(pairs)


def default_split(path: str) -> tuple[str, str] | None:
    """(demo task, split) when `path` is a default split file `data/<task>-<split>.h5`, else None."""
    name = Path(path).name.removesuffix(".h5")
    for split in ("train", "test"):
        task = name.removesuffix(f"-{split}")
        if task != name and Path(path).parent == Path("data"):
            try:
                if task_spec(task).demos_of is None:
                    return task, split
            except (KeyError, ValueError):
                return None
    return None


def missing(paths: Sequence[str]) -> list[str]:
    """Those of `paths` that do not exist."""
    return [p for p in paths if not Path(p).exists()]


def generate_commands(paths: Sequence[str], demos_command: Sequence[str] = DEMOS_COMMAND) -> list[list[str]]:
    """The `silo demos generate` commands that make the missing default splits and pool among `paths`
    (count-N files are cut from the pool: `write_count_file`). ValueError for a path neither."""
    commands: list[list[str]] = []
    for path in missing(paths):
        if path == DEMO_COUNT_POOL or demo_count_of(path) is not None:
            if Path(DEMO_COUNT_POOL).exists():
                continue
            args = ["--task", POOL_TASK, "--split", "train", "--num", str(POOL_NUM), "--seed", str(POOL_SEED)]
            args += ["--out", DEMO_COUNT_POOL]
        else:
            split = default_split(path)
            if split is None:
                raise ValueError(f"{path} is missing and is no default split or demo-count file to make")
            args = ["--task", split[0], "--split", split[1], "--out", path]
        cmd = [*demos_command, "generate", *args, "--quiet"]
        if cmd not in commands:
            commands.append(cmd)
    return commands


def write_count_file(path: str, pool: str = DEMO_COUNT_POOL) -> Path:
    """Write `pool`'s first N demonstrations (with their meta) to the count-N file `path`."""
    count = demo_count_of(path)
    if count is None:
        raise ValueError(f"{path} is no demo-count file (data/{POOL_TASK}-train-N.h5)")
    demos = load_demos(pool, POOL_TASK)
    if len(demos) < count:
        raise ValueError(f"{pool} holds {len(demos)} demonstrations, fewer than {count}")
    return save_demos(path, demos[:count], POOL_TASK, "train", POOL_SEED)


def make_missing(
    paths: Sequence[str],
    demos_command: Sequence[str] = DEMOS_COMMAND,
    say: Callable[[str], None] = print,
) -> None:
    """Generate the missing files among `paths` (see the module docstring); ValueError when a
    `silo demos generate` fails or a path cannot be made."""
    for cmd in generate_commands(paths, demos_command):
        say("making demonstrations: silo demos " + " ".join(cmd[len(demos_command) :]))
        rc = subprocess.run(cmd, check=False).returncode
        if rc != 0:
            raise ValueError(f"`{' '.join(cmd)}` failed with exit status {rc}")
    for path in missing(paths):
        if demo_count_of(path) is not None:
            write_count_file(path)
            say(f"wrote {path}: the first {demo_count_of(path)} demonstrations of {DEMO_COUNT_POOL}")


def problems(pairs: Sequence[tuple[str, str]]) -> list[str]:
    """What is wrong with the cells' demo files: an unreadable file, a training demonstration
    that is a held-out one, a pool that does not start with the default train split."""
    found: list[str] = []
    for train, test in pairs:
        try:
            problem = check_disjoint(train, test)
        except DemoFileError as exc:
            problem = str(exc)
        if problem is not None:
            found.append(problem)
    trains = {train for train, _ in pairs}
    head = f"data/{POOL_TASK}-train.h5"
    uses_pool = any(demo_count_of(t) is not None for t in trains)
    if uses_pool and Path(DEMO_COUNT_POOL).exists() and Path(head).exists():
        try:
            mismatch = prefix_mismatch(DEMO_COUNT_POOL, head)
        except DemoFileError as exc:
            mismatch = str(exc)
        if mismatch is not None:
            found.append(f"the demo-count pool must start with the default train split: {mismatch}")
    return found

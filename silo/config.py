"""One frozen, typed experiment config, shared by the local and the distributed runners.

Defaults follow the paper's Table 2. Each field's docstring (the string literal after it)
becomes its `silo train` help text; `TrainConfig.from_dict` checks names, types and ranges so
a bad value fails with the field's name.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import math
from dataclasses import dataclass, fields
from typing import Any

from silo.tasks import TASK_NAMES, TASKS

META_CHOICES = ("learned", "sequential", "random-skip")
EMBEDDING_CHOICES = ("state", "position-predictor")
TASK_CHOICES = TASK_NAMES
TASK_THRESHOLDS_M = {name: spec.threshold_m for name, spec in TASKS.items()}
"""Each task's sub-goal threshold (`silo.tasks.TaskSpec.threshold_m`): what `threshold_m = 0` resolves to."""


@dataclass(frozen=True)
class TrainConfig:
    """Everything that decides a training run; saved as `config.json` beside each checkpoint."""

    task: str = "obstacle-push"
    """Task name: obstacle-push, pick-and-place, obstacle-push-real or furniture-assembly."""
    meta: str = "learned"
    """Meta policy: learned (double DQN, Eq. 1), sequential or random-skip."""
    seed: int = 0
    """Seed of every random generator of the run."""
    steps: int = 200_000
    """Environment steps to train for (with `time_budget_s`: at most; `--time-budget` alone
    leaves it unbounded)."""
    time_budget_s: float = 0.0
    """Wall-clock seconds this invocation may take, final evaluation included (`--time-budget
    2h`, `20m`, `1200`): training stops early enough for the evaluation on every held-out demo
    to be written by then (`silo.time_budget`). 0 = no limit: train to `steps`."""
    train_demos: str = "data/obstacle-push-train.h5"
    """Training demonstrations (HDF5 made by `silo demos generate`)."""
    eval_demos: str = "data/obstacle-push-test.h5"
    """Held-out demonstrations used for periodic evaluation."""
    meta_window: int = 5
    """w: the meta policy picks among the next w demonstration frames."""
    meta_gamma: float = 0.99
    """Meta reward decay gamma_m of Eq. 1 (also the meta DQN discount)."""
    epsilon_start: float = 1.0
    """The meta policy's epsilon at the run's first episode (the paper's 1; lower it for a run
    warm-started with `init_weights` whose meta Q-network already knows the task)."""
    epsilon_decay: float = 0.005
    """Per-episode decay of the meta policy's epsilon:
    eps = max(eps_min, eps_start * (1 - decay)^episodes)."""
    epsilon_min: float = 0.05
    """Floor of the meta policy's epsilon while training."""
    threshold_m: float = 0.0
    """Sub-goal success threshold on the embedding (metres); 0 = the task's own (2 cm, 2.5 cm for
    obstacle-push-real), resolved when the config is made and saved resolved."""
    hidden: int = 128
    """Hidden units of every 2-layer MLP."""
    lr: float = 3e-4
    """Adam learning rate of all networks."""
    batch_size: int = 256
    """Mini-batch size of every update."""
    updates_per_episode: int = 50
    """Gradient steps after each rollout (each a SAC step, and a meta step: `meta_update_every`)."""
    meta_update_every: int = 1
    """The meta double-DQN step runs on every k-th gradient step (the ones whose count of earlier
    steps divides by k); the SAC step runs on all. 1 = both on every step (the paper's 50 each per
    rollout); k > 1 cuts the learner's CPU per env step by about the meta step's share."""
    gamma: float = 0.99
    """Low-level SAC discount."""
    tau: float = 0.005
    """Target smoothing coefficient."""
    reward_scale: float = 1.0
    """SAC reward scale."""
    her_p: float = 0.8
    """Probability of relabeling a sampled goal with a future achieved goal (HER 'future')."""
    replay_episodes: int = 100_000
    """Capacity of each replay in episodes."""
    warmup_episodes: int = 20
    """Episodes collected before the first update."""
    random_action_episodes: int = 20
    """Episodes of uniformly random low-level actions at the start (exploration)."""
    eval_every: int = 10_000
    """Environment steps between held-out evaluations."""
    eval_num: int = 20
    """Held-out demonstrations per periodic evaluation (the final one uses them all)."""
    checkpoint_every: int = 10_000
    """Environment steps between checkpoints."""
    checkpoint_every_s: float = 300.0
    """Wall seconds between the distributed learner's checkpoints, besides `checkpoint_every`
    (whichever comes first); 0 = off. Bounds what a learner crash costs when env steps come slowly."""
    torch_threads: int = 1
    """torch.set_num_threads for this process."""
    learner_threads: int = 1
    """Threads of each gradient step: 1 runs the SAC step then the meta double-DQN step; 2 runs the
    meta step on a second thread beside the SAC step (the same numbers, sooner where a core is free)."""
    learner_processes: int = 1
    """Processes of the update: 1 runs both learners here; 2 runs the meta double-DQN steps in a
    child process (`silo.meta_worker`) beside the SAC steps, on a second core (the same numbers)."""
    embedding: str = "state"
    """Sub-goal embedding phi: state (the block's true xyz) or position-predictor (a CNN's xyz from
    rendered frames, paper App. B.4; see `silo embeddings`)."""
    embedding_weights: str = ""
    """Folder written by `silo embeddings train`; required when embedding is position-predictor."""
    init_weights: str = ""
    """A full weights file (`weights.safetensors`, or a folder holding one: a run's `checkpoint/`)
    whose networks start this run: actor, critics, targets, entropy temperature, meta Q-networks and
    normalisers. Optimisers, replays, counters and the epsilon schedule start fresh: a new run
    warm-started, not a resume. "" = networks initialised from the seed."""
    embedding_refresh_every: int = 0
    """Environment steps between refreshes of the position predictor on the run's own rendered
    frames and true positions (`silo.embeddings.refresh`); 0 = a fixed predictor (the paper's)."""
    embedding_refresh_frames: int = 15_000
    """Frames of the latest training episodes kept for refreshing (128x128x3 uint8: 49 KB each)."""
    embedding_refresh_samples: int = 3_000
    """Frames drawn (with replacement) from the kept ones for each refresh's gradient steps."""
    embedding_refresh_batch: int = 16
    """Mini-batch size of the refresh's Adam steps."""
    embedding_refresh_lr: float = 2e-4
    """Adam learning rate of the refresh (constant; the optimiser's state carries over)."""

    def __post_init__(self) -> None:
        if self.threshold_m == 0.0 and self.task in TASK_THRESHOLDS_M:
            object.__setattr__(self, "threshold_m", TASK_THRESHOLDS_M[self.task])
        checks: list[tuple[bool, str]] = [
            (self.task in TASK_CHOICES, f"task must be one of {TASK_CHOICES}"),
            (self.meta in META_CHOICES, f"meta must be one of {META_CHOICES}"),
            (self.steps > 0, "steps must be > 0"),
            (
                math.isfinite(self.time_budget_s) and self.time_budget_s >= 0.0,
                "time_budget_s must be a finite number of seconds >= 0 (0 = no limit)",
            ),
            (1 <= self.meta_window <= 50, "meta_window must be in [1, 50]"),
            (0.0 < self.meta_gamma <= 1.0, "meta_gamma must be in (0, 1]"),
            (0.0 <= self.epsilon_start <= 1.0, "epsilon_start must be in [0, 1]"),
            (0.0 <= self.epsilon_decay < 1.0, "epsilon_decay must be in [0, 1)"),
            (0.0 <= self.epsilon_min <= 1.0, "epsilon_min must be in [0, 1]"),
            (self.threshold_m > 0.0, "threshold_m must be > 0 (or 0 for the task's own)"),
            (self.hidden > 0, "hidden must be > 0"),
            (self.lr > 0.0, "lr must be > 0"),
            (self.batch_size > 0, "batch_size must be > 0"),
            (self.updates_per_episode >= 0, "updates_per_episode must be >= 0"),
            (self.meta_update_every >= 1, "meta_update_every must be >= 1 (1 = every gradient step)"),
            (0.0 < self.gamma < 1.0, "gamma must be in (0, 1)"),
            (0.0 < self.tau <= 1.0, "tau must be in (0, 1]"),
            (0.0 <= self.her_p <= 1.0, "her_p must be in [0, 1]"),
            (self.replay_episodes > 0, "replay_episodes must be > 0"),
            (self.eval_every > 0, "eval_every must be > 0"),
            (self.eval_num > 0, "eval_num must be > 0"),
            (self.checkpoint_every > 0, "checkpoint_every must be > 0"),
            (
                math.isfinite(self.checkpoint_every_s) and self.checkpoint_every_s >= 0.0,
                "checkpoint_every_s must be a finite number >= 0 (0 = off)",
            ),
            (self.torch_threads > 0, "torch_threads must be > 0"),
            (self.learner_threads in (1, 2), "learner_threads must be 1 or 2"),
            (self.learner_processes in (1, 2), "learner_processes must be 1 or 2"),
            (
                self.learner_processes == 1 or self.learner_threads == 1,
                "learner_processes must be 1 when learner_threads is 2 (one or the other)",
            ),
            (self.embedding in EMBEDDING_CHOICES, f"embedding must be one of {EMBEDDING_CHOICES}"),
            (
                self.embedding != "position-predictor" or bool(self.embedding_weights),
                "embedding_weights must be set when embedding is position-predictor",
            ),
            (self.embedding_refresh_every >= 0, "embedding_refresh_every must be >= 0 (0 = off)"),
            (
                self.embedding_refresh_every == 0 or self.embedding == "position-predictor",
                "embedding_refresh_every needs embedding position-predictor (the state embedding has no predictor)",
            ),
            (self.embedding_refresh_frames > 0, "embedding_refresh_frames must be > 0"),
            (self.embedding_refresh_samples > 0, "embedding_refresh_samples must be > 0"),
            (self.embedding_refresh_batch > 0, "embedding_refresh_batch must be > 0"),
            (self.embedding_refresh_lr > 0.0, "embedding_refresh_lr must be > 0"),
        ]
        for ok, message in checks:
            if not ok:
                field = message.split(" ", 1)[0]
                raise ValueError(f"config field {field!r}: {message} (got {getattr(self, field)!r})")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        """Build from a dict (e.g. config.json), rejecting unknown fields and wrong types."""
        known = {f.name: f for f in fields(cls)}
        unknown = sorted(set(data) - set(known))
        if unknown:
            raise ValueError(f"unknown config field(s): {', '.join(unknown)}")
        for name, value in data.items():
            expected = type(getattr(cls(), name))
            if expected is float and isinstance(value, int) and not isinstance(value, bool):
                value = float(value)
            if not isinstance(value, expected) or isinstance(value, bool) != (expected is bool):
                raise ValueError(f"config field {name!r}: expected {expected.__name__}, got {value!r}")
        values: dict[str, Any] = {k: (float(v) if type(getattr(cls(), k)) is float else v) for k, v in data.items()}
        return cls(**values)


RESUME_FIELDS = ("steps", "time_budget_s", "torch_threads", "learner_threads", "learner_processes")
"""The fields a resumed run takes from its command line instead of its checkpoint: the env-step
and wall-clock budgets and how the updates run (threads, processes: the same numbers either way). Every other
field is the checkpoint's."""


def for_resume(saved: TrainConfig, given: dict[str, Any]) -> TrainConfig:
    """`saved` (a checkpoint's config) with those of the `given` fields (the flags set on the
    command line) that are in `RESUME_FIELDS`; the others are ignored."""
    return dataclasses.replace(saved, **{k: v for k, v in given.items() if k in RESUME_FIELDS})


def given_fields(args: Any) -> dict[str, Any]:
    """The config fields set on an argparse namespace (flags left out are None)."""
    return {f.name: getattr(args, f.name) for f in fields(TrainConfig) if getattr(args, f.name, None) is not None}


def field_help() -> dict[str, str]:
    """Field name -> docstring, read from this module's source (used for CLI help)."""
    source = inspect.getsource(TrainConfig)
    body = ast.parse(source).body[0]
    assert isinstance(body, ast.ClassDef)
    docs: dict[str, str] = {}
    items = body.body
    for node, nxt in zip(items, items[1:], strict=False):
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            if isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant):
                docs[node.target.id] = str(nxt.value.value)
    return docs

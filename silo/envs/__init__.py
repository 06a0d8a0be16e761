"""SILO's tasks, registered with Gymnasium on import.

`make_task("obstacle-push")` or `gymnasium.make("silo/ObstaclePush-v2")` give the same env.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from silo.tasks import TASKS, load, task_spec

TASK_IDS = {name: spec.env_id for name, spec in TASKS.items()}
"""Task name -> its current Gymnasium id (`silo.tasks.TaskSpec.env_id`)."""

_EARLIER: tuple[tuple[str, str, dict[str, Any]], ...] = (
    ("silo/PickAndPlace-v2", "silo.envs.tasks:PickAndPlaceEnv", {"start_above_block_m": 0.06}),
    ("silo/FurnitureAssembly-v1", "silo.envs.furniture:FurnitureAssemblyEnv", {"cursor_at_part": False}),
)
"""Earlier versions (id, entry point, kwargs), still registered for the results made with them
(docs/results.md, "Task versions")."""
_REGISTRY: tuple[tuple[str, str, dict[str, Any]], ...] = (
    tuple((spec.env_id, spec.env_class, {}) for spec in TASKS.values()) + _EARLIER
)
for _name, _entry, _kwargs in _REGISTRY:
    if _name not in gym.registry:
        gym.register(id=_name, entry_point=_entry, disable_env_checker=True, kwargs=_kwargs)


def make_task(task: str, **kwargs: Any) -> Any:
    """The unwrapped task env for a task name (`obstacle-push`, `pick-and-place`, ...)."""
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; expected one of {sorted(TASK_IDS)}")
    return load(task_spec(task).env_class)(**kwargs)

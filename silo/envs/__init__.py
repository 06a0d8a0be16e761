"""SILO's tasks, registered with Gymnasium on import.

`make_task("obstacle-push")` or `gymnasium.make("silo/ObstaclePush-v2")` give the same env.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

TASK_IDS = {
    "obstacle-push": "silo/ObstaclePush-v2",
    "pick-and-place": "silo/PickAndPlace-v3",
    "furniture-assembly": "silo/FurnitureAssembly-v2",
    "obstacle-push-real": "silo/ObstaclePushReal-v1",
}

# Every registered version: (id, entry point, kwargs). Earlier versions stay registered for the
# results made with them (docs/results.md, "Task versions").
_REGISTRY: tuple[tuple[str, str, dict[str, Any]], ...] = (
    ("silo/ObstaclePush-v2", "silo.envs.tasks:ObstaclePushEnv", {}),
    ("silo/PickAndPlace-v3", "silo.envs.tasks:PickAndPlaceEnv", {}),
    ("silo/PickAndPlace-v2", "silo.envs.tasks:PickAndPlaceEnv", {"start_above_block_m": 0.06}),
    ("silo/ObstaclePushReal-v1", "silo.envs.real_twin:ObstaclePushRealEnv", {}),  # the real push's twin
    ("silo/FurnitureAssembly-v2", "silo.envs.furniture:FurnitureAssemblyEnv", {}),  # plain MuJoCo
    ("silo/FurnitureAssembly-v1", "silo.envs.furniture:FurnitureAssemblyEnv", {"cursor_at_part": False}),
)
for _name, _entry, _kwargs in _REGISTRY:
    if _name not in gym.registry:
        gym.register(id=_name, entry_point=_entry, disable_env_checker=True, kwargs=_kwargs)


def make_task(task: str, **kwargs: Any) -> Any:
    """The unwrapped task env for a task name (`obstacle-push`, `pick-and-place`)."""
    if task not in TASK_IDS:
        raise ValueError(f"unknown task {task!r}; expected one of {sorted(TASK_IDS)}")
    if task == "furniture-assembly":
        from silo.envs.furniture import FurnitureAssemblyEnv

        return FurnitureAssemblyEnv(**kwargs)
    if task == "obstacle-push-real":
        from silo.envs.real_twin import ObstaclePushRealEnv

        return ObstaclePushRealEnv(**kwargs)
    from silo.envs.tasks import ObstaclePushEnv, PickAndPlaceEnv

    cls = {"obstacle-push": ObstaclePushEnv, "pick-and-place": PickAndPlaceEnv}[task]
    return cls(**kwargs)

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

# Earlier versions stay registered for the results made with them (docs/results.md, "Task versions").
_SAWYER_TASKS: tuple[tuple[str, str, dict[str, Any]], ...] = (
    ("silo/ObstaclePush-v2", "ObstaclePushEnv", {}),
    ("silo/PickAndPlace-v3", "PickAndPlaceEnv", {}),
    ("silo/PickAndPlace-v2", "PickAndPlaceEnv", {"start_above_block_m": 0.06}),  # gripper 6 cm above
)
for _name, _cls, _kwargs in _SAWYER_TASKS:
    if _name not in gym.registry:
        gym.register(id=_name, entry_point=f"silo.envs.tasks:{_cls}", disable_env_checker=True, kwargs=_kwargs)
if "silo/ObstaclePushReal-v1" not in gym.registry:  # the real-robot push's simulated twin
    gym.register(
        id="silo/ObstaclePushReal-v1", entry_point="silo.envs.real_twin:ObstaclePushRealEnv", disable_env_checker=True
    )
for _name, _kwargs in (("silo/FurnitureAssembly-v2", {}), ("silo/FurnitureAssembly-v1", {"cursor_at_part": False})):
    if _name not in gym.registry:  # plain MuJoCo, no robosuite
        gym.register(
            id=_name,
            entry_point="silo.envs.furniture:FurnitureAssemblyEnv",
            disable_env_checker=True,
            kwargs=_kwargs,
        )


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

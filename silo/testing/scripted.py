"""Scripted Sawyer controllers that show the tasks are solvable (used by tests and benchmarks).

`push_through_waypoints` pushes the block along block-position waypoints with the gripper held
at the task's push height: for each leg it moves the gripper to a contact point behind the
block (going around it when on the wrong side), then pushes along the leg.
"""

from __future__ import annotations

from typing import Any

import numpy as np

CONTACT_BACKOFF_M = 0.035
"""Gripper site to block centre when lining up a push (they touch at about 2.4 cm)."""


def push_action(block: np.ndarray, eef: np.ndarray, waypoint: np.ndarray) -> np.ndarray:
    """One (dx, dy) action pushing the block (xy) toward `waypoint` with the gripper at `eef`."""
    u = (waypoint - block) / max(float(np.linalg.norm(waypoint - block)), 1e-9)
    perp = np.array([-u[1], u[0]])
    rel = eef - block
    along, lat = float(rel @ u), float(rel @ perp)
    if along < -0.015 and abs(lat) < 0.012:  # lined up behind: push, correcting sideways drift
        return np.clip(u - perp * (lat / 0.01) * 0.5, -1, 1)
    if along < -0.015:  # behind but off to a side: line up
        target = block - u * CONTACT_BACKOFF_M
    else:  # beside or in front: step out sideways, then come back behind
        side = np.sign(lat) or 1.0
        if abs(lat) < 0.045:
            target = block + perp * side * 0.06 + u * along
        else:
            target = block + perp * side * 0.06 - u * CONTACT_BACKOFF_M
    return np.clip((target - eef) / 0.03, -1, 1)


def push_through_waypoints(env: Any, waypoints: list[np.ndarray], tol_m: float = 0.01) -> list[np.ndarray]:
    """Drive an ObstaclePushEnv (already reset) through xy `waypoints`; returns block xy per step.

    Stops at the episode's end. Actions are (dx, dy) in [-1, 1] (5 cm of OSC target per unit).
    """
    obs = env.unwrapped._observe()
    path = [obs[:2].copy()]
    done = False
    for wp in waypoints:
        wp = np.asarray(wp, dtype=float)
        while not done and np.linalg.norm(wp - obs[:2]) >= tol_m:
            action = push_action(obs[:2].astype(float), obs[7:9].astype(float), wp)
            obs, _, term, trunc, _ = env.step(action.astype(np.float32))
            path.append(obs[:2].copy())
            done = bool(term or trunc)
    return path

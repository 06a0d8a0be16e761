"""`episode_problem`: the bounds a replay entry's values must meet, table-driven (no Redis)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from silo.distributed.replay_bounds import EpisodeBounds, bounds_for, episode_problem
from silo.replay import LowEpisode, MetaTransition
from silo.tasks import TASKS
from silo.wire import EpisodeRecord, decode_episode, encode_episode

OBS, GOAL, ACT, T, W = 7, 3, 3, 6, 4


def record() -> EpisodeRecord:
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(T + 1, OBS)).astype(np.float32)
    achieved = (np.array([0.0, 0.0, 0.82]) + 0.05 * rng.normal(size=(T + 1, GOAL))).astype(np.float32)
    low = LowEpisode(obs, achieved, achieved[1:].copy(), rng.uniform(-1, 1, (T, ACT)).astype(np.float32))
    cands = np.zeros((W, GOAL), np.float32)
    cands[:2] = achieved[:2]  # two demo frames, then padding
    mask = np.array([1, 1, 0, 0], np.float32)
    meta = [MetaTransition(obs[0], cands, mask, 1, 1.0, obs[1], cands, mask, True)]
    return EpisodeRecord(0, 0, low, meta, env_steps=T)


def _set(rec: EpisodeRecord, path: str, index: tuple[int, ...], value: float) -> EpisodeRecord:
    part, name = path.split(".")
    if part == "low":
        arr = getattr(rec.low, name).copy()
        arr[index] = value
        return dataclasses.replace(rec, low=dataclasses.replace(rec.low, **{name: arr}))
    tr = rec.meta[0]
    if name in ("choice", "reward"):
        return dataclasses.replace(rec, meta=[dataclasses.replace(tr, **{name: type(getattr(tr, name))(value)})])
    arr = np.asarray(getattr(tr, name)).copy()
    arr[index] = value
    return dataclasses.replace(rec, meta=[dataclasses.replace(tr, **{name: arr})])


@pytest.mark.parametrize(
    ("path", "index", "value", "problem"),
    [
        ("meta.next_cands", (0, 0), 1e30, "meta[0].next_cands out of bounds"),
        ("meta.next_cands", (3, 2), 1e30, "meta[0].next_cands out of bounds"),  # even in the padding
        ("meta.cands", (1, 2), 3.0, "meta[0].cands (positions, m) out of bounds"),  # a frame 3 m up
        ("meta.obs", (2,), -5e3, "meta[0].obs out of bounds"),
        ("meta.mask", (2,), 0.5, "meta[0].mask holds values other than 0 and 1"),
        ("meta.choice", (), 4, "meta[0].choice 4 is outside the window of 4"),
        ("meta.reward", (), 1e9, "meta[0].reward 1e+09 out of bounds"),
        ("low.actions", (0, 0), 1.01, "low.actions out of bounds"),
        ("low.actions", (5, 2), -40.0, "low.actions out of bounds"),
        ("low.achieved", (3, 0), 1.5, "low.achieved (positions, m) out of bounds"),
        ("low.goals", (0, 2), -0.9, "low.goals (positions, m) out of bounds"),
        ("low.obs", (1, 1), 2e4, "low.obs out of bounds"),
        ("meta.cands", (3, 0), 0.5, None),  # padding past the demo's end is not a position
        ("low.actions", (0, 0), 1.0, None),  # the action space's edge is inside it
        ("low.achieved", (0, 2), 0.0, None),  # a block on the floor (off the table) is in the workspace
    ],
)
def test_episode_problem(path: str, index: tuple[int, ...], value: float, problem: str | None) -> None:
    assert episode_problem(record(), bounds_for(None)) is None
    bad = decode_episode(encode_episode(_set(record(), path, index, value)))  # as the mirror sees it
    got = episode_problem(bad, bounds_for(None))
    assert got == problem if problem is None else (got is not None and got.startswith(problem) and "\n" not in got)


def test_bounds_come_from_the_task_registry() -> None:
    for name, spec in TASKS.items():
        b = bounds_for(name)
        assert (b.position_low_m, b.position_high_m) == (spec.workspace_low_m, spec.workspace_high_m)
    narrow = EpisodeBounds(position_low_m=(-0.1, -0.1, 0.7), position_high_m=(0.1, 0.1, 0.9))
    rec = record()
    assert episode_problem(rec, narrow) is None
    assert episode_problem(_set(rec, "low.achieved", (0, 0), 0.2), narrow) is not None
    with pytest.raises(ValueError, match="unknown task"):
        bounds_for("nope")

"""What a decoded replay entry's values may be: the bounds the learner's mirror checks.

`silo.wire.decode_episode` already refuses entries whose bytes do not fit their declared shapes
or hold NaN/Inf. That leaves finite garbage (a 1e30 in a candidate frame, an action of 40): it
decodes, and one such entry is enough to blow up the normalisers and the Q targets. So the
mirror (`silo.distributed.replay_redis.RedisReplayMirror`) checks every entry against
`EpisodeBounds` before adding it, and counts an out-of-bounds one as corrupt.

The bounds are the schema's meaning, from the task registry (`silo.tasks`):
- positions (the low-level `achieved` and `goals`, the meta `cands`/`next_cands` rows that the
  mask marks as demo frames) are world xyz in metres, each xyz triple inside the task's
  workspace box (`TaskSpec.workspace_low_m` / `workspace_high_m`);
- actions lie in the action space, [-1, 1] per component;
- masks are 0 or 1, a meta choice indexes the window, and every other float (observations:
  positions in m, quaternions, velocities in m/s and rad/s; rewards) is at most
  `value_abs_max` in magnitude.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from silo.arrays import FloatArray
from silo.tasks import WORKSPACE_HIGH_M, WORKSPACE_LOW_M, task_spec
from silo.wire import EpisodeRecord

ACTION_TOL = 1e-5
"""Slack on the action bounds for float32 rounding of a tanh-squashed action."""


@dataclass(frozen=True)
class EpisodeBounds:
    """The box each value of a replay entry must lie in (see the module docstring)."""

    position_low_m: tuple[float, float, float] = WORKSPACE_LOW_M
    position_high_m: tuple[float, float, float] = WORKSPACE_HIGH_M
    action_abs_max: float = 1.0
    value_abs_max: float = 1e3
    """Bound on every other float: far above any position (m), velocity (m/s, rad/s) or reward."""


def bounds_for(task: str | None = None) -> EpisodeBounds:
    """The bounds of `task`'s entries (its workspace); None: the bounds every task's entries meet."""
    if task is None:
        return EpisodeBounds()
    spec = task_spec(task)
    return EpisodeBounds(spec.workspace_low_m, spec.workspace_high_m)


def _outside(name: str, arr: FloatArray, low: float | FloatArray, high: float | FloatArray) -> str | None:
    bad = (arr < low) | (arr > high)
    if not np.any(bad):
        return None
    worst = arr[bad].flat[np.argmax(np.abs(arr[bad]))]
    return f"{name} out of bounds ({np.count_nonzero(bad)} value(s), e.g. {float(worst):.6g})"


def _positions(name: str, arr: FloatArray, b: EpisodeBounds) -> str | None:
    """Each xyz triple of `arr` (..., 3k) inside the workspace box; other sizes: |x| <= value_abs_max."""
    if arr.size == 0:
        return None
    if arr.shape[-1] % 3 != 0:
        return _outside(name, arr, -b.value_abs_max, b.value_abs_max)
    xyz = arr.reshape(-1, 3)
    return _outside(f"{name} (positions, m)", xyz, np.asarray(b.position_low_m), np.asarray(b.position_high_m))


def episode_problem(rec: EpisodeRecord, bounds: EpisodeBounds) -> str | None:
    """None if every value of `rec` lies within `bounds`, else what does not (one line)."""
    b, low = bounds, rec.low
    v = b.value_abs_max
    checks: list[str | None] = [
        _outside("low.obs", low.obs, -v, v),
        _positions("low.achieved", low.achieved, b),
        _positions("low.goals", low.goals, b),
        _outside("low.actions", low.actions, -b.action_abs_max - ACTION_TOL, b.action_abs_max + ACTION_TOL),
    ]
    for i, tr in enumerate(rec.meta):
        window = int(np.shape(tr.mask)[0]) if np.ndim(tr.mask) == 1 else 0
        for name in ("obs", "next_obs", "cands", "next_cands"):
            checks.append(_outside(f"meta[{i}].{name}", np.asarray(getattr(tr, name)), -v, v))
        for cands, mask_name in (("cands", "mask"), ("next_cands", "next_mask")):
            m = np.asarray(getattr(tr, mask_name))
            if not np.all((m == 0.0) | (m == 1.0)):
                checks.append(f"meta[{i}].{mask_name} holds values other than 0 and 1")
                continue
            rows = np.asarray(getattr(tr, cands))
            if rows.ndim == 2 and m.shape == rows.shape[:1]:
                checks.append(_positions(f"meta[{i}].{cands}", rows[m > 0], b))
        if not 0 <= int(tr.choice) < max(window, 1):
            checks.append(f"meta[{i}].choice {int(tr.choice)} is outside the window of {window}")
        if not abs(float(tr.reward)) <= v:
            checks.append(f"meta[{i}].reward {float(tr.reward):.6g} out of bounds")
    return next((c for c in checks if c is not None), None)

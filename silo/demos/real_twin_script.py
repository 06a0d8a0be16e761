"""Hand-made-looking demonstrations for the simulated twin of Obstacle push (Real) (App. A.3).

In the paper a human pushed the box by hand from its start to a goal while an AprilTag script
recorded its pose, 10-15 time steps per push, with pushes "varying in intermediate trajectory
movement as well as ending position"; the obstacle was glued on afterwards, across all of them.
No robot (and no simulation) is involved, so this module does not simulate one either: it
draws the box's path kinematically, as a smooth curve, and samples it the way such a recording
looks:

* the path is a centripetal Catmull-Rom spline from the start (`BLOCK_START_XY`) through a
  wobble point, a point inside the obstacle's footprint (`CROSS_X_RANGE_M`,
  `CROSS_Y_RANGE_M`), a second wobble point, to a goal drawn by `sample_goal_xy` (30 cm ahead,
  `GOAL_LATERAL_RANGE_M` across); the wobbles (`WOBBLE_M`) vary the intermediate movement;
* `NUM_FRAMES_RANGE` frames at an irregular pace, one of them at the crossing point (so every
  demonstration has a frame inside the obstacle): the frames before it and after it are shared
  by arc length, and each gap (along the path) is drawn from `GAP_FACTOR_RANGE` times the mean
  gap of its part;
* each frame's xy carries measurement jitter (Gaussian, `JITTER_SIGMA_M`, clipped at
  `JITTER_MAX_M`); the box rests on the table (z = `BLOCK_REST_Z`) and turns a little about z
  as a hand-pushed box does (`YAW_RANGE_RAD`, smoothly along the path, plus `YAW_JITTER_RAD`).

Frames are the demo file format's (T, 7) float32 rows: block world xyz (m), then the unit
quaternion w-x-y-z, so the per-frame embedding is the block's xyz as in the other tasks. A seed
fixes everything; a demonstration takes a few milliseconds to draw.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from silo.arrays import FloatArray
from silo.envs import geometry as geo
from silo.envs.real_twin import BLOCK_START_XY, OBSTACLE_HALF_SIZE, obstacle_center, sample_goal_xy

__all__ = [
    "CROSS_X_RANGE_M",
    "CROSS_Y_RANGE_M",
    "GAP_FACTOR_RANGE",
    "JITTER_MAX_M",
    "JITTER_SIGMA_M",
    "NUM_FRAMES_RANGE",
    "WOBBLE_M",
    "YAW_JITTER_RAD",
    "YAW_RANGE_RAD",
    "obstacle_footprint",
    "path_crosses_box",
    "record_demo",
]

NUM_FRAMES_RANGE = (10, 15)
"""Frames per demonstration, uniform over the inclusive range (paper App. A.3: 10-15)."""
GAP_FACTOR_RANGE = (0.5, 1.5)
"""Each gap between consecutive frames, along the path, is U(0.5, 1.5) times the mean gap
(before the crossing frame and after it separately)."""
JITTER_SIGMA_M = 0.0015
"""Standard deviation of the per-frame xy measurement jitter (m) ..."""
JITTER_MAX_M = 0.003
"""... whose length is clipped at 3 mm."""
CROSS_X_RANGE_M = (-0.012, 0.012)
"""The path's crossing point, relative to the obstacle's centre along x (m): at least 8 mm
inside its 4 cm footprint, so the frame put there (jitter included) lies inside too ..."""
CROSS_Y_RANGE_M = (-0.015, 0.015)
"""... and across it (m): at least 1 cm inside its 5 cm width."""
WOBBLE_M = 0.02
"""Each wobble point lies up to this far (m, uniform) across the straight line between its
neighbours, halfway along it: the hand does not push in straight lines."""
YAW_RANGE_RAD = float(np.deg2rad(15.0))
"""The box's yaw at the path's middle and end is U(-15, 15) degrees (0 at the start) ..."""
YAW_JITTER_RAD = float(np.deg2rad(1.0))
"""... interpolated along the path, plus Gaussian jitter of 1 degree per frame."""
_SAMPLES = 400
"""Points per spline segment used to measure arc length."""


def _catmull_rom(knots: FloatArray, samples: int = _SAMPLES) -> FloatArray:
    """Dense points (N, 2) of the centripetal Catmull-Rom spline through `knots` (K, 2), ends included."""
    pts = np.vstack([2 * knots[0] - knots[1], knots, 2 * knots[-1] - knots[-2]])
    out = []
    for i in range(1, len(pts) - 2):
        p0, p1, p2, p3 = pts[i - 1], pts[i], pts[i + 1], pts[i + 2]
        t0 = 0.0
        t1 = t0 + float(np.linalg.norm(p1 - p0)) ** 0.5
        t2 = t1 + float(np.linalg.norm(p2 - p1)) ** 0.5
        t3 = t2 + float(np.linalg.norm(p3 - p2)) ** 0.5
        t = np.linspace(t1, t2, samples, endpoint=False)[:, None]
        a1 = (t1 - t) / (t1 - t0) * p0 + (t - t0) / (t1 - t0) * p1
        a2 = (t2 - t) / (t2 - t1) * p1 + (t - t1) / (t2 - t1) * p2
        a3 = (t3 - t) / (t3 - t2) * p2 + (t - t2) / (t3 - t2) * p3
        b1 = (t2 - t) / (t2 - t0) * a1 + (t - t0) / (t2 - t0) * a2
        b2 = (t3 - t) / (t3 - t1) * a2 + (t - t1) / (t3 - t1) * a3
        out.append((t2 - t) / (t2 - t1) * b1 + (t - t1) / (t2 - t1) * b2)
    out.append(knots[-1:])
    return np.vstack(out)


def _wobble(a: FloatArray, b: FloatArray, rng: np.random.Generator) -> FloatArray:
    """The midpoint of a-b moved up to `WOBBLE_M` across the line."""
    direction = (b - a) / np.linalg.norm(b - a)
    mid: FloatArray = (a + b) / 2 + np.array([-direction[1], direction[0]]) * rng.uniform(-WOBBLE_M, WOBBLE_M)
    return mid


def _paced(rng: np.random.Generator, n: int, s_from: float, s_to: float) -> FloatArray:
    """Arc-length positions (n,) after `s_from` up to `s_to` (the last), at an irregular pace."""
    gaps = rng.uniform(*GAP_FACTOR_RANGE, size=n)
    arc: FloatArray = s_from + np.cumsum(gaps) / gaps.sum() * (s_to - s_from)
    return arc


def _jitter(rng: np.random.Generator, n: int) -> FloatArray:
    """(n, 2) xy measurement noise, Gaussian with each vector's length clipped at `JITTER_MAX_M`."""
    noise = rng.normal(0.0, JITTER_SIGMA_M, size=(n, 2))
    norms = np.linalg.norm(noise, axis=1, keepdims=True)
    clipped: FloatArray = noise * np.minimum(1.0, JITTER_MAX_M / np.maximum(norms, 1e-12))
    return clipped


def record_demo(seed: int) -> tuple[FloatArray, dict[str, Any]]:
    """One demonstration from its integer seed: frames (T, 7) float32 and its sampled task.

    The meta dict holds `goal_xy` (2,), the goal the path ends at before jitter, and `cross_xy`
    (2,), the point inside the obstacle's footprint it passes through.
    """
    rng = np.random.default_rng(int(seed))
    start = np.asarray(BLOCK_START_XY, dtype=float)
    goal = sample_goal_xy(rng)
    cross = obstacle_center()[:2] + np.array([rng.uniform(*CROSS_X_RANGE_M), rng.uniform(*CROSS_Y_RANGE_M)])
    knots = np.vstack([start, _wobble(start, cross, rng), cross, _wobble(cross, goal, rng), goal])
    dense = _catmull_rom(knots)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))])
    cross_s = float(arc[np.argmin(np.linalg.norm(dense - cross, axis=1))])

    num = int(rng.integers(NUM_FRAMES_RANGE[0], NUM_FRAMES_RANGE[1] + 1))
    before = int(np.clip(round((num - 1) * cross_s / arc[-1]), 1, num - 2))  # gaps up to the crossing frame
    s = np.concatenate([[0.0], _paced(rng, before, 0.0, cross_s), _paced(rng, num - 1 - before, cross_s, arc[-1])])

    xy = np.column_stack([np.interp(s, arc, dense[:, 0]), np.interp(s, arc, dense[:, 1])]) + _jitter(rng, num)
    yaw_knots = np.array([0.0, *rng.uniform(-YAW_RANGE_RAD, YAW_RANGE_RAD, size=2)])
    yaw = np.interp(s, [0.0, arc[-1] / 2, arc[-1]], yaw_knots) + rng.normal(0.0, YAW_JITTER_RAD, size=num)
    frames = np.zeros((num, 7))
    frames[:, :2] = xy
    frames[:, 2] = geo.BLOCK_REST_Z
    frames[:, 3] = np.cos(yaw / 2)
    frames[:, 6] = np.sin(yaw / 2)
    return frames.astype(np.float32), {"goal_xy": goal, "cross_xy": cross}


def path_crosses_box(positions: FloatArray, center: FloatArray, half_size: FloatArray) -> bool:
    """Whether the polyline through `positions` (T, >=2) enters the axis-aligned xy box.

    Used to check that every demonstration goes through the obstacle's footprint (with the
    default box: `obstacle_center()`, `OBSTACLE_HALF_SIZE`); each segment is clipped against
    the box (Liang-Barsky).
    """
    low = np.asarray(center[:2], dtype=float) - np.asarray(half_size[:2], dtype=float)
    high = np.asarray(center[:2], dtype=float) + np.asarray(half_size[:2], dtype=float)
    pts = np.asarray(positions, dtype=float)[:, :2]
    for a, b in zip(pts[:-1], pts[1:], strict=True):
        t0, t1 = 0.0, 1.0
        d = b - a
        for axis in range(2):
            if abs(d[axis]) < 1e-12:
                if not low[axis] <= a[axis] <= high[axis]:
                    t0, t1 = 1.0, 0.0
                continue
            ta, tb = sorted(((low[axis] - a[axis]) / d[axis], (high[axis] - a[axis]) / d[axis]))
            t0, t1 = max(t0, ta), min(t1, tb)
        if t0 <= t1:
            return True
    return False


def obstacle_footprint() -> tuple[FloatArray, FloatArray]:
    """(centre xy, half-sizes xy) of the obstacle that the demonstrations all cross (m)."""
    return obstacle_center()[:2], OBSTACLE_HALF_SIZE[:2].copy()

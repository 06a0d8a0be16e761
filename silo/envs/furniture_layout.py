"""Furniture assembly geometry in world metres, and the keypoint embedding of a part's pose.

Shared by the learner's env (`silo.envs.furniture`) and the scripted demonstrations
(`silo.demos.furniture_script`) so that they cannot disagree; pure numpy, no simulator.

Frame: table centre at (0, 0), table top at z = `TABLE_TOP_Z` = 0. A pose is (7,) = world xyz
(m) + unit quaternion w-x-y-z; arrays of poses are (..., 7). Part A is the "seat" panel moved to
the table centre in phase 1; part B is the "side" panel stood upright against A's +x end in
phase 2 (paper App. A.3 splits the task into these two phases).

Sub-goal embedding (`keypoints`, 9-d): the world positions of three points of the part, its
centre c and c + L x_hat and c + L y_hat (L = `KEYPOINT_OFFSET_M`, x_hat/y_hat the part's own
axes). Three non-collinear points fix the whole pose, so "within `SUBGOAL_THRESHOLD_M` in
Euclidean distance" bounds position and orientation together (two points would leave the roll
about their joining line free). With the 2 cm threshold: a pure translation error up to
0.02/sqrt(3) = 11.5 mm, or a pure rotation error up to 0.02/L = 0.40 rad (23 deg) about the
part's x or y axis, 0.02/(sqrt(2) L) = 0.28 rad (16 deg) about its z axis.
"""

from __future__ import annotations

import numpy as np

from silo.arrays import BoolArray, FloatArray

TABLE_TOP_Z = 0.0
TABLE_HALF_XY = (0.40, 0.40)
"""The table top spans |x|, |y| <= 0.4 m."""

PART_A_HALF_SIZE = np.array([0.10, 0.06, 0.015])
"""Part A (seat panel), box half-sizes along its own x, y, z (m): 20 x 12 x 3 cm."""
PART_B_HALF_SIZE = np.array([0.06, 0.05, 0.015])
"""Part B (side panel), box half-sizes (m): 12 x 10 x 3 cm."""

KEYPOINT_OFFSET_M = 0.05
"""L: the two off-centre keypoints lie 5 cm along the part's x and y axes."""
SUBGOAL_THRESHOLD_M = 0.02
"""A frame is reached when the 9-d keypoint embeddings are within 2 cm (paper Sec. 4)."""
GOAL_DIM = 9

REACH_LOW = np.array([-0.25, -0.22, 0.005])
REACH_HIGH = np.array([0.25, 0.22, 0.20])
"""The cursor's position is clamped to this box (world m): it can reach the whole work area
but not lift a part's centre higher than REACH_HIGH[2] + `GRASP_RADIUS_M` = 0.225 m (and, held
from above or at its centre, not above about 0.20 m)."""
GRASP_RADIUS_M = 0.025
"""grip > 0 attaches the current part when the cursor is within 2.5 cm of the part's centre
(the parts are 3 cm thick: a cursor touching the top face is 1.5 cm from the centre)."""
MOVE_SCALE_M = 0.02
"""A unit move action (dx, dy, dz) shifts the cursor by 2 cm per step."""
ROTATE_SCALE_RAD = 0.1
"""A unit rotate action (rx, ry, rz) turns the cursor by 0.1 rad per step about that world axis."""

START_A_XY = np.array([-0.16, 0.0])
START_B_XY = np.array([0.10, 0.15])
START_RADIUS_M = 0.02
"""Each part starts flat on the table, its centre uniform in a 2 cm disc around its nominal xy."""
START_YAW_RAD = 0.2
"""... and its yaw uniform in [-0.2, 0.2] rad."""
CURSOR_START = np.array([0.0, 0.0, 0.10])
"""FurnitureAssembly-v1's cursor start (v2 starts the cursor at the current part instead)."""

ATTACH_GAP_M = 0.002
"""B stands 2 mm clear of A's end face at the attach pose (snapping it there makes no contact)."""


def _half_turn_y_quat() -> FloatArray:
    return np.array([np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4), 0.0])


A_TARGET_POSE = np.array([0.0, 0.0, TABLE_TOP_Z + PART_A_HALF_SIZE[2], 1.0, 0.0, 0.0, 0.0])
"""Phase 1's goal: A flat at the table centre, its axes along the world's."""
B_IN_A_POSE = np.concatenate(
    [
        [PART_A_HALF_SIZE[0] + PART_B_HALF_SIZE[2] + ATTACH_GAP_M, 0.0, PART_B_HALF_SIZE[0] - PART_A_HALF_SIZE[2]],
        _half_turn_y_quat(),
    ]
)
"""Phase 2's goal, B's pose in A's frame: turned +90 deg about y (B's x axis points down, its
face against A's +x end) and standing on the table."""


# --- quaternions (w-x-y-z, vectorised over leading axes) --------------------------------------
def quat_mul(a: FloatArray, b: FloatArray) -> FloatArray:
    """Hamilton product a * b (rotation b, then a)."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, dtype=float), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, dtype=float), -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conj(q: FloatArray) -> FloatArray:
    conj: FloatArray = np.asarray(q, dtype=float) * np.array([1.0, -1.0, -1.0, -1.0])
    return conj


def quat_from_rotvec(v: FloatArray) -> FloatArray:
    """The unit quaternion of an axis-angle vector (..., 3), radians."""
    v = np.asarray(v, dtype=float)
    angle = np.linalg.norm(v, axis=-1, keepdims=True)
    axis = np.divide(v, angle, out=np.zeros_like(v), where=angle > 1e-12)
    return np.concatenate([np.cos(angle / 2), axis * np.sin(angle / 2)], axis=-1)


def rotvec_from_quat(q: FloatArray) -> FloatArray:
    """Axis-angle (..., 3) of a unit quaternion, angle in [0, pi]."""
    q = canonical_quat(q)
    sin_half = np.linalg.norm(q[..., 1:], axis=-1, keepdims=True)
    angle = 2 * np.arctan2(sin_half, q[..., :1])
    return np.divide(q[..., 1:] * angle, sin_half, out=np.zeros_like(q[..., 1:]), where=sin_half > 1e-12)


def quat_to_mat(q: FloatArray) -> FloatArray:
    """Rotation matrices (..., 3, 3) of unit quaternions (..., 4)."""
    w, x, y, z = np.moveaxis(np.asarray(q, dtype=float), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
        ],
        axis=-2,
    )


def canonical_quat(q: FloatArray) -> FloatArray:
    """q normalised and with w >= 0 (q and -q are the same rotation)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def compose(parent: FloatArray, child: FloatArray) -> FloatArray:
    """World pose of `child` given in `parent`'s frame (both (..., 7))."""
    pos = parent[..., :3] + np.einsum("...ij,...j->...i", quat_to_mat(parent[..., 3:]), child[..., :3])
    return np.concatenate([pos, canonical_quat(quat_mul(parent[..., 3:], child[..., 3:]))], axis=-1)


def yaw_quat(yaw: float) -> FloatArray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


# --- the task -----------------------------------------------------------------------------------
def keypoints(poses: FloatArray) -> FloatArray:
    """The 9-d sub-goal embedding (..., 9) of part poses (..., 7): centre, centre + L x, centre + L y."""
    poses = np.asarray(poses, dtype=float)
    centre = poses[..., :3]
    axes = quat_to_mat(poses[..., 3:])  # columns are the part's x, y, z axes in world
    return np.concatenate(
        [centre, centre + KEYPOINT_OFFSET_M * axes[..., :, 0], centre + KEYPOINT_OFFSET_M * axes[..., :, 1]], axis=-1
    )


def b_target_pose(a_pose: FloatArray) -> FloatArray:
    """Where B must be, in world, for A at `a_pose` (phase 2's goal)."""
    return compose(np.asarray(a_pose, dtype=float), B_IN_A_POSE)


def sample_start_poses(rng: np.random.Generator) -> tuple[FloatArray, FloatArray]:
    """(A pose, B pose), each flat on the table in its start disc with a random yaw.

    The env's reset and the demonstrations draw starts from this same distribution.
    """
    poses = []
    for nominal, half in ((START_A_XY, PART_A_HALF_SIZE), (START_B_XY, PART_B_HALF_SIZE)):
        r = START_RADIUS_M * np.sqrt(rng.uniform())
        angle = rng.uniform(0.0, 2 * np.pi)
        xy = nominal + r * np.array([np.cos(angle), np.sin(angle)])
        yaw = rng.uniform(-START_YAW_RAD, START_YAW_RAD)
        poses.append(np.concatenate([xy, [TABLE_TOP_Z + half[2]], yaw_quat(yaw)]))
    return poses[0], poses[1]


def reach_excess_m(positions: FloatArray) -> FloatArray:
    """How far (m, >= 0) each position (..., 3) lies outside the cursor's reach box."""
    p = np.asarray(positions, dtype=float)
    excess: FloatArray = np.linalg.norm(np.maximum(REACH_LOW - p, 0.0) + np.maximum(p - REACH_HIGH, 0.0), axis=-1)
    return excess


def infeasible_frames(frames: FloatArray) -> BoolArray:
    """Boolean mask (T,) of frames (T, 7) that no cursor motion can reach: too high.

    A part leaves the table only while held, its centre within `GRASP_RADIUS_M` of the cursor,
    and nothing in the scene is tall enough to stack it above 0.13 m; reaching a frame needs the
    centre within `SUBGOAL_THRESHOLD_M` of the frame's. So a frame whose centre is higher than
    `MAX_FEASIBLE_Z` is out of reach (sufficient, not necessary: sideways, a part pushed by the
    other one can leave the box, so only height is used).
    """
    return np.asarray(frames)[..., 2] > MAX_FEASIBLE_Z


MAX_FEASIBLE_Z = float(REACH_HIGH[2]) + GRASP_RADIUS_M + SUBGOAL_THRESHOLD_M
"""0.245 m: frames with the part's centre above this are out of reach (`infeasible_frames`)."""
CARRIED_Z_MAX = float(REACH_HIGH[2]) + 0.01
"""0.21 m: the highest a part's centre gets held from above or at its centre (the usual grasps);
frames between this and `MAX_FEASIBLE_Z` need a part held from its side and turned over."""

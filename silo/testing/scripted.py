"""Scripted Sawyer controllers that show the tasks are solvable (used by tests and benchmarks).

Obstacle push: `push_around_obstacle` pushes the block around the obstacle to a goal inside one
50-step episode. The closed gripper is a pusher about 4 cm wide across y and 1 cm thick across
x, so the block is pushed on one *face* at a time (`FacePusher`): on its -x face to carry it
forward, steering it a little sideways by friction (the block follows only about a third of
the gripper's sideways motion), and on its +y or -y face for pure sideways pushes. While it
pushes, the gripper is kept at the face centre (offset a little against the block's yaw) and
slows down near the end of each leg; between faces it goes around the block through stand-off
points clear of its corners, since the OSC gripper lags a step or two behind its target.
`plan_push` picks the legs: the block passes the obstacle on one side with its footprint at
least `OBSTACLE_MARGIN_M` outside the obstacle's.

How far this gets in 50 steps (measured on 100 episodes, goals uniform in x [0.22, 0.30] and
y [-0.10, 0.10], seeded starts): the block ends within 2 cm of the goal without touching the
obstacle in 40% of them; 69% where the block starts at y > 3 mm (it then passes on the +y side;
all goals with y >= 0 and most with y >= -0.05 work), 13% for the other starts. What limits it
is the env's pushing physics, not the step count alone: the fingers drag the block sideways
only about 0.4 m per m of forward push toward +y and almost not at all toward -y (the gripper
is rolled ~16 degrees, so its +y fingertip hangs lower, and turned ~10 degrees about z), and a
push on the block's -y face (toward +y) jams the block into the table. So starts at y <= 3 mm
need a sideways push before the obstacle, which costs ~25 of the 50 steps. Successful
episodes first come within 2 cm at step ~46 (median), so there is little slack either.

Pick-and-place: `pick_and_place_script` grasps the block at the table centre, lifts it, carries
it to a target and holds it there.

All positions are world metres; actions follow the task envs (5 cm of OSC target per unit).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from silo.envs import geometry as geo

OSC_DELTA_M = 0.05
"""A unit action moves the OSC position target by 5 cm (as in `silo.envs.tasks`)."""
STEP_M_PER_UNIT = 0.015
"""Steady gripper speed per unit action: about 1.5 cm per 20 Hz control step."""
OBSTACLE_MARGIN_M = 0.007
"""The planned path keeps the (unturned) block's footprint this far outside the obstacle's; the
block yaws by up to ~15 degrees while pushed, which widens its footprint by up to 0.5 cm."""
PASS_Y_M = float(geo.OBSTACLE_HALF_SIZE[1] + geo.BLOCK_HALF_SIZE[1]) + OBSTACLE_MARGIN_M
"""|y| of the block centre while it passes the obstacle (0.04 touches it when unturned)."""
SIDEWAYS_PER_FORWARD: dict[float, float] = {1.0: 0.4, -1.0: 0.0}
"""How far (m) a forward push on the -x face can be relied on to move the block toward +y
(key 1.0) or -y (key -1.0) per metre forward. Measured 0.3-0.5 toward +y but only 0.05-0.25
toward -y, erratically (the fingers are turned about 10 degrees about z, and the +y fingertip
hangs about 6 mm lower than the other), so plans do not count on any drift toward -y."""

FACE_NORMALS: dict[str, np.ndarray] = {
    "-x": np.array([-1.0, 0.0]),
    "+x": np.array([1.0, 0.0]),
    "+y": np.array([0.0, 1.0]),
    "-y": np.array([0.0, -1.0]),
}
"""Outward normal (xy) of each block face; pushing on a face moves the block along -normal."""
PUSH_FACES = ("-x", "+y", "-y")
FACE_CONTACT_M: dict[str, float] = {"-x": 0.025, "+y": 0.041, "-y": 0.043}
"""Gripper site to block centre, along the face normal, when the closed fingers touch the face
(measured: the fingers are 1 cm thick across x and span about 4 cm across y)."""
FACE_LATERAL_M: dict[str, float] = {"-x": 0.004, "+y": 0.004, "-y": -0.004}
"""Gripper site offset along the face (the normal turned +90 degrees) that puts the middle of
the fingers at the face centre."""
FACE_MAX_ANGLE_RAD: dict[str, float] = {"-x": np.deg2rad(40.0), "+y": np.deg2rad(15.0), "-y": np.deg2rad(15.0)}
"""Largest angle between the gripper's motion and the face's push direction."""


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-9 else np.zeros_like(v)


def _perp(v: np.ndarray) -> np.ndarray:
    """`v` turned +90 degrees about +z."""
    return np.array([-v[1], v[0]])


def _bounded(action: np.ndarray) -> np.ndarray:
    """Scale an action so that no component exceeds 1 (keeping its direction)."""
    peak = float(np.max(np.abs(action)))
    return action / peak if peak > 1.0 else action


def velocity_action(velocity_m: np.ndarray) -> np.ndarray:
    """(dx, dy) action for a wanted gripper displacement per step (m), direction kept."""
    return _bounded(np.asarray(velocity_m, dtype=float) / STEP_M_PER_UNIT)


def goto_action(target_xy: np.ndarray, eef_xy: np.ndarray, gain: float = 1.5) -> np.ndarray:
    """(dx, dy) action steering the OSC target toward an absolute gripper position (m).

    Proportional to the distance, so the gripper slows down as it arrives (the OSC then settles
    without overshoot); full speed from `OSC_DELTA_M / gain` away.
    """
    return _bounded(gain * (np.asarray(target_xy, dtype=float) - eef_xy) / OSC_DELTA_M)


def block_yaw(quat_wxyz: np.ndarray) -> float:
    """The block's yaw (rad) from its w-x-y-z quaternion, folded into [-pi/4, pi/4) (a cube)."""
    w, x, y, z = (float(q) for q in quat_wxyz)
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return float((yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4)


def _carrot(path: list[np.ndarray], point: np.ndarray, lookahead_m: float) -> tuple[np.ndarray, float]:
    """The point `lookahead_m` ahead of `point`'s projection on a polyline, and the path left (m)."""
    lengths = [float(np.linalg.norm(path[j + 1] - path[j])) for j in range(len(path) - 1)]
    best_dist, seg, along = np.inf, 0, 0.0
    for j, length in enumerate(lengths):
        t = float(np.clip((point - path[j]) @ (path[j + 1] - path[j]) / max(length**2, 1e-12), 0.0, 1.0))
        dist = float(np.linalg.norm(point - (path[j] + t * (path[j + 1] - path[j]))))
        if dist < best_dist - 1e-9:
            best_dist, seg, along = dist, j, t * length
    remaining = sum(lengths[seg:]) - along
    ahead = along + lookahead_m
    for j in range(seg, len(lengths)):
        if ahead <= lengths[j]:
            return path[j] + _unit(path[j + 1] - path[j]) * ahead, remaining
        ahead -= lengths[j]
    return path[-1].copy(), remaining


@dataclass
class PushLeg:
    """Push the block on one face (`PUSH_FACES`) along a path of block-centre xy points (m)."""

    face: str
    path: list[np.ndarray]
    tol_m: float = 0.005
    """The leg is done when the block centre is this close to the path's end (m)."""

    def __post_init__(self) -> None:
        if self.face not in PUSH_FACES:
            raise ValueError(f"unknown push face {self.face!r}; expected one of {PUSH_FACES}")
        self.path = [np.asarray(p, dtype=float) for p in self.path]


@dataclass
class FacePusher:
    """A stateful (dx, dy) controller for ObstaclePushEnv pushing the block through `legs`.

    Call it with each observation (21,); it returns the next action in [-1, 1]. Between legs,
    and whenever the gripper is not behind the face it must push, it goes around the block
    first. After the last leg it holds the gripper just behind the block.
    """

    legs: list[PushLeg]
    lookahead_m: float = 0.03
    """Pure-pursuit carrot distance along the block's path (m)."""
    slow_m: float = 0.04
    """Within this much path (m) of a leg's end the push speed ramps down."""
    yaw_gain_m_per_rad: float = 0.03
    """Contact offset along the face per radian of block yaw, turning the block back."""
    contact_gain: float = 0.3
    """Per-step share of the contact's sideways offset that is corrected while pushing."""
    standoff_m: float = 0.055
    """Gripper site to block centre, per axis, on the way around the block (m)."""
    leg: int = 0
    route: list[np.ndarray] = field(default_factory=list)
    hold: np.ndarray | None = None

    @property
    def done(self) -> bool:
        """Whether the last leg is pushed through and the gripper now holds behind the block."""
        return self.hold is not None

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        block = np.asarray(obs[:2], dtype=float)
        eef = np.asarray(obs[7:9], dtype=float)
        while self.leg < len(self.legs) - 1 and self._leg_finished(self.legs[self.leg], block):
            self.leg += 1
            self.route = []
        leg = self.legs[self.leg]
        if self.route or not self._behind(block, eef, leg.face):
            action = self._go_around(block, eef, leg.face)
        else:
            action = self._push(block, eef, block_yaw(obs[3:7]), leg)
        if obs[20] > 0.005:
            # Just after reset the fingers are still closing and the lower (+y) fingertip
            # catches the table if the gripper moves toward -y.
            action = np.array([action[0], max(float(action[1]), 0.0)])
        return action

    def _leg_finished(self, leg: PushLeg, block: np.ndarray) -> bool:
        push = -FACE_NORMALS[leg.face]
        return bool(np.linalg.norm(block - leg.path[-1]) < leg.tol_m or (leg.path[-1] - block) @ push <= 0.003)

    def _behind(self, block: np.ndarray, eef: np.ndarray, face: str) -> bool:
        """Whether the gripper is on `face`'s side of the block, near enough its centre line."""
        normal = FACE_NORMALS[face]
        rel = eef - block
        along = float(rel @ normal) - FACE_CONTACT_M[face]
        lateral = float(rel @ _perp(normal)) - FACE_LATERAL_M[face]
        return along > -0.006 and abs(lateral) < 0.02 + 0.5 * max(along, 0.0)

    def _go_around(self, block: np.ndarray, eef: np.ndarray, face: str) -> np.ndarray:
        """Follow (planning it first if needed) the route to `face`: full speed through the
        intermediate points, slowing into the last one."""
        if not self.route:
            self.route = self._route_around(block, eef, face)
        while len(self.route) > 1 and np.linalg.norm(self.route[0] - eef) < 0.012:
            self.route.pop(0)
        if len(self.route) == 1 and np.linalg.norm(self.route[0] - eef) < 0.01:
            self.route = []
            return self._approach(block, eef, face)
        if len(self.route) > 1:  # pass through at full speed
            return _bounded(_unit(self.route[0] - eef) * 1.0e3)
        return goto_action(self.route[0], eef, gain=2.0)

    def _approach(self, block: np.ndarray, eef: np.ndarray, face: str) -> np.ndarray:
        """Close in on the contact point of `face` (the route around has just ended)."""
        normal = FACE_NORMALS[face]
        return goto_action(block + normal * FACE_CONTACT_M[face], eef, gain=1.0)

    def _route_around(self, block: np.ndarray, eef: np.ndarray, face: str) -> list[np.ndarray]:
        """Gripper waypoints from where it is to just outside `face`, clear of the block's corners."""
        d = self.standoff_m
        target = FACE_NORMALS[face]
        rel = eef - block
        here = max(FACE_NORMALS, key=lambda k: float(FACE_NORMALS[k] @ rel))
        here_n = FACE_NORMALS[here]
        route: list[np.ndarray] = []
        if float(here_n @ target) < -0.5:  # the opposite face: round the -x side (or the +y side)
            via = np.array([-1.0, 0.0]) if abs(target[0]) < 0.5 else np.array([0.0, 1.0])
            if float(rel @ here_n) < d - 0.01:
                route.append(block + here_n * (d - 0.01) + _perp(here_n) * float(rel @ _perp(here_n)))
            route.append(block + (here_n + via) * d)
            route.append(block + (via + target) * d)
        elif here != face:  # an adjacent face: back off if touching, then round the corner closely
            here_contact = FACE_CONTACT_M.get(here, FACE_CONTACT_M["-x"])
            if float(rel @ here_n) < here_contact + 0.008:
                route.append(eef + here_n * 0.02)
            x_face, y_face = (here, face) if abs(here_n[0]) > 0.5 else (face, here)
            route.append(
                block
                + FACE_NORMALS[x_face] * (FACE_CONTACT_M.get(x_face, FACE_CONTACT_M["-x"]) + 0.015)
                + FACE_NORMALS[y_face] * (FACE_CONTACT_M[y_face] + 0.009)
            )
        route.append(block + target * (FACE_CONTACT_M[face] + 0.012) + _perp(target) * FACE_LATERAL_M[face])
        return route

    def _push(self, block: np.ndarray, eef: np.ndarray, yaw: float, leg: PushLeg) -> np.ndarray:
        """Push on the leg's face toward a carrot on its path; hold once the goal is reached."""
        normal = FACE_NORMALS[leg.face]
        push, tangent = -normal, _perp(normal)
        end = leg.path[-1]
        ahead = float((end - block) @ push)
        last = leg is self.legs[-1]
        if last and (ahead <= 0.002 or np.linalg.norm(end - block) < 0.003):
            # At (or past) the goal along the push: hold the gripper just behind the block.
            if self.hold is None:
                self.hold = block + normal * (FACE_CONTACT_M[leg.face] + 0.004)
            return goto_action(self.hold, eef)
        self.hold = None
        carrot, remaining = _carrot(leg.path, block, self.lookahead_m)
        direction = _unit(carrot - block)
        max_angle = FACE_MAX_ANGLE_RAD[leg.face]
        if float(direction @ push) < np.cos(max_angle):  # keep inside the face's friction cone
            side = float(np.sign(direction @ tangent)) or 1.0
            direction = push * np.cos(max_angle) + tangent * side * np.sin(max_angle)
        speed = STEP_M_PER_UNIT * float(np.clip(min(remaining, ahead) / self.slow_m, 0.15, 1.0))
        # Where the fingers should touch: the face centre, moved against the block's yaw (an
        # offset +c along `tangent` turns the block by +yaw).
        yaw_gain = self.yaw_gain_m_per_rad if leg.face == "-x" else 0.0  # sideways pushes are short
        offset = FACE_LATERAL_M[leg.face] - yaw_gain * yaw
        want = block + normal * FACE_CONTACT_M[leg.face] + tangent * float(np.clip(offset, -0.012, 0.012))
        gap = float((eef - want) @ normal)
        if gap > 0.012:  # not touching yet: line up with the contact point on the way in
            return goto_action(want + normal * max(gap - 0.03, 0.0), eef)
        # In contact the block moves with the fingers (friction): steer by the push direction,
        # gently re-centre the fingers on the face and keep them pressed to it.
        error = want - eef
        gain = self.contact_gain if leg.face == "-x" else 0.5
        correction = gain * tangent * float(error @ tangent) + 0.5 * normal * float(error @ normal)
        return velocity_action(speed * direction + correction)


def _length(path: list[np.ndarray]) -> float:
    """Length (m) of a polyline."""
    return float(np.sum(np.linalg.norm(np.diff(np.asarray(path), axis=0), axis=1)))


def _plan_side(block: np.ndarray, goal: np.ndarray, side: float) -> tuple[list[PushLeg], float]:
    """Legs passing the obstacle on `side` (+1: +y, -1: -y), and a rough step count for them."""
    ox = float(geo.push_obstacle_center()[0])
    reach_x = float(geo.OBSTACLE_HALF_SIZE[0] + geo.BLOCK_HALF_SIZE[0]) + OBSTACLE_MARGIN_M
    before = np.array([ox - reach_x, side * PASS_Y_M])
    after = np.array([ox + reach_x, side * PASS_Y_M])
    legs: list[PushLeg] = []
    steps = 5.0  # reaching the block
    start = block
    # Sideways first if a forward push cannot bring the block out to the pass line in time.
    shortfall = side * (before[1] - block[1]) - SIDEWAYS_PER_FORWARD[side] * (before[0] - block[0])
    if shortfall > 0.0:
        start = np.array([block[0], block[1] + side * (shortfall + 0.008)])
        legs.append(PushLeg("-y" if side > 0 else "+y", [block, start], tol_m=0.006))
        steps += 20.0 + (shortfall + 0.008) / 0.01
    if side * goal[1] >= PASS_Y_M:  # the goal is beyond the pass line: straight on
        path = [start, before, goal]
    else:
        back = -side  # the way back toward (or across) y = 0
        room = max(goal[0] - after[0], 0.0) * SIDEWAYS_PER_FORWARD[back]
        if abs(goal[1] - after[1]) <= room:
            path = [start, before, after, goal]
        else:  # finish with a sideways push from the pass side at the goal's x
            corner = np.array([max(goal[0], after[0]), after[1] + back * room])
            path = [start, before, after, corner] if corner[0] - after[0] > 0.01 else [start, before, corner]
            face = "+y" if side > 0 else "-y"
            legs.append(PushLeg("-x", path, tol_m=0.008))
            legs.append(PushLeg(face, [corner, goal]))
            return legs, steps + _length(path) / 0.013 + 10.0 + float(np.linalg.norm(goal - corner)) / 0.01
    legs.append(PushLeg("-x", path))
    return legs, steps + _length(path) / 0.013


def plan_push(block_xy: np.ndarray, goal_xy: np.ndarray, side: float | None = None) -> list[PushLeg]:
    """Legs pushing the block from `block_xy` around the obstacle to `goal_xy` (world xy, m).

    The block passes the obstacle at |y| = `PASS_Y_M` on `side` (+1 or -1; by default the side
    with the fewer estimated steps), pushed forward on its -x face. Where a forward push cannot
    move it sideways far enough (`SIDEWAYS_PER_FORWARD`), a sideways push on the +y or -y face
    comes first (before the obstacle) or last (at the goal's x).
    """
    block = np.asarray(block_xy, dtype=float)
    goal = np.asarray(goal_xy, dtype=float)
    if side is not None:
        return _plan_side(block, goal, float(np.sign(side)))[0]
    plans = [_plan_side(block, goal, s) for s in (1.0, -1.0)]
    return min(plans, key=lambda plan: plan[1])[0]


def push_around_obstacle(
    env: Any, goal_xy: np.ndarray, side: float | None = None, max_steps: int | None = None
) -> list[np.ndarray]:
    """Push the block of an (already reset) ObstaclePushEnv around the obstacle to `goal_xy`.

    `goal_xy` is the block centre's goal (world xy, m); `side` forces the side the block passes
    the obstacle on (+1: +y, -1: -y). Returns the observations (21,) before the first step and
    after every step; stops at the episode's end (or after `max_steps`).
    """
    task = env.unwrapped
    obs = task._observe()
    pusher = FacePusher(plan_push(obs[:2].astype(float), np.asarray(goal_xy, dtype=float), side))
    observations = [obs]
    for _ in range(max_steps if max_steps is not None else task.max_episode_steps):
        obs, _, terminated, truncated, _ = env.step(pusher(obs).astype(np.float32))
        observations.append(obs)
        if terminated or truncated:
            break
    return observations


GRASP_CLOSE_STEPS = 5
"""Control steps with the gripper closing on the block before lifting it."""
HELD_BLOCK_BELOW_SITE_M = 0.008
"""A grasped block's centre sits about this far below the gripper site (m)."""


def pick_and_place_script(
    env: Any, target_xyz: np.ndarray, hold_steps: int | None = None, trace: list[np.ndarray] | None = None
) -> bool:
    """Grasp the block of an (already reset) PickAndPlaceEnv, carry it to `target_xyz`, hold it.

    The gripper site goes down to the block centre with the fingers open, closes on it for
    `GRASP_CLOSE_STEPS` steps, then carries it so that the block centre goes to `target_xyz`
    (world xyz, m) and holds it there until the episode ends (or for `hold_steps` steps once
    there). The env keeps the gripper inside `reach_box()`, so a target beyond it is not
    reached. Appends the block's xyz after every step to `trace` when given. Returns whether
    the block ends within `SUBGOAL_THRESHOLD_M` of the target and off the table.
    """
    task = env.unwrapped
    target = np.asarray(target_xyz, dtype=float)
    obs = task._observe()
    limit = task.max_episode_steps
    steps = 0

    def step(move: np.ndarray, grip: float) -> bool:
        nonlocal obs, steps
        obs, _, terminated, truncated, _ = env.step(np.concatenate([move, [grip]]).astype(np.float32))
        steps += 1
        if trace is not None:
            trace.append(obs[:3].astype(float))
        return bool(terminated or truncated) or steps >= limit

    def toward(site_target: np.ndarray, gain: float = 1.5) -> np.ndarray:
        return np.clip(gain * (site_target - obs[7:10]) / OSC_DELTA_M, -1.0, 1.0)

    # Down to the block centre with the fingers open.
    for _ in range(12):
        if np.linalg.norm(obs[7:10] - obs[:3]) < 0.005:
            break
        if step(toward(obs[:3].astype(float)), -1.0):
            return False
    grasp_at = obs[:3].astype(float)
    for _ in range(GRASP_CLOSE_STEPS):
        if step(toward(grasp_at), 1.0):
            return False
    site_target = target + np.array([0.0, 0.0, HELD_BLOCK_BELOW_SITE_M])
    held = 0
    while True:
        near = float(np.linalg.norm(site_target - obs[7:10])) < 0.03
        if step(toward(site_target, gain=1.0 if near else 1.5), 1.0):
            break
        if np.linalg.norm(obs[:3] - target) < 0.01:
            held += 1
            if hold_steps is not None and held >= hold_steps:
                break
    block = obs[:3].astype(float)
    lifted = block[2] > geo.BLOCK_REST_Z + 0.02
    return bool(lifted and np.linalg.norm(block - target) < geo.SUBGOAL_THRESHOLD_M)

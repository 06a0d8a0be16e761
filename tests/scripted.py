"""Scripted Sawyer controllers that show the tasks are solvable (`tests/test_tasks.py`).

Obstacle push (`silo/ObstaclePush-v2`): `push_around_obstacle` pushes the block around the
obstacle to a goal inside one 50-step episode. The closed gripper is a pusher 4.4 cm wide across
y and 1 cm thick across x (two finger pads with a 1.3 cm gap between them), held pointing
straight down, so the block is pushed on one *face* at a time (`FacePusher`): on its -x face to
carry it forward, steering it sideways by friction (the block follows the fingers' sideways
motion only inside a narrow friction cone, `SIDEWAYS_PER_FORWARD`), and on its +y or -y face
for pure sideways pushes. While it pushes, the gripper is kept at the face centre and slows
down near the end of each leg; between faces it takes the quickest way around the block and
the obstacle (5 cm tall: the fingers cannot pass over it), over the corners of their
footprints grown by the fingers' (`route_around`). `plan_push` picks the legs: the block passes
the obstacle on one side with its footprint at least `OBSTACLE_MARGIN_M` outside the
obstacle's; where a forward push cannot steer it out to that line in time, a sideways push
comes first, and where the goal is behind the obstacle, one comes last. The pusher re-plans from
where the block really is after each leg, and as soon as a forward push falls behind.

How far this gets in 50 steps (measured on 100 episodes not used while tuning it: seeds
300-399, goals uniform in x [0.22, 0.30] and y [-0.10, 0.10]): the block ends within 2 cm of
the goal without touching the obstacle in 95 of them (390 of 400 with the three sets it was
tuned on), first coming within 2 cm at step 37 (median; 17-50). Both sides work alike (the
gripper moves 1.7 cm per step along x or y). Nearly every start needs the sideways push first
(those less than ~1.6 cm from y = 0), and a goal less than 2.2-4.2 cm from y = 0 (the nearer
the obstacle in x, the more) needs the last one as well; 22 of the 25 episodes planned with
both made it, and 73 of the 75 others. Of the 5 failures, 3 ran out of steps (the block
2.6-3.7 cm from the goal; two of them had both sideways pushes) and in 2 the block, turned by
17-36 degrees, grazed the obstacle's corner. The most the block turned in a successful episode
was 5 degrees in the median one (14 at the 90th percentile, 32 at worst).

Pick-and-place: `pick_and_place_script` grasps the block at the table centre, lifts it, carries
it to a target and holds it there.

All positions are world metres; actions follow the task envs (5 cm of OSC target per unit).
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from silo.envs import geometry as geo

OSC_DELTA_M = 0.05
"""A unit action moves the OSC position target by 5 cm (as in `silo.envs.tasks`)."""
STEP_M_PER_UNIT = 0.017
"""Steady gripper speed per unit action at the push height: 1.6-1.7 cm per 20 Hz control step
along +-x and +-y alike, at each of 9 places tried from x = -0.07 to 0.22 (about half of it in
the first step from rest), drifting under 0.05 cm per step across the commanded direction."""
GRIPPER_HALF_XY = np.array([0.005, 0.022])
"""Half-extents (m) of the closed fingers' footprint about the gripper site: 1 cm thick across x,
4.4 cm across y, symmetric about the site (from the finger geoms: two pads 0.7-2.2 cm either
side of it, so with a 1.3 cm gap between them). The fingers are closed 5 steps after a reset;
their tips are 1.1 cm above the table and touch it in none of the 8 directions of full-speed
motion tried from the start pose (the push height held to 1.5 mm)."""
OBSTACLE_MARGIN_M = 0.007
"""The planned path keeps the (unturned) block's footprint this far outside the obstacle's; a
block turned by 10 degrees while pushed reaches 0.3 cm further out."""
PASS_Y_M = float(geo.OBSTACLE_HALF_SIZE[1] + geo.BLOCK_HALF_SIZE[1]) + OBSTACLE_MARGIN_M
"""|y| of the block centre while it passes the obstacle (0.04 touches it when unturned). The
fingers pushing it are then 0.5 cm clear of the obstacle, which (5 cm tall) they cannot pass over."""
_OBSTACLE_XY = geo.push_obstacle_center()[:2]
PASS_X_M = (
    float(_OBSTACLE_XY[0] - geo.OBSTACLE_HALF_SIZE[0] - geo.BLOCK_HALF_SIZE[0]) - OBSTACLE_MARGIN_M,
    float(_OBSTACLE_XY[0] + geo.OBSTACLE_HALF_SIZE[0] + geo.BLOCK_HALF_SIZE[0] + 2 * GRIPPER_HALF_XY[0]) + 0.003,
)
"""Block-centre x between which it must be at |y| >= `PASS_Y_M`: from where its footprint comes
within the margin of the obstacle's until the fingers pushing its -x face are 3 mm past it."""
SIDEWAYS_PER_FORWARD = 0.25
"""How far (m) a forward push on the -x face can be relied on to move the block sideways (either
way, the same) per metre forward. The block follows the fingers' sideways motion only inside a
narrow friction cone: moving 15 degrees off the push direction the fingers take it along at
12-14 degrees, at 30 degrees at 22-23 degrees while sliding 1.4 mm per step along the face, and
at 40-50 degrees at no more than 24-27. `FacePusher` pushes along paths planned at 0.25, 0.3,
0.4 and 0.5 per metre achieved 0.20-0.23, 0.23-0.28, 0.32-0.36 and 0.35-0.41 over the first
11 cm (the last in 6 more steps, turning the block by up to 32 degrees)."""

FACE_NORMALS: dict[str, np.ndarray] = {
    "-x": np.array([-1.0, 0.0]),
    "+x": np.array([1.0, 0.0]),
    "+y": np.array([0.0, 1.0]),
    "-y": np.array([0.0, -1.0]),
}
"""Outward normal (xy) of each block face; pushing on a face moves the block along -normal."""
PUSH_FACES = ("-x", "+y", "-y")
FACE_CONTACT_M: dict[str, float] = {
    face: float(geo.BLOCK_HALF_SIZE[0] + GRIPPER_HALF_XY[0 if face[1] == "x" else 1]) for face in FACE_NORMALS
}
"""Gripper site to block centre, along the face normal, when the closed fingers touch the face:
0.025 on the x faces, 0.042 on the y faces (measured 24.6-24.9 mm and 41.6-41.9 mm)."""
FACE_MAX_ANGLE_RAD: dict[str, float] = {"-x": np.deg2rad(45.0), "+y": np.deg2rad(15.0), "-y": np.deg2rad(15.0)}
"""Largest angle between the gripper's motion and the face's push direction (on the -x face
more than the friction cone, so that a block lagging behind its path is steered back hard)."""
ROUTE_CLEARANCE_M = 0.006
"""On the way around the block (or the obstacle) the fingers stay this far from it; the OSC
gripper lags a step or two behind its target, so corners are taken a little wide."""
ROUTE_TURN_M = 0.006
"""Gripper speed (m per step) at a corner of the way around (at full speed it overshot a corner
by 3.3 cm before turning)."""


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


def goto_action(target_xy: np.ndarray, eef_xy: np.ndarray, share: float = 0.5) -> np.ndarray:
    """(dx, dy) action covering `share` of the way to an absolute gripper position per step.

    The gripper slows down as it arrives (the OSC then settles without overshoot).
    """
    return velocity_action(share * (np.asarray(target_xy, dtype=float) - eef_xy))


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


# -- getting around the block and the obstacle ---------------------------------------------------


Box = tuple[np.ndarray, np.ndarray]
"""(centre xy, half-sizes xy) of an axis-aligned rectangle the gripper site must stay out of."""


def gripper_keepout(block_xy: np.ndarray, yaw: float, clearance_m: float = ROUTE_CLEARANCE_M) -> list[Box]:
    """Where the gripper site must not go: the (turned) block's and the obstacle's footprints
    grown by the fingers' footprint and `clearance_m`."""
    block_half = geo.BLOCK_HALF_SIZE[:2] * (abs(np.cos(yaw)) + abs(np.sin(yaw)))
    grow = GRIPPER_HALF_XY + clearance_m
    return [
        (np.asarray(block_xy, dtype=float), block_half + grow),
        (_OBSTACLE_XY.copy(), geo.OBSTACLE_HALF_SIZE[:2] + grow),
    ]


def _inside(point: np.ndarray, box: Box) -> bool:
    return bool(np.all(np.abs(point - box[0]) < box[1] - 1e-9))


def _crosses(p: np.ndarray, q: np.ndarray, box: Box) -> bool:
    """Whether the segment p-q passes through the box's interior (running along an edge does not)."""
    t0, t1 = 0.0, 1.0
    d = q - p
    for k in range(2):
        lo, hi = box[0][k] - box[1][k], box[0][k] + box[1][k]
        if abs(d[k]) < 1e-12:
            if not lo + 1e-9 < p[k] < hi - 1e-9:
                return False
            continue
        ta, tb = sorted(((lo - p[k]) / d[k], (hi - p[k]) / d[k]))
        t0, t1 = max(t0, ta), min(t1, tb)
        if t1 - t0 <= 1e-9:
            return False
    return True


def _travel_steps(p: np.ndarray, q: np.ndarray) -> float:
    """Control steps a full-speed move from p to q takes (x and y move at once)."""
    return float(np.max(np.abs(q - p) / STEP_M_PER_UNIT))


def route_around(start: np.ndarray, goal: np.ndarray, boxes: list[Box]) -> list[np.ndarray]:
    """The quickest gripper path from `start` to `goal` outside `boxes`: its waypoints after
    `start`, ending with `goal` (shortest path over the boxes' corners, counted in steps).

    A start inside a box first leaves it the shortest way; a goal that cannot be reached
    without crossing a box is returned alone.
    """
    route: list[np.ndarray] = []
    for box in boxes:
        if _inside(start, box):  # touching the block: back off first
            rel = start - box[0]
            k = int(np.argmin(box[1] - np.abs(rel)))
            exit_point = start.copy()
            exit_point[k] = box[0][k] + np.sign(rel[k] or 1.0) * (box[1][k] + 0.001)
            route.append(exit_point)
            start = exit_point
    nodes = [start, np.asarray(goal, dtype=float)]
    for center, half in boxes:
        for sx in (-1.0, 1.0):
            for sy in (-1.0, 1.0):
                corner = center + np.array([sx, sy]) * (half + 0.001)
                if not any(_inside(corner, box) for box in boxes):
                    nodes.append(corner)
    # Dijkstra; a small cost per waypoint prefers fewer turns.
    best = {0: 0.0}
    previous: dict[int, int] = {}
    queue = [(0.0, 0)]
    done: set[int] = set()
    while queue:
        cost, i = heapq.heappop(queue)
        if i in done:
            continue
        done.add(i)
        if i == 1:
            break
        for j in range(1, len(nodes)):
            if j in done or any(_crosses(nodes[i], nodes[j], box) for box in boxes):
                continue
            new = cost + _travel_steps(nodes[i], nodes[j]) + 0.5
            if new < best.get(j, np.inf):
                best[j], previous[j] = new, i
                heapq.heappush(queue, (new, j))
    if 1 not in previous:
        return [*route, nodes[1]]
    path, i = [], 1
    while i != 0:
        path.append(nodes[i])
        i = previous[i]
    return [*route, *reversed(path)]


# -- pushing -------------------------------------------------------------------------------------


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
    (and the obstacle) first. After the last leg it holds the gripper just behind the block (or
    where it is, where that would be next to the obstacle).
    With a `goal` it re-plans (`plan_push`, passing the obstacle on `side`) from where the block
    really is after every leg but the last, and as soon as a forward push falls too far behind
    the sideways offset it needs to clear the obstacle.
    """

    legs: list[PushLeg]
    goal: np.ndarray | None = None
    side: float | None = None
    lookahead_m: float = 0.02
    """Pure-pursuit carrot distance along the block's path (m)."""
    slow_m: float = 0.03
    """Within this much path (m) of a leg's end the push speed ramps down."""
    sideways_slow_m: float = 0.025
    """The same for a sideways push before the obstacle (overshooting it is harmless)."""
    contact_gain: float = 0.3
    """Per-step share of the contact's sideways offset that is corrected while pushing."""
    behind_schedule_ratio: float = 1.5 * SIDEWAYS_PER_FORWARD
    """A forward push re-plans when clearing the obstacle would take more sideways per forward."""
    leg: int = 0
    route: list[np.ndarray] = field(default_factory=list)
    route_from: np.ndarray | None = None
    route_block: np.ndarray | None = None
    hold: np.ndarray | None = None

    @classmethod
    def for_goal(cls, block_xy: np.ndarray, goal_xy: np.ndarray, side: float | None = None) -> FacePusher:
        """A pusher bringing the block from `block_xy` to `goal_xy`, re-planning as it goes."""
        block = np.asarray(block_xy, dtype=float)
        goal = np.asarray(goal_xy, dtype=float)
        side, legs = _best_plan(block, goal, side)
        return cls(legs, goal=goal, side=side)

    @property
    def done(self) -> bool:
        """Whether the last leg is pushed through and the gripper now holds behind the block."""
        return self.hold is not None

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        block = np.asarray(obs[:2], dtype=float)
        eef = np.asarray(obs[7:9], dtype=float)
        yaw = block_yaw(obs[3:7])
        for _ in range(3):
            if self.leg < len(self.legs) - 1 and self._leg_finished(self.legs[self.leg], block):
                self._next_leg(block)
            elif self._behind_schedule(block):
                self._replan(block)
            else:
                break
        leg = self.legs[self.leg]
        ahead = float((leg.path[-1] - block) @ -FACE_NORMALS[leg.face])
        if self.leg == len(self.legs) - 1 and (ahead <= 0.002 or np.linalg.norm(leg.path[-1] - block) < 0.003):
            # At (or past) the goal along the push: hold the gripper just behind the block (or
            # where it is, if that is not behind it or next to the obstacle).
            if self.hold is None:
                self.hold = eef.copy()
                behind = block + FACE_NORMALS[leg.face] * (FACE_CONTACT_M[leg.face] + 0.004)
                if self._behind(block, eef, leg.face) and not _inside(behind, gripper_keepout(block, 0.0)[1]):
                    self.hold = behind
            return goto_action(self.hold, eef)
        self.hold = None
        if self.route or not self._behind(block, eef, leg.face):
            around = self._go_around(block, yaw, eef, leg.face)
            if around is not None:
                return around
        return self._push(block, eef, leg)

    def _next_leg(self, block: np.ndarray) -> None:
        if self.goal is not None:
            self._replan(block)
        else:
            self.leg += 1
            self.route = []

    def _replan(self, block: np.ndarray) -> None:
        assert self.goal is not None
        self.side, self.legs = _best_plan(block, self.goal, self.side, min_sideways_m=REPLAN_MIN_SIDEWAYS_M)
        self.leg = 0
        self.route = []

    def _leg_finished(self, leg: PushLeg, block: np.ndarray) -> bool:
        push = -FACE_NORMALS[leg.face]
        return bool(np.linalg.norm(block - leg.path[-1]) < leg.tol_m or (leg.path[-1] - block) @ push <= 0.003)

    def _behind_schedule(self, block: np.ndarray) -> bool:
        """Whether a forward push can no longer bring the block out to the pass line in time."""
        if self.goal is None or self.side is None or self.legs[self.leg].face != "-x":
            return False
        if not block[0] < PASS_X_M[0] - 0.005:
            return False
        shortfall = PASS_Y_M - self.side * block[1]
        return bool(shortfall > self.behind_schedule_ratio * (PASS_X_M[0] - block[0]) + 0.002)

    def _behind(self, block: np.ndarray, eef: np.ndarray, face: str) -> bool:
        """Whether the gripper is on `face`'s side of the block, near enough its centre line."""
        normal = FACE_NORMALS[face]
        rel = eef - block
        along = float(rel @ normal) - FACE_CONTACT_M[face]
        lateral = float(rel @ _perp(normal))
        return along > -0.006 and abs(lateral) < 0.015 + 0.5 * max(along, 0.0)

    def _go_around(self, block: np.ndarray, yaw: float, eef: np.ndarray, face: str) -> np.ndarray | None:
        """Follow (planning it first if needed) the route to `face`: fast through the
        intermediate points (slowing to turn), slowing into the last one. None where the way
        in to the face is next to the obstacle but the gripper is on that side already (push
        from there); no motion where it is not."""
        if not self.route or self.route_block is None or np.linalg.norm(block - self.route_block) > 0.005:
            boxes = gripper_keepout(block, yaw)
            normal = FACE_NORMALS[face]
            approach = block + normal * (float(np.abs(normal) @ boxes[0][1]) + 0.002)
            if _inside(approach, boxes[1]):
                return None if float((eef - block) @ normal) > FACE_CONTACT_M[face] - 0.006 else np.zeros(2)
            self.route, self.route_block = route_around(eef, approach, boxes), block.copy()
            self.route_from = eef.copy()
        while len(self.route) > 1:
            assert self.route_from is not None
            incoming = _unit(self.route[0] - self.route_from)
            if (eef - self.route[0]) @ incoming > -0.003:
                self.route_from = self.route.pop(0)  # (about) passed: on to the next
            else:
                break
        if len(self.route) == 1 and np.linalg.norm(self.route[0] - eef) < 0.008:
            self.route = []
            return self._approach(block, eef, face)
        if len(self.route) > 1:  # pass through, slow enough to turn there
            gap = float(np.linalg.norm(self.route[0] - eef))
            return velocity_action(_unit(self.route[0] - eef) * min(STEP_M_PER_UNIT, ROUTE_TURN_M + 0.8 * gap))
        return goto_action(self.route[0], eef, share=0.8)

    def _approach(self, block: np.ndarray, eef: np.ndarray, face: str) -> np.ndarray:
        """Close in on the contact point of `face` (the route around has just ended)."""
        normal = FACE_NORMALS[face]
        return goto_action(block + normal * FACE_CONTACT_M[face], eef)

    def _push(self, block: np.ndarray, eef: np.ndarray, leg: PushLeg) -> np.ndarray:
        """Push on the leg's face toward a carrot on its path."""
        normal = FACE_NORMALS[leg.face]
        push, tangent = -normal, _perp(normal)
        ahead = float((leg.path[-1] - block) @ push)
        last = leg is self.legs[-1]
        carrot, remaining = _carrot(leg.path, block, self.lookahead_m)
        direction = _unit(carrot - block)
        max_angle = FACE_MAX_ANGLE_RAD[leg.face]
        if float(direction @ push) < np.cos(max_angle):  # keep inside the face's friction cone
            side = float(np.sign(direction @ tangent)) or 1.0
            direction = push * np.cos(max_angle) + tangent * side * np.sin(max_angle)
        slow_m = self.slow_m if last or leg.face == "-x" else self.sideways_slow_m
        speed = STEP_M_PER_UNIT * float(np.clip(min(remaining, ahead) / slow_m, 0.15, 1.0))
        # The fingers touch the face centre: off centre, a turned block's leading corner can slip
        # into the 1.3 cm gap between the two fingers, which then turn it further.
        want = block + normal * FACE_CONTACT_M[leg.face]
        gap = float((eef - want) @ normal)
        if gap > 0.012:  # not touching yet: line up with the contact point on the way in
            return goto_action(want + normal * max(gap - 0.03, 0.0), eef, share=0.8)
        # In contact the block moves with the fingers (friction): steer by the push direction,
        # gently re-centre the fingers on the face and keep them pressed to it.
        error = want - eef
        correction = tangent * self.contact_gain * float(error @ tangent)
        return velocity_action(speed * direction + correction + 0.5 * normal * float(error @ normal))


# -- planning ------------------------------------------------------------------------------------

EASY_SIDEWAYS_PER_FORWARD = 0.12
"""Sideways per forward of the planned path where a sideways push takes the rest: one is then
pushed a few centimetres further (a step or two at 1.5 cm per step), which spares the forward
push steering at the edge of its friction cone."""
FORWARD_M_PER_STEP = 0.014
SIDEWAYS_M_PER_STEP = 0.012
FACE_CHANGE_STEPS = 8.0
"""Rough step counts for comparing plans: pushes run at up to 1.6 cm per step but slow down near
their ends, and going around the block from one face to the next took 5-10 steps."""
MIN_SIDEWAYS_M = 0.003
"""A sideways shortfall below this is left to the forward push's steering (a sideways push before
the obstacle costs two trips around the block, some 20 steps)."""
REPLAN_MIN_SIDEWAYS_M = 0.006
"""The same when re-planning a plan already under way (which then keeps to its first choices)."""


def _length(path: list[np.ndarray]) -> float:
    """Length (m) of a polyline."""
    return float(np.sum(np.linalg.norm(np.diff(np.asarray(path), axis=0), axis=1)))


def _upper_hull(points: list[np.ndarray]) -> list[np.ndarray]:
    """The upper convex hull of points sorted by x (first and last kept)."""
    hull: list[np.ndarray] = []
    for p in points:
        while len(hull) >= 2:
            a, b = hull[-2], hull[-1]
            if (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]) >= 0.0:  # b on or below a-p
                hull.pop()
            else:
                break
        hull.append(p)
    return hull


def _lowest_start(block: np.ndarray, targets: list[np.ndarray], ratio: float) -> float:
    """The least y (>= the block's) to push forward from so as to pass above every target point
    moving sideways by at most `ratio` per forward."""
    return max([float(block[1])] + [float(q[1] - ratio * (q[0] - block[0])) for q in targets])


def _reach_at(start: np.ndarray, gates: list[np.ndarray], x: float, ratio: float) -> tuple[float, float]:
    """The lowest and highest y a forward push from `start` can reach at `x`, passing above the
    gates and moving sideways by at most `ratio` per forward."""
    low = max([float(start[1] - ratio * (x - start[0]))] + [float(q[1] - ratio * (x - q[0])) for q in gates])
    return low, float(start[1] + ratio * (x - start[0]))


def _plan_side(
    block: np.ndarray, goal: np.ndarray, side: float, min_sideways_m: float = MIN_SIDEWAYS_M
) -> tuple[list[PushLeg], float]:
    """Legs passing the obstacle on `side` (+1: +y, -1: -y), and a rough step count for them.

    Worked in coordinates mirrored so that the pass side is +y: the forward push (on the -x
    face) may move the block sideways by `SIDEWAYS_PER_FORWARD` per metre and must keep it at
    y >= `PASS_Y_M` from `PASS_X_M[0]` to `PASS_X_M[1]`; what it cannot do is left to a
    sideways push first (outward, on the inner face) or last (at the goal's x). A sideways push
    that is needed anyway goes far enough for the forward push to steer by no more than
    `EASY_SIDEWAYS_PER_FORWARD` (a few more centimetres of it cost a step or two).
    """
    mirror = np.array([1.0, side])
    b, g = block * mirror, goal * mirror
    if g[0] - b[0] < 0.01:  # (re-planning) the block is already at the goal's x
        if abs(goal[1] - block[1]) > min_sideways_m:
            face = "-y" if goal[1] > block[1] else "+y"
            return [PushLeg(face, [block, np.array([block[0], goal[1]])])], FACE_CHANGE_STEPS
        return [PushLeg("-x", [block, goal])], 1.0
    gates = [np.array([x, PASS_Y_M]) for x in PASS_X_M if x > b[0] + 0.001]
    plans: list[tuple[list[PushLeg], float]] = []
    for reach_goal in (True, False):  # with the first sideways push alone, or with one last as well
        # The least sideways offset to start the forward push from, for the gates (and the goal).
        targets = [*gates, g] if reach_goal else gates
        start_y = _lowest_start(b, targets, SIDEWAYS_PER_FORWARD)
        if start_y - b[1] < min_sideways_m:
            start_y = b[1]
        else:
            start_y = _lowest_start(b, targets, EASY_SIDEWAYS_PER_FORWARD)
        start = np.array([b[0], start_y])
        # Where the forward push can end at the goal's x.
        low, high = _reach_at(start, gates, g[0], SIDEWAYS_PER_FORWARD)
        if low - g[1] > min_sideways_m or g[1] - high > min_sideways_m:
            low, high = _reach_at(start, gates, g[0], EASY_SIDEWAYS_PER_FORWARD)
        end = np.array([g[0], float(np.clip(g[1], low, high))])
        path = _upper_hull([start, *gates, end])
        legs: list[PushLeg] = []
        steps = 3.0 + _length(path) / FORWARD_M_PER_STEP
        if start_y > b[1]:
            legs.append(PushLeg("-y" if side > 0 else "+y", [block, start * mirror], tol_m=0.004))
            steps += 2 * FACE_CHANGE_STEPS - 3.0 + (start_y - b[1]) / SIDEWAYS_M_PER_STEP
        last = abs(end[1] - g[1]) > min_sideways_m
        legs.append(PushLeg("-x", [p * mirror for p in path], tol_m=0.008 if last else 0.005))
        if last:
            face = "-y" if goal[1] > end[1] * side else "+y"
            legs.append(PushLeg(face, [end * mirror, goal]))
            steps += FACE_CHANGE_STEPS + abs(end[1] - g[1]) / SIDEWAYS_M_PER_STEP
        plans.append((legs, steps))
    return min(plans, key=lambda plan: plan[1])


def _best_plan(
    block: np.ndarray, goal: np.ndarray, side: float | None, min_sideways_m: float = MIN_SIDEWAYS_M
) -> tuple[float, list[PushLeg]]:
    sides = (1.0, -1.0) if side is None else (float(np.sign(side)),)
    plans = [(s, *_plan_side(block, goal, s, min_sideways_m)) for s in sides]
    best = min(plans, key=lambda plan: plan[2])
    return best[0], best[1]


def plan_push(block_xy: np.ndarray, goal_xy: np.ndarray, side: float | None = None) -> list[PushLeg]:
    """Legs pushing the block from `block_xy` around the obstacle to `goal_xy` (world xy, m).

    The block passes the obstacle at |y| >= `PASS_Y_M` on `side` (+1 or -1; by default the
    side with the fewer estimated steps), pushed forward on its -x face. Where a forward push
    cannot move it sideways far enough (`SIDEWAYS_PER_FORWARD`), a sideways push on the +y or
    -y face comes first (before the obstacle) or last (at the goal's x).
    """
    return _best_plan(np.asarray(block_xy, dtype=float), np.asarray(goal_xy, dtype=float), side)[1]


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
    pusher = FacePusher.for_goal(obs[:2].astype(float), np.asarray(goal_xy, dtype=float), side)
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

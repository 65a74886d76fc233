"""Collision-free joint-space paths (OMPL RRT-Connect) and their timing (toppra).

Validity of a configuration: the hand keeps off the forearm (`Panda.self_collides`), every
collision sphere of the arm (and of the carried object's points, attached to the tool frame)
keeps clear of the obstacle cloud and above the table, and a
carried object that must stay level (its `level` axis, in the tool frame) keeps within
`max_tilt_deg` of vertical.
A straight joint-space segment is tried first; OMPL is asked only when it collides.
"""

from __future__ import annotations

import copy
import functools
import hashlib
import itertools
import logging

import numpy as np
import toppra as ta
import toppra.algorithm as ta_algo
import toppra.constraint as ta_constraint
from scipy.spatial import cKDTree

from rndf_planner.kinematics import FINGERTIP_RADIUS_M, Panda
from rndf_protocol.errors import InvalidArgument
from rndf_protocol.messages import transform_points

# toppra logs five INFO lines per parametrisation, hundreds an episode: nearly all of the planner's log
logging.getLogger("toppra").setLevel(logging.WARNING)

# Franka's published acceleration limits (rad/s^2); both limits are scaled for a gentle motion
ACCELERATION_LIMIT = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])


# the largest joint move between two checks of the arm along a motion (OMPL's own check steps by a
# fraction of the space's ~15 rad extent: 1 % of it let a shortcut through a thin wall, and 0.05
# rad let the arm graze one between two checks)
FREE_CHECK_STEP_RAD = 0.025
# the arm's links keep this far above the table (the fingertips may touch it: a grasp near it)
TABLE_CLEARANCE_M = 0.003
# a carried point keeps this far from every obstacle point, and this far above the table
CARRIED_CLEARANCE_M = 0.005
CARRIED_TABLE_CLEARANCE_M = 0.003
# clearances are measured only up to this (a bounded nearest-neighbour query is 10x faster)
CLEARANCE_HORIZON_M = 0.05
# between two configurations each carried point is taken to move along the straight line between
# its two positions; it really moves on an arc, bowed from that line by under 1 % of its length
# for the <= 0.05 rad steps checked, which this factor covers
ARC_ALLOWANCE = 1.1
# a point moving less than this between two checked configurations that both keep clear cannot
# have passed through anything: each end keeps CARRIED_CLEARANCE_M from every obstacle point
CARRIED_MIN_MOVE_M = 0.002


class Scene:
    def __init__(
        self,
        robot: Panda,
        obstacles: np.ndarray,
        table_height: float,
        carried: np.ndarray | None = None,
        margin: float = 0.01,
        level: np.ndarray | None = None,
        max_tilt_deg: float = 180.0,
    ) -> None:
        """`carried`: the held object's points, in the tool frame. A motion holding it is checked
        for them continuously, not only at the arm's checks: a mug on a 0.05 rad step moves up to
        4 cm, past a rack's 1 cm peg unseen (see `segment_valid`)."""
        self.robot = robot
        self.obstacles = obstacles
        self.tree = cKDTree(obstacles) if len(obstacles) else None
        self.table_height = table_height
        self.carried = carried  # (M, 3) points in the tool frame
        self.margin = margin
        self.level = level  # (3,) unit axis in the tool frame that must point up, or None
        self.min_level_cos = float(np.cos(np.radians(max_tilt_deg)))
        self.finger_width: float | None = None  # the gripper's opening on this motion, its fingertips checked too (`with_fingers`)

    def with_fingers(self, width: float) -> Scene:
        """This scene checking the fingertips too, at the opening `width` (m)."""
        scene = copy.copy(self)  # the obstacles' tree shared
        scene.finger_width = width
        return scene

    def _arm_valid(self, q: np.ndarray) -> bool:
        if self.robot.self_collides(q):
            return False
        poses = self.robot.links(q)
        if self.robot.below(poses, self.table_height + TABLE_CLEARANCE_M):
            return False
        if self.tree is not None:
            centres = np.einsum("kij,kj->ki", poses[:, :3, :3], self.robot.hull_centres) + poses[:, :3, 3]
            near_hulls = self.tree.query_ball_point(centres, self.robot.hull_radii + self.margin)
            for T, hull, near in zip(poses, self.robot.hulls, near_hulls, strict=True):
                if near:
                    local = (self.obstacles[near] - T[:3, 3]) @ T[:3, :3]  # into the link's frame
                    # the largest facet distance: a lower bound of a point's distance to the hull
                    if (local @ hull.normals.T - hull.offsets).max(axis=1).min() < self.margin:
                        return False
        if self.finger_width is not None:
            tips = self.robot.fingertips(q, self.finger_width)
            if np.any(tips[:, 2] - FINGERTIP_RADIUS_M < self.table_height):
                return False
            if self.tree is not None and np.any(self.tree.query(tips)[0] < FINGERTIP_RADIUS_M + self.margin):
                return False
        return self.level is None or self.robot.fk(q)[2, :3] @ self.level >= self.min_level_cos

    def _carried_clearance(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The carried points in the world (M, 3), and how far each may move before it comes
        within its clearance of an obstacle or the table (M,; negative: too close already)."""
        pts = transform_points(self.robot.fk(q), self.carried)
        room = pts[:, 2] - self.table_height - CARRIED_TABLE_CLEARANCE_M
        if self.tree is not None:
            near = self.tree.query(pts, distance_upper_bound=CLEARANCE_HORIZON_M)[0]
            room = np.minimum(room, np.minimum(near, CLEARANCE_HORIZON_M) - CARRIED_CLEARANCE_M)
        return pts, room

    def valid(self, q: np.ndarray) -> bool:
        if not self._arm_valid(q):
            return False
        return self.carried is None or bool(self._carried_clearance(q)[1].min() > 0)

    def segment_valid(self, a: np.ndarray, b: np.ndarray) -> bool:
        """The straight joint segment a-b: the arm checked every FREE_CHECK_STEP_RAD; carried
        points continuously, by clearance: between two checked configurations a point whose
        clearances at the two ends add up to more than the way it moves cannot touch anything
        on the way; where some point's do not, the interval is halved and looked at again."""
        n = max(2, int(np.ceil(np.abs(b - a).max() / FREE_CHECK_STEP_RAD)) + 1)
        qs = [a + (b - a) * s for s in np.linspace(0, 1, n)]
        order = _coarse_first(n)
        if not all(self._arm_valid(qs[k]) for k in order):
            return False
        if self.carried is None:
            return True
        ends = {}
        for k in order:
            ends[k] = self._carried_clearance(qs[k])
            if ends[k][1].min() <= 0:
                return False
        return all(self._carried_clear_between(qs[k], qs[k + 1], ends[k], ends[k + 1]) for k in range(n - 1))

    def _carried_clear_between(self, a: np.ndarray, b: np.ndarray, at_a: tuple, at_b: tuple) -> bool:
        (pa, room_a), (pb, room_b) = at_a, at_b
        moved = np.linalg.norm(pb - pa, axis=1)
        if np.all(room_a + room_b > ARC_ALLOWANCE * moved) or moved.max() < CARRIED_MIN_MOVE_M:
            return True
        mid = (a + b) / 2
        at_mid = self._carried_clearance(mid)
        if at_mid[1].min() <= 0:
            return False
        return self._carried_clear_between(a, mid, at_a, at_mid) and self._carried_clear_between(mid, b, at_mid, at_b)


def _coarse_first(n: int) -> list[int]:
    """0..n-1 in halving strides (the ends, the middle, the quarters, ...): a motion through an
    obstacle is refused after a few checks, not after all those up to it (as OMPL's own)."""
    order = list(dict.fromkeys([0, n - 1]))
    seen = set(order)
    stride = 1 << (n - 1).bit_length()
    while stride:
        for k in range(0, n, stride):
            if k not in seen:
                seen.add(k)
                order.append(k)
        stride //= 2
    return order


# RRTConnect's iterations and the simplifier's passes are bounded by count, not by the clock, so
# a loaded machine plans the same path as an idle one; the clock only guards against a hang
# (a walled-in carry took about 2,100 iterations, 1.3 s idle; a simplification converged in 60 checks)
PLAN_ITERATIONS = 8000
SIMPLIFY_ITERATIONS = 1000


def _seeded(seed: int) -> None:
    """OMPL's samplers draw their seeds from one process-wide generator: reset it before each
    plan, so a plan is a function of its request alone, whatever was planned before it. (OMPL
    logs that reseeding is late; the paths repeat all the same, see the planner's tests.)"""
    from ompl import util as ou

    ou.setLogLevel(ou.LogLevel.LOG_NONE)
    ou.RNG.setSeed(seed)
    ou.setLogLevel(ou.LogLevel.LOG_WARN)


def _request_seed(*arrays: np.ndarray) -> int:
    """A seed from a plan's own inputs (OMPL refuses 0)."""
    digest = hashlib.sha1(b"".join(np.ascontiguousarray(a, np.float64).tobytes() for a in arrays)).digest()
    return 1 + int.from_bytes(digest[:4], "little") % (2**31 - 2)


def _bounded(iterations: int, wall_s: float):
    """Stop after `iterations` checks of the condition, or at `wall_s` as a guard."""
    from ompl import base as ob

    checks = itertools.count()
    return ob.plannerOrTerminationCondition(
        ob.PlannerTerminationCondition(lambda: next(checks) >= iterations), ob.timedPlannerTerminationCondition(wall_s)
    )


def _q(state) -> np.ndarray:
    return np.array([state[i] for i in range(7)])


@functools.cache
def _segment_validator() -> type:
    from ompl import base as ob

    class SegmentValidator(ob.MotionValidator):
        """OMPL's motion check, as `Scene.segment_valid`: OMPL's own checks states at fixed
        steps, too far apart for a thin wall or a carried object (see `Scene`)."""

        def __init__(self, info, scene: Scene) -> None:
            super().__init__(info)
            self.scene = scene

        def checkMotion(self, s1, s2, *last_valid) -> bool:  # OMPL's name; the last-valid overload too
            return bool(self.scene.segment_valid(_q(s1), _q(s2)))

    return SegmentValidator


def plan_path(
    scene: Scene, start: np.ndarray, goal: np.ndarray, timeout_s: float = 30.0, iterations: int = PLAN_ITERATIONS
) -> list[np.ndarray] | None:
    """Waypoints from start to goal (inclusive), or None when none was found in `iterations` of
    RRTConnect (`timeout_s`: a guard only). The same scene, start and goal give the same path.
    A start or goal in collision is an InvalidArgument naming which."""
    for name, q in (("start", start), ("goal", goal)):
        if not scene.valid(q):
            raise InvalidArgument(f"the {name} configuration is in collision (with the obstacles, the table, or the held object)")
    if scene.segment_valid(start, goal):
        return [start, goal]
    from ompl import base as ob
    from ompl import geometric as og

    _seeded(_request_seed(start, goal, scene.obstacles, *(() if scene.carried is None else (scene.carried,))))
    space = ob.RealVectorStateSpace(7)
    bounds = ob.RealVectorBounds(7)
    for i, (lo, hi) in enumerate(zip(scene.robot.lower, scene.robot.upper, strict=True)):
        bounds.setLow(i, float(lo))
        bounds.setHigh(i, float(hi))
    space.setBounds(bounds)
    setup = og.SimpleSetup(space)
    sp = setup.getStateSpace()  # states must come from the setup's own space (OMPL 2 bindings)
    setup.setStateValidityChecker(lambda s: bool(scene.valid(_q(s))))
    info = setup.getSpaceInformation()
    # every motion OMPL keeps is checked as `Scene.segment_valid` checks a path: OMPL's own steps
    # (a fraction of the whole joint space's extent) passed a shortcut through a thin wall
    validator = _segment_validator()(info, scene)  # held here for as long as OMPL uses it
    info.setMotionValidator(validator)
    a, b = sp.allocState(), sp.allocState()
    for i in range(7):
        a[i], b[i] = float(start[i]), float(goal[i])
    setup.setStartAndGoalStates(a, b)
    setup.setPlanner(og.RRTConnect(setup.getSpaceInformation()))
    if not setup.solve(_bounded(iterations, timeout_s)) or not setup.haveExactSolutionPath():
        return None
    path = setup.getSolutionPath()
    # bounded: unbounded, some carries' plans took 22-48 s in all
    setup.getPathSimplifier().simplify(path, _bounded(SIMPLIFY_ITERATIONS, timeout_s))
    return [_q(path.getState(k)) for k in range(path.getStateCount())]


def time_path(robot: Panda, waypoints: list[np.ndarray], speed: float = 0.5, dt: float = 1 / 60) -> tuple[np.ndarray, np.ndarray]:
    """Time-optimal timing under scaled velocity and acceleration limits -> (times, positions)."""
    qs = np.asarray(waypoints)
    keep = np.concatenate([[True], np.abs(np.diff(qs, axis=0)).max(axis=1) > 1e-6])
    qs = qs[keep]  # a spline needs strictly increasing knots: drop repeated configurations
    if len(qs) == 1:
        return np.array([0.0]), qs[:1]
    # a knot per small joint step keeps the spline close to the collision-checked segments
    dense = [qs[0]]
    for a, b in itertools.pairwise(qs):
        n = max(1, int(np.ceil(np.abs(b - a).max() / 0.1)))
        dense += [a + (b - a) * s for s in np.linspace(0, 1, n + 1)[1:]]
    dense = np.asarray(dense)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))])
    path = ta.SplineInterpolator(s / s[-1], dense)
    vlim = np.column_stack([-robot.velocity_limit, robot.velocity_limit]) * speed
    alim = np.column_stack([-ACCELERATION_LIMIT, ACCELERATION_LIMIT]) * speed
    algo = ta_algo.TOPPRA(
        [ta_constraint.JointVelocityConstraint(vlim), ta_constraint.JointAccelerationConstraint(alim)],
        path,
        parametrizer="ParametrizeConstAccel",
    )
    traj = algo.compute_trajectory()
    if traj is None:
        raise RuntimeError("toppra found no feasible timing for the path")
    times = np.arange(0.0, traj.duration + dt, dt)
    times[-1] = min(times[-1], traj.duration)
    # the spline through the knots may overshoot a knot that sits on a joint limit by a hair
    return times, np.clip(traj(times), robot.lower, robot.upper)

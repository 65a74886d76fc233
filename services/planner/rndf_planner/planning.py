"""Collision-free joint-space paths (OMPL RRT-Connect) and their timing (toppra).

Validity of a configuration: every collision sphere of the arm (and of the carried object's
points, attached to the tool frame) keeps clear of the obstacle cloud and above the table, and a
carried object that must stay level (its `level` axis, in the tool frame) keeps within
`max_tilt_deg` of vertical.
A straight joint-space segment is tried first; OMPL is asked only when it collides.
"""

from __future__ import annotations

import functools
import itertools
import logging

import numpy as np
import toppra as ta
import toppra.algorithm as ta_algo
import toppra.constraint as ta_constraint
from scipy.spatial import cKDTree

from rndf_planner.kinematics import Panda
from rndf_protocol.errors import InvalidArgument
from rndf_protocol.messages import transform_points

# toppra logs five INFO lines per parametrisation, hundreds an episode: nearly all of the planner's log
logging.getLogger("toppra").setLevel(logging.WARNING)

# Franka's published acceleration limits (rad/s^2); both limits are scaled for a gentle motion
ACCELERATION_LIMIT = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])


# the largest joint move between two checks along a motion: 0.05 rad moves a point 0.8 m from
# the base by 4 cm, so a carried mug passed through a 1 cm peg unseen (and pushed the rack 11 cm)
FREE_CHECK_STEP_RAD = 0.05
CARRY_CHECK_STEP_RAD = 0.015
FREE_OMPL_RESOLUTION = 0.01  # OMPL's check spacing, a fraction of the space's extent (~15 rad)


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
        """`carried`: the held object's points; its moves are checked in finer steps
        (`check_step_rad`), as it passes obstacles as thin as a rack's peg."""
        self.robot = robot
        self.obstacles = obstacles
        self.tree = cKDTree(obstacles) if len(obstacles) else None
        self.table_height = table_height
        self.carried = carried  # (M, 3) points in the tool frame
        self.margin = margin
        self.level = level  # (3,) unit axis in the tool frame that must point up, or None
        self.min_level_cos = float(np.cos(np.radians(max_tilt_deg)))
        self.check_step_rad = FREE_CHECK_STEP_RAD if carried is None else CARRY_CHECK_STEP_RAD

    def valid(self, q: np.ndarray) -> bool:
        centres, radii = self.robot.spheres(q)
        if np.any(centres[2:, 2] - radii[2:] < self.table_height):  # the lowest links sit near the base
            return False
        if self.tree is not None and np.any(self.tree.query(centres)[0] < radii + self.margin):
            return False
        if self.carried is not None or self.level is not None:
            T = self.robot.fk(q)
        if self.level is not None and T[2, :3] @ self.level < self.min_level_cos:
            return False
        if self.carried is not None:
            pts = transform_points(T, self.carried)
            if np.any(pts[:, 2] < self.table_height + 0.003):
                return False
            if self.tree is not None and np.any(self.tree.query(pts)[0] < 0.005):
                return False
        return True

    def segment_valid(self, a: np.ndarray, b: np.ndarray) -> bool:
        n = max(2, int(np.ceil(np.abs(b - a).max() / self.check_step_rad)) + 1)
        return all(self.valid(a + (b - a) * s) for s in np.linspace(0, 1, n))


PLANNER_SEED = 1


@functools.cache
def _seed_once() -> None:
    """OMPL's sampling is seeded once per process (it refuses later reseeding), so the same
    sequence of plans gives the same paths: a planning test cannot pass or fail by chance."""
    from ompl import util as ou

    ou.RNG.setSeed(PLANNER_SEED)


def plan_path(scene: Scene, start: np.ndarray, goal: np.ndarray, timeout_s: float = 2.0) -> list[np.ndarray] | None:
    """Waypoints from start to goal (inclusive), or None when no path was found in time.
    A start or goal in collision is an InvalidArgument naming which."""
    for name, q in (("start", start), ("goal", goal)):
        if not scene.valid(q):
            raise InvalidArgument(f"the {name} configuration is in collision (with the obstacles, the table, or the held object)")
    if scene.segment_valid(start, goal):
        return [start, goal]
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    ou.setLogLevel(ou.LogLevel.LOG_WARN)
    _seed_once()
    space = ob.RealVectorStateSpace(7)
    bounds = ob.RealVectorBounds(7)
    for i, (lo, hi) in enumerate(zip(scene.robot.lower, scene.robot.upper, strict=True)):
        bounds.setLow(i, float(lo))
        bounds.setHigh(i, float(hi))
    space.setBounds(bounds)
    setup = og.SimpleSetup(space)
    sp = setup.getStateSpace()  # states must come from the setup's own space (OMPL 2 bindings)
    setup.setStateValidityChecker(lambda s: bool(scene.valid(np.array([s[i] for i in range(7)]))))
    resolution = FREE_OMPL_RESOLUTION * scene.check_step_rad / FREE_CHECK_STEP_RAD
    setup.getSpaceInformation().setStateValidityCheckingResolution(resolution)
    a, b = sp.allocState(), sp.allocState()
    for i in range(7):
        a[i], b[i] = float(start[i]), float(goal[i])
    setup.setStartAndGoalStates(a, b)
    setup.setPlanner(og.RRTConnect(setup.getSpaceInformation()))
    if not setup.solve(timeout_s) or not setup.haveExactSolutionPath():
        return None
    setup.simplifySolution()
    path = setup.getSolutionPath()
    return [np.array([path.getState(k)[i] for i in range(7)]) for k in range(path.getStateCount())]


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

"""The planner's compute: tool-pose waypoints -> one timed, collision-free joint trajectory.

For each waypoint: IK (seeded from the previous configuration), then either a free-space path
(straight joint segment or OMPL) or, when `linear` is set, a straight line of the tool (IK every
centimetre, as the paper's final approach for hanging). The whole path is timed with toppra.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from rndf_planner.config import PlannerConfig
from rndf_planner.kinematics import FINGER_PAD_HALF_M, Panda
from rndf_planner.planning import Scene, plan_path, time_path
from rndf_protocol.errors import InvalidArgument, NotFound, Unavailable
from rndf_protocol.messages import ExecuteReply, ExecuteRequest, PlanReply, PlanRequest, Trajectory

# random restarts for a waypoint's joint goal: beside a rack or a mug several arm branches reach
# the same tool pose and only some are free of it
GOAL_IK_SEEDS = 16
# a measured start may lie this far past a limit (a joint pushed there under load: one demo
# episode's state after the carry was refused); it is planned from the nearest one within them
START_LIMIT_SLACK_RAD = 0.02
# a gripper change: the new width from one physics step after the arm stops, the arm held still
# until the pause ends (the Franka Hand moves 0.1 m/s of width: a full 8 cm stroke in 0.8 s;
# the simulated fingers, unlimited, in about 0.25 s)
GRIPPER_COMMAND_S = 1 / 240
GRIPPER_PAUSE_S = 0.5


def _interpolate_pose(a: np.ndarray, b: np.ndarray, s: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation, Slerp

    slerp = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([a[:3, :3], b[:3, :3]])))
    T = np.eye(4)
    T[:3, :3] = slerp([s]).as_matrix()[0]
    T[:3, 3] = a[:3, 3] + s * (b[:3, 3] - a[:3, 3])
    return T


class PlannerCore:
    def __init__(self, cfg: PlannerConfig = PlannerConfig(), driver: Callable[[ExecuteRequest], ExecuteReply] | None = None) -> None:
        self.cfg = cfg
        self.driver = driver  # the robot's trajectory interface (the sim's `follow`, or a real arm's)
        T = np.eye(4)
        T[:3, 3] = cfg.base
        self.robot = Panda(T)

    def _linear(self, obstacles: np.ndarray, q: np.ndarray, goal: np.ndarray, index: int) -> list[np.ndarray]:
        """Straight tool line; the held object may touch the obstacles here (that is the point of a
        final approach: it ends in contact), so only the arm is checked, its fingertips not."""
        scene = Scene(self.robot, obstacles, self.cfg.table_height)
        start = self.robot.fk(q)
        n = max(2, int(np.ceil(np.linalg.norm(goal[:3, 3] - start[:3, 3]) / self.cfg.linear_step_m)) + 1)
        path = []
        for s in np.linspace(0, 1, n)[1:]:
            q = self.robot.ik(_interpolate_pose(start, goal, s), [q], random_seeds=0)
            if q is None or not scene.valid(q):
                raise NotFound(f"waypoints[{index}]: the straight tool line to it leaves the arm's reach or collides")
            path.append(q)
        return path

    def _level_carry(self, req: PlanRequest, q: np.ndarray) -> dict:
        """Scene arguments that keep a held object level on the way: when something is carried
        and is level (within `carry_tilt_deg`) at the start and at every free-space waypoint,
        the axis that is up now stays up (an object turned on its way, as a mug to hang, is free)."""
        if req.carried is None:
            return {}
        level = self.robot.fk(q)[2, :3]  # world up, in the tool frame at the start
        limit = np.cos(np.radians(self.cfg.carry_tilt_deg))
        free = [pose.matrix for k, pose in enumerate(req.waypoints) if not (req.linear and req.linear[k])]
        if all(T[2, :3] @ level >= limit for T in free):
            return {"level": level, "max_tilt_deg": self.cfg.carry_tilt_deg}
        return {}

    def _opening(self, width: float, carried: np.ndarray | None) -> float:
        """Where the fingers are when commanded to `width`: a hand closing on `carried` (its points
        in the tool frame) stops on the outermost of its points between the open pads (a mug
        held across its body keeps them 6 cm apart; modelled shut, a carry brushed a rack)."""
        if carried is None or not len(carried):
            return width
        x, y, z = np.abs(carried).T
        between = y[(x < FINGER_PAD_HALF_M[0]) & (z < FINGER_PAD_HALF_M[1]) & (y < self.cfg.open_width / 2)]
        return max(width, 2.0 * float(between.max())) if len(between) else width

    def plan(self, req: PlanRequest) -> PlanReply:
        start_t = time.perf_counter()
        if not req.waypoints:
            raise InvalidArgument("waypoints: at least one tool pose is needed")
        for name, flags in (("linear", req.linear), ("gripper", req.gripper)):
            if flags and len(flags) != len(req.waypoints):
                raise InvalidArgument(f"{name}: {len(flags)} entries for {len(req.waypoints)} waypoints")
        q = np.asarray(req.start, float)
        if np.any(q < self.robot.lower - START_LIMIT_SLACK_RAD) or np.any(q > self.robot.upper + START_LIMIT_SLACK_RAD):
            raise InvalidArgument("start: outside the Panda's joint limits")
        q = np.clip(q, self.robot.lower, self.robot.upper)
        obstacles = np.zeros((0, 3)) if req.obstacles is None else np.asarray(req.obstacles, float)
        # free-space motions keep clear of the object the straight ones go to, as of the obstacles
        kept_clear = obstacles if req.target is None else np.concatenate([obstacles, np.asarray(req.target, float)])
        free = Scene(self.robot, kept_clear, self.cfg.table_height, req.carried, **self._level_carry(req, q))
        rng = np.random.default_rng(0)
        # a plan that starts while holding something (a place) must not open on its way
        width = self.cfg.open_width if req.gripper_start is None else float(req.gripper_start)
        if not 0.0 <= width <= self.cfg.open_width:
            raise InvalidArgument(f"gripper_start: a width in [0, {self.cfg.open_width}] m, got {width}")
        path, widths = [q], [width]
        for k, pose in enumerate(req.waypoints):
            if req.linear and req.linear[k]:
                segment = self._linear(obstacles, q, pose.matrix, k)
            else:
                scene = free.with_fingers(self._opening(width, req.carried))
                goal = self.robot.ik(pose.matrix, [q], rng=rng, random_seeds=GOAL_IK_SEEDS, accept=scene.valid)
                if goal is None:
                    reachable = self.robot.ik(pose.matrix, [q], rng=rng) is not None
                    raise NotFound(
                        f"waypoints[{k}]: "
                        + (
                            "every inverse-kinematics solution found is in collision (with the obstacles, the table, or the held object)"
                            if reachable
                            else "no inverse-kinematics solution within the joint limits"
                        )
                    )
                try:
                    found = plan_path(scene, q, goal, self.cfg.plan_timeout_s, self.cfg.plan_iterations)
                except InvalidArgument as exc:
                    raise NotFound(f"waypoints[{k}]: {exc.message}") from None
                if found is None:
                    raise NotFound(f"waypoints[{k}]: no collision-free path found in {self.cfg.plan_iterations} planner iterations")
                segment = found[1:]
            path += segment
            widths += [width] * len(segment)
            if req.gripper:
                width = float(req.gripper[k])
                path.append(path[-1])  # hold still while the gripper moves
                widths.append(width)
            q = path[-1]
        times, positions, gripper = self._timed(path, widths, self.cfg.speed if req.carried is None else self.cfg.carry_speed)
        return PlanReply(Trajectory(times, positions, gripper), {"plan_s": time.perf_counter() - start_t, "duration_s": float(times[-1])})

    def execute(self, req: ExecuteRequest) -> ExecuteReply:
        traj = req.trajectory
        if len(traj.times) == 0 or traj.positions.shape != (len(traj.times), 7):
            raise InvalidArgument("trajectory: positions must be (T, 7) for T times")
        if np.any(traj.positions < self.robot.lower - 1e-6) or np.any(traj.positions > self.robot.upper + 1e-6):
            raise InvalidArgument("trajectory.positions: outside the Panda's joint limits")
        if len(traj.times) > 1:
            vel = np.abs(np.diff(traj.positions, axis=0)) / np.diff(traj.times)[:, None]
            if np.any(vel > self.robot.velocity_limit * 1.05):
                raise InvalidArgument("trajectory: exceeds the Panda's joint velocity limits")
        if not req.stop_force_n >= 0:
            raise InvalidArgument(f"stop_force_n: must be >= 0 (0: not guarded), got {req.stop_force_n}")
        if self.driver is None:
            raise Unavailable("no robot driver is connected to this planner")
        return self.driver(req)

    def _timed(self, path: list[np.ndarray], widths: list[float], speed: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Time each run of equal gripper width separately; a gripper change is commanded as the
        arm stops and held still for GRIPPER_PAUSE_S while the fingers move (commanded at the
        pause's end, the fingers opened as the hand backed out of a release and dragged a bowl
        off its mug, and closed as the lift began)."""
        times, positions, gripper = [np.zeros(1)], [path[0][None]], [np.array([widths[0]])]
        t0, start = 0.0, 0
        for k in range(1, len(path) + 1):
            if k == len(path) or widths[k] != widths[start]:
                ts, qs = time_path(self.robot, path[start:k] if k - start > 1 else path[start : start + 1], speed)
                times.append(t0 + ts[1:] if len(ts) > 1 else np.zeros(0))
                positions.append(qs[1:])
                gripper.append(np.full(max(len(ts) - 1, 0), widths[start]))
                t0 += float(ts[-1])
                if k < len(path):  # path[k] is path[k - 1] held: the arm stays while the gripper moves
                    times.append(t0 + np.array([GRIPPER_COMMAND_S, GRIPPER_PAUSE_S]))
                    positions.append(np.stack([path[k], path[k]]))
                    gripper.append(np.array([widths[k], widths[k]]))
                    t0 += GRIPPER_PAUSE_S
                start = k
        return np.concatenate(times), np.concatenate(positions), np.concatenate(gripper)

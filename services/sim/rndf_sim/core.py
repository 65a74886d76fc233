"""The sim service's compute: scene reset and camera capture on one PyBullet world (no Zenoh)."""

from __future__ import annotations

import threading

import numpy as np

from rndf_protocol.errors import InvalidArgument, NotFound
from rndf_protocol.messages import (
    CameraFrame,
    CaptureReply,
    CaptureRequest,
    ExecuteReply,
    ExecuteRequest,
    JudgeReply,
    JudgeRequest,
    Pose,
    ResetReply,
    ResetRequest,
    RobotStateReply,
    RobotStateRequest,
)
from rndf_sim.objects import CATEGORIES, load_mesh_object, make_object
from rndf_sim.world import TABLE_HEIGHT, World


class SimCore:
    def __init__(self, world: World | None = None) -> None:
        self.world = world or World()
        self._lock = threading.Lock()  # PyBullet is not thread-safe

    def reset(self, req: ResetRequest) -> ResetReply:
        if not req.objects:
            raise InvalidArgument("objects: at least one object is needed")
        with self._lock:
            self.world.rebuild()  # a scene depends on its request alone
            for role, spec in req.objects.items():
                if spec.category not in CATEGORIES:
                    raise InvalidArgument(f"objects[{role!r}].category: unknown {spec.category!r}; known: {', '.join(CATEGORIES)}")
                if spec.mesh_path:
                    try:
                        obj = load_mesh_object(spec.mesh_path, spec.category)
                    except FileNotFoundError:
                        raise NotFound(f"objects[{role!r}].mesh_path: {spec.mesh_path} does not exist") from None
                elif spec.instance >= 0:
                    try:
                        obj = make_object(spec.category, spec.instance, spec.family)
                    except ValueError as exc:  # an unknown family, named with the known ones
                        raise InvalidArgument(f"objects[{role!r}].{exc}") from None
                else:
                    raise InvalidArgument(f"objects[{role!r}]: give an instance id >= 0 or a mesh_path")
                self.world.add_object(role, obj, spec.pose.matrix, fixed=spec.fixed)
            self.world.step(0.5)
            return ResetReply({role: Pose(self.world.pose(role)) for role in self.world.objects})

    def capture(self, req: CaptureRequest) -> CaptureReply:
        if not 1 <= req.cameras <= len(self.world.cameras):
            raise InvalidArgument(f"cameras: must be between 1 and {len(self.world.cameras)}, got {req.cameras}")
        if req.depth_noise_m < 0:
            raise InvalidArgument(f"depth_noise_m: must be >= 0, got {req.depth_noise_m}")
        with self._lock:
            frames = self.world.capture(req.cameras, req.depth_noise_m, np.random.default_rng())
            roles = dict(self.world.objects)
        out = [
            CameraFrame(np.nan_to_num(depth, posinf=0.0), cam.intrinsics.matrix, Pose(cam.T_world_cam), seg) for cam, depth, seg in frames
        ]
        return CaptureReply(out, roles)

    def robot_state(self, _: RobotStateRequest) -> RobotStateReply:
        with self._lock:
            q, width = self.world.joint_state()
        T = np.eye(4)
        T[:3, 3] = [0.0, 0.0, TABLE_HEIGHT]
        return RobotStateReply(q, width, Pose(T))

    def follow(self, req: ExecuteRequest) -> ExecuteReply:
        """The robot driver's verb: track a trajectory (what a real Panda's controller would do)."""
        traj = req.trajectory
        n = len(traj.times)
        if n == 0 or traj.positions.shape != (n, 7) or traj.gripper.shape != (n,):
            raise InvalidArgument("trajectory: times (T,), positions (T, 7) and gripper (T,) must agree")
        if np.any(np.diff(traj.times) <= 0) or traj.times[0] < 0:
            raise InvalidArgument("trajectory.times: must start at >= 0 and increase strictly")
        if not req.stop_force_n >= 0:
            raise InvalidArgument(f"stop_force_n: must be >= 0 (0: not guarded), got {req.stop_force_n}")
        with self._lock:
            final, force = self.world.follow(traj.times, traj.positions, traj.gripper, stop_force_n=req.stop_force_n)
            tool = Pose(self.world.tcp_pose())
            error = float(np.abs(final - traj.positions[-1]).max())
            contacts = self.world.contacts() if force is None and error >= 0.05 else []  # why it was held up
        if force is not None:
            return ExecuteReply(True, f"stopped by a contact of {np.linalg.norm(force):.1f} N", final, True, force, tool)
        if error < 0.05:
            return ExecuteReply(True, "ok", final, tool_pose=tool)
        held_up = f"in contact: {', '.join(contacts)}" if contacts else "no contact now"
        return ExecuteReply(False, f"tracking error {error:.3f} rad at the end ({held_up})", final, tool_pose=tool)

    def judge(self, req: JudgeRequest) -> JudgeReply:
        from rndf_sim.relations import judge

        if set(self.world.objects) != {"A", "B"}:
            raise InvalidArgument("judge: the scene must hold objects A and B (reset it first)")
        with self._lock:
            try:
                ok, reason, checks = judge(self.world, req.task)
            except ValueError as exc:
                raise InvalidArgument(str(exc)) from None
        return JudgeReply(ok, reason, checks)

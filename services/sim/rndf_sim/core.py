"""The sim service's compute: scene reset and camera capture on one PyBullet world (no Zenoh)."""

from __future__ import annotations

import threading

import numpy as np

from rndf_protocol.errors import InvalidArgument, NotFound
from rndf_protocol.messages import CameraFrame, CaptureReply, CaptureRequest, Pose, ResetReply, ResetRequest
from rndf_sim.objects import CATEGORIES, load_mesh_object, make_object
from rndf_sim.world import World


class SimCore:
    def __init__(self, world: World | None = None) -> None:
        self.world = world or World()
        self._lock = threading.Lock()  # PyBullet is not thread-safe

    def reset(self, req: ResetRequest) -> ResetReply:
        if not req.objects:
            raise InvalidArgument("objects: at least one object is needed")
        with self._lock:
            for role in list(self.world.objects):
                self.world.remove(role)
            for role, spec in req.objects.items():
                if spec.category not in CATEGORIES:
                    raise InvalidArgument(f"objects[{role!r}].category: unknown {spec.category!r}; known: {', '.join(CATEGORIES)}")
                if spec.mesh_path:
                    try:
                        obj = load_mesh_object(spec.mesh_path, spec.category)
                    except FileNotFoundError:
                        raise NotFound(f"objects[{role!r}].mesh_path: {spec.mesh_path} does not exist") from None
                elif spec.instance >= 0:
                    obj = make_object(spec.category, spec.instance)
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

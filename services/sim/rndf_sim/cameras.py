"""Pinhole RGB-D cameras: one intrinsics model shared by the PyBullet world and the raycaster
that makes training clouds, so that training and use see clouds made the same way.

Conventions: camera frame is OpenCV-like (x right, y down, z forward); `T_world_cam` is the 4x4
pose of the camera in the world; depth is metric distance along the optical axis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

from rndf_protocol.camera import backproject

__all__ = ["CameraIntrinsics", "backproject", "look_at", "pixel_window", "raycast_points"]


@dataclass(frozen=True)
class CameraIntrinsics:
    width: int = 640
    height: int = 480
    fov_y_deg: float = 60.0
    near: float = 0.05
    far: float = 3.0

    @property
    def focal(self) -> float:
        return 0.5 * self.height / np.tan(np.deg2rad(self.fov_y_deg) / 2)

    @property
    def matrix(self) -> np.ndarray:
        f = self.focal
        return np.array([[f, 0, self.width / 2], [0, f, self.height / 2], [0, 0, 1.0]])


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = np.array([0.0, 0.0, 1.0])) -> np.ndarray:
    """T_world_cam for a camera at `eye` looking at `target` (OpenCV axes)."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(z, [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, z])
    T[:3, 3] = eye
    return T


def raycast_points(
    meshes: list[tuple[np.ndarray, np.ndarray]],
    intrinsics: CameraIntrinsics,
    T_world_cam: np.ndarray,
    keep: int = 0,
    window: tuple[int, int, int, int] | None = None,
) -> np.ndarray:
    """The points of mesh `keep` that the camera sees, other meshes occluding it.

    `meshes` are (vertices, faces) in the world frame. `window` (u0, v0, u1, v1) limits rays to
    the pixels the object can cover; the result equals a full render cropped by its mask.
    """
    scene = o3d.t.geometry.RaycastingScene()
    ids = [scene.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(f.astype(np.uint32))) for v, f in meshes]
    u0, v0, u1, v1 = window or (0, 0, intrinsics.width, intrinsics.height)
    v, u = np.mgrid[v0:v1, u0:u1]
    f = intrinsics.focal
    dirs_cam = np.stack([(u + 0.5 - intrinsics.width / 2) / f, (v + 0.5 - intrinsics.height / 2) / f, np.ones_like(u, float)], -1).reshape(
        -1, 3
    )
    R, t = T_world_cam[:3, :3], T_world_cam[:3, 3]
    dirs = dirs_cam @ R.T
    rays = np.concatenate([np.broadcast_to(t, dirs.shape), dirs], axis=1).astype(np.float32)
    hit = scene.cast_rays(o3d.core.Tensor(rays))
    t_hit = hit["t_hit"].numpy()
    geometry = hit["geometry_ids"].numpy()
    # t_hit is in units of the ray direction, whose z component in the camera is 1: that is depth
    ok = (geometry == ids[keep]) & np.isfinite(t_hit) & (t_hit > intrinsics.near) & (t_hit < intrinsics.far)
    return t[None] + dirs[ok] * t_hit[ok, None]


def pixel_window(centre: np.ndarray, radius: float, intrinsics: CameraIntrinsics, T_world_cam: np.ndarray) -> tuple[int, int, int, int]:
    """Pixel box covering a sphere (a conservative crop for raycasting one object)."""
    p = np.linalg.inv(T_world_cam) @ np.append(centre, 1.0)
    z = max(p[2], 1e-3)
    f = intrinsics.focal
    cu, cv = f * p[0] / z + intrinsics.width / 2, f * p[1] / z + intrinsics.height / 2
    r = f * radius / max(z - radius, 1e-3) + 2
    return (
        int(np.clip(cu - r, 0, intrinsics.width)),
        int(np.clip(cv - r, 0, intrinsics.height)),
        int(np.clip(cu + r, 0, intrinsics.width)),
        int(np.clip(cv + r, 0, intrinsics.height)),
    )

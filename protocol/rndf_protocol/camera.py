"""The camera convention on the wire: depth in metres along the optical axis, OpenCV axes
(x right, y down, z forward), pinhole intrinsics K, pose T_world_cam. One function turns such a
frame into world points, so every process reads depth the same way."""

from __future__ import annotations

import numpy as np

from rndf_protocol.messages import transform_points


def backproject(
    depth: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray, mask: np.ndarray | None = None, near: float = 0.05, far: float = 3.0
) -> np.ndarray:
    """(H, W) depth -> (N, 3) world points; depth outside (near, far) or not finite is dropped.
    Pixel (u, v) is sampled at its centre (u + 0.5, v + 0.5)."""
    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w]
    valid = np.isfinite(depth) & (depth > near) & (depth < far)
    if mask is not None:
        valid &= mask
    z = depth[valid]
    x = (u[valid] + 0.5 - K[0, 2]) * z / K[0, 0]
    y = (v[valid] + 0.5 - K[1, 2]) * z / K[1, 1]
    cam = np.column_stack([x, y, z])
    return transform_points(T_world_cam, cam)

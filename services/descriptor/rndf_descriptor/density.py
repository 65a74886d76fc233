"""Point-density normalisation, applied identically to training clouds and to clouds in use.

The encoder pools features over points, so its latent moves with how points are spread over the
surface (a camera sees near faces densely, grazing faces sparsely). Voxel downsampling removes
the render's density pattern, farthest-point sampling then picks a fixed number of points that
cover the visible surface evenly. Both come from open3d.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d

DEFAULT_POINTS = 256
DEFAULT_VOXEL_M = 0.003


def normalize_density(points: np.ndarray, n_points: int = DEFAULT_POINTS, voxel: float = DEFAULT_VOXEL_M, seed: int = 0) -> np.ndarray:
    """(N, 3) metres -> (n_points, 3) float32. Fewer voxels than n_points: repeat some at random."""
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    pcd = pcd.voxel_down_sample(voxel)
    if len(pcd.points) > n_points:
        pcd = pcd.farthest_point_down_sample(n_points)
    out = np.asarray(pcd.points, np.float32)
    if len(out) < n_points:
        rng = np.random.default_rng(seed)
        out = np.concatenate([out, out[rng.choice(len(out), n_points - len(out))]])
    return out

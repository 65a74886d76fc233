"""Point-density normalisation, applied identically to training clouds and to clouds in use.

The encoder pools features over points, so its latent moves with how points are spread over the
surface (a camera sees near faces densely, grazing faces sparsely). Farthest-point sampling
(open3d) picks a fixed number of points that cover the visible surface evenly, whatever the
render's density pattern. Unlike a voxel grid it commutes with rigid motions (same points in,
moved points out), so the whole descriptor pipeline stays SE(3)-equivariant.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d

DEFAULT_POINTS = 256


def normalize_density(points: np.ndarray, n_points: int = DEFAULT_POINTS, seed: int = 0) -> np.ndarray:
    """(N, 3) metres -> (n_points, 3) float32. Fewer points than n_points: repeat some at random."""
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    if len(pcd.points) > n_points:
        pcd = pcd.farthest_point_down_sample(n_points)
    out = np.asarray(pcd.points, np.float32)
    if len(out) < n_points:
        rng = np.random.default_rng(seed)
        out = np.concatenate([out, out[rng.choice(len(out), n_points - len(out))]])
    return out

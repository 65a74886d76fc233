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
FIT_POINTS = 512  # points of a cloud at which its latent hypotheses are scored (`NDF.encode_best`)
HYPOTHESIS_KEEP = 0.5  # fraction of a cloud's points each further hypothesis is drawn from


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


def fit_points(points: np.ndarray) -> np.ndarray:
    """(N, 3) -> (FIT_POINTS, 3): the points a cloud's latent hypotheses are scored at, which
    the refinement also measures penetration at."""
    return normalize_density(points, FIT_POINTS, seed=1)


def cloud_hypotheses(points: np.ndarray, n_points: int, count: int) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) -> (count, n_points, 3) encoder inputs and (FIT_POINTS, 3) points to score them at:
    the whole cloud density-normalised, then count - 1 random subsets (HYPOTHESIS_KEEP of its
    points each) density-normalised. The subsets are chosen by point index with a fixed seed, so
    the same cloud always gives the same hypotheses and a moved cloud the moved ones. With one
    hypothesis there is nothing to score: no fit points."""
    points = np.asarray(points, np.float32)
    rng = np.random.default_rng(0)
    subsets = [points[rng.random(len(points)) < HYPOTHESIS_KEEP] for _ in range(count - 1)]
    fit = fit_points(points) if count > 1 else np.zeros((0, 3), np.float32)
    # farthest-point sampling is greedy: its first n_points picks of the whole cloud are among the
    # first FIT_POINTS, so sampling those again gives the same points at a fraction of the cost
    whole = fit if len(points) >= FIT_POINTS >= n_points and count > 1 else points
    hypotheses = np.stack([normalize_density(s if len(s) >= 3 else points, n_points) for s in [whole, *subsets]])
    return hypotheses, fit

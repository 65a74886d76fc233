"""Baselines the evaluation compares R-NDF with (the paper's Table 1).

Patch Match: register the new clouds to a demo's clouds with open3d (FPFH features + RANSAC
global registration, then point-to-plane ICP), and carry the demo's motion of B over:
    T_B = T_A · T_B(demo) · T_B'
where T_A maps the demo's A onto the new A and T_B' the new B onto the demo's B (start pose).
Every demo is tried; the one whose two registrations fit best wins.
"""

from __future__ import annotations

import time

import numpy as np
import open3d as o3d

from rndf_protocol.errors import InvalidArgument
from rndf_protocol.messages import Demo, Pose, Solution, SolveReply, SolveRequest

VOXEL_M = 0.005


def _prepared(points: np.ndarray) -> tuple[o3d.geometry.PointCloud, o3d.pipelines.registration.Feature]:
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64))).voxel_down_sample(VOXEL_M)
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=VOXEL_M * 3, max_nn=30))
    fpfh = o3d.pipelines.registration.compute_fpfh_feature(pcd, o3d.geometry.KDTreeSearchParamHybrid(radius=VOXEL_M * 6, max_nn=100))
    return pcd, fpfh


def register(source: np.ndarray, target: np.ndarray, seed: int = 0) -> tuple[np.ndarray, float]:
    """T (4x4) with T @ source ~ target, and its ICP fitness (inlier fraction, 0-1)."""
    o3d.utility.random.seed(seed)
    src, src_f = _prepared(source)
    tgt, tgt_f = _prepared(target)
    reg = o3d.pipelines.registration
    coarse = reg.registration_ransac_based_on_feature_matching(
        src,
        tgt,
        src_f,
        tgt_f,
        True,
        VOXEL_M * 3,
        reg.TransformationEstimationPointToPoint(False),
        3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(VOXEL_M * 3)],
        reg.RANSACConvergenceCriteria(100000, 0.999),
    )
    fine = reg.registration_icp(src, tgt, VOXEL_M * 2, coarse.transformation, reg.TransformationEstimationPointToPlane())
    return np.asarray(fine.transformation), float(fine.fitness)


class PatchMatch:
    """A solve function (SolveRequest -> SolveReply) over one task's demos."""

    def __init__(self, demos: list[Demo], name: str = "patch_match") -> None:
        if not demos:
            raise InvalidArgument("demos: at least one demonstration is needed")
        self.demos = demos
        self.name = name

    def solve(self, req: SolveRequest) -> SolveReply:
        missing = {"A", "B"} - set(req.clouds)
        if missing:
            raise InvalidArgument(f"clouds: missing {sorted(missing)}; give the clouds of A and B")
        started = time.perf_counter()
        candidates = []
        for i, demo in enumerate(self.demos):
            T_A, fit_A = register(demo.cloud_A, req.clouds["A"], seed=i)
            T_Bs, fit_B = register(req.clouds["B"], demo.cloud_B, seed=i)
            candidates.append((fit_A * fit_B, T_A @ demo.T_B.matrix @ T_Bs))
        candidates.sort(key=lambda c: -c[0])
        solutions = [Solution(Pose(T), score) for score, T in candidates[: req.solutions]]
        timings = {"register_s": time.perf_counter() - started}
        return SolveReply(solutions[0].T_B, solutions, {"fitness": candidates[0][0]}, timings, self.name, "open3d")

"""Baselines the evaluation compares R-NDF with (the paper's Table 1).

Patch Match: register the new clouds to a demo's clouds with open3d (FPFH features + RANSAC
global registration, then point-to-plane ICP), and carry the demo's motion of B over:
    T_B = T_A · T_B(demo) · T_B'
where T_A maps the demo's A onto the new A and T_B' the new B onto the demo's B (start pose).
Every demo is tried; the one whose two registrations fit best wins.

Pose Regression: an MLP from the encoder's latents of A and B (and their centres) straight to
T_B, trained on the demos under random rigid motions with a Chamfer loss.
"""

from __future__ import annotations

import time

import numpy as np
import open3d as o3d
import torch

from rndf_protocol.errors import InvalidArgument
from rndf_protocol.messages import Demo, Pose, Solution, SolveReply, SolveRequest, transform_points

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


def _rotation_6d(x: torch.Tensor) -> torch.Tensor:
    """(N, 6) -> (N, 3, 3) by Gram-Schmidt (Zhou et al.'s continuous rotation representation)."""
    a, b = x[:, :3], x[:, 3:]
    e1 = torch.nn.functional.normalize(a, dim=-1)
    e2 = torch.nn.functional.normalize(b - (e1 * b).sum(-1, keepdim=True) * e1, dim=-1)
    return torch.stack([e1, e2, torch.cross(e1, e2, dim=-1)], -1)


class PoseRegression:
    """The paper's regression baseline: an MLP from the NDF encoder's latents of A and B to T_B,
    trained on the demos (each under random rigid motions of A and of B) with a Chamfer loss."""

    def __init__(
        self, demos: list[Demo], categories: dict[str, str], backend, augmentations: int = 16, steps: int = 1500, seed: int = 0
    ) -> None:
        if not demos:
            raise InvalidArgument("demos: at least one demonstration is needed")
        torch.manual_seed(seed)
        rng = np.random.default_rng(seed)
        self.backend, self.categories = backend, categories
        rows, pts, truths = [], [], []
        for demo in demos:
            B = demo.cloud_B[rng.choice(len(demo.cloud_B), 128)]
            for _ in range(augmentations):
                M_A, M_B = _random_motion(rng), _random_motion(rng)
                rows.append(self._features(transform_points(M_A, demo.cloud_A), transform_points(M_B, demo.cloud_B)))
                pts.append(transform_points(M_B, B))
                truths.append(transform_points(M_A @ demo.T_B.matrix, B))
        X = torch.as_tensor(np.stack(rows), dtype=torch.float32)
        self.mean, self.std = X.mean(0), X.std(0) + 1e-6
        P, Y = (torch.as_tensor(np.stack(a), dtype=torch.float32) for a in (pts, truths))
        self.net = torch.nn.Sequential(
            torch.nn.Linear(X.shape[1], 256), torch.nn.ReLU(), torch.nn.Linear(256, 256), torch.nn.ReLU(), torch.nn.Linear(256, 9)
        )
        opt = torch.optim.Adam(self.net.parameters(), lr=1e-3)
        self.losses = []
        for _ in range(steps):
            idx = torch.as_tensor(rng.integers(len(X), size=32))
            moved = self._move(self._predict(X[idx]), P[idx], X[idx])
            d = torch.cdist(moved, Y[idx])
            loss = d.min(-1).values.mean() + d.min(-2).values.mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            self.losses.append(loss.item())

    def _features(self, A: np.ndarray, B: np.ndarray) -> np.ndarray:
        from rndf_protocol.messages import EncodeRequest

        parts = []
        for role, cloud in (("A", A), ("B", B)):
            reply = self.backend.encode(EncodeRequest(self.categories[role], cloud))
            parts += [reply.latent.ravel(), reply.centre]
        return np.concatenate(parts)

    def _predict(self, X: torch.Tensor) -> torch.Tensor:
        return self.net((X - self.mean) / self.std)

    @staticmethod
    def _move(out: torch.Tensor, P: torch.Tensor, X: torch.Tensor) -> torch.Tensor:
        """B's points P (N, M, 3) moved by the predicted pose: rotation about B's centre, then
        that centre put at A's centre plus the predicted offset (centres are the features' last
        three values of each object)."""
        R = _rotation_6d(out[:, :6])
        centre_B = X[:, -3:]
        centre_A = X[:, (X.shape[1] // 2) - 3 : X.shape[1] // 2]
        return torch.einsum("nij,nmj->nmi", R, P - centre_B[:, None]) + (centre_A + out[:, 6:])[:, None]

    def solve(self, req: SolveRequest) -> SolveReply:
        missing = {"A", "B"} - set(req.clouds)
        if missing:
            raise InvalidArgument(f"clouds: missing {sorted(missing)}; give the clouds of A and B")
        started = time.perf_counter()
        x = torch.as_tensor(self._features(req.clouds["A"], req.clouds["B"]), dtype=torch.float32)[None]
        with torch.no_grad():
            out = self._predict(x)
        R = _rotation_6d(out[:, :6])[0].numpy().astype(np.float64)
        half = x.shape[1] // 2
        centre_A, centre_B = x[0, half - 3 : half].numpy(), x[0, -3:].numpy()
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = centre_A + out[0, 6:].numpy() - R @ centre_B
        U, _, Vt = np.linalg.svd(T[:3, :3])
        T[:3, :3] = U @ Vt
        return SolveReply(Pose(T), [Solution(Pose(T), 0.0)], {}, {"regress_s": time.perf_counter() - started}, "pose_regression", "mlp")


def _random_motion(rng: np.random.Generator) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    T[:3, 3] = rng.uniform(-0.1, 0.1, 3)
    return T

"""Perception's compute: camera frames -> clean, labelled clouds of object A and object B.

fuse (back-project every frame into the world) -> crop to the workspace box -> remove the table
plane (RANSAC, open3d) -> voxel downsample -> DBSCAN (open3d) -> keep the two largest clusters,
absorbing small clusters near them (a handle cut off by an occlusion) and dropping the rest ->
label A and B by side of the table (`a_side`), as the paper's setup placed them.

`locate` finds an object seen before (one carried in the hand) in new frames: the clusters that
lie mostly near where it is expected, registered to its earlier cloud by ICP (open3d).
"""

from __future__ import annotations

import threading
import time

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from rndf_perception.config import PerceptionConfig
from rndf_protocol.camera import backproject
from rndf_protocol.errors import InvalidArgument, NotFound
from rndf_protocol.messages import LocateReply, LocateRequest, Pose, SegmentReply, SegmentRequest, transform_points

_RANSAC = threading.Lock()


class PerceptionCore:
    def __init__(self, cfg: PerceptionConfig = PerceptionConfig()) -> None:
        self.cfg = cfg

    def fuse(self, req: SegmentRequest | LocateRequest) -> np.ndarray:
        if not req.frames:
            raise InvalidArgument("frames: at least one camera frame is needed")
        clouds = []
        for i, f in enumerate(req.frames):
            if f.depth.ndim != 2 or f.depth.size == 0:
                raise InvalidArgument(f"frames[{i}].depth: expected a non-empty (H, W) image, got {f.depth.shape}")
            if f.intrinsics[0, 0] <= 0 or f.intrinsics[1, 1] <= 0:
                raise InvalidArgument(f"frames[{i}].intrinsics: focal lengths must be positive")
            clouds.append(backproject(f.depth, f.intrinsics, f.T_world_cam.matrix))
        return np.concatenate(clouds)

    def _crop_and_deplane(self, points: np.ndarray) -> np.ndarray:
        lo, hi = np.asarray(self.cfg.workspace_min), np.asarray(self.cfg.workspace_max)
        points = points[np.all((points > lo) & (points < hi), axis=1)]
        # the table top: the dominant plane near the table height
        near_table = np.abs(points[:, 2] - self.cfg.table_height) < 0.03
        if near_table.sum() > 100:
            pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points[near_table]))
            # open3d's RANSAC samples from one process-wide generator: seeded for each fit (and one
            # fit at a time), the same frames give the same plane, so a seed gives the same
            # episode (unseeded, a rack's cloud came out a point apart and the episode diverged);
            # on one thread, or its threads draw from it in whatever order the machine's load
            # schedules them (the same frames segmented four times differed once in a loaded run)
            with _RANSAC:
                threads = o3d.utility.get_max_threads()
                o3d.utility.set_max_threads(1)
                try:
                    o3d.utility.random.seed(0)
                    (a, b, c, d), _ = pcd.segment_plane(self.cfg.plane_distance, 3, 200)
                finally:
                    o3d.utility.set_max_threads(threads)
            normal = np.array([a, b, c])
            if abs(normal[2]) > 0.9:  # horizontal: the table, not the side of a box
                dist = (points @ normal + d) / np.linalg.norm(normal)
                points = points[dist * np.sign(c) > self.cfg.plane_distance]
        else:
            points = points[points[:, 2] > self.cfg.table_height + self.cfg.plane_distance]
        return points

    def _scene_points(self, fused: np.ndarray) -> np.ndarray:
        if len(fused) == 0:
            raise NotFound("no valid depth in any frame: check the cameras")
        return self._crop_and_deplane(fused)

    def objects(self, points: np.ndarray) -> list[np.ndarray]:
        """Object clouds, largest first."""
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)).voxel_down_sample(self.cfg.voxel)
        pts = np.asarray(pcd.points)
        if len(pts) == 0:
            return []
        labels = np.asarray(pcd.cluster_dbscan(self.cfg.cluster_eps, self.cfg.cluster_min_points))
        clusters = [pts[labels == k] for k in range(labels.max() + 1)]
        clusters.sort(key=len, reverse=True)
        big = [c for c in clusters if len(c) >= self.cfg.min_object_points]
        small = [c for c in clusters if len(c) < self.cfg.min_object_points]
        for piece in small:
            gaps = [np.min(np.linalg.norm(obj[:, None] - piece[None], axis=-1)) for obj in big]
            if gaps and min(gaps) < self.cfg.merge_distance:
                k = int(np.argmin(gaps))
                big[k] = np.concatenate([big[k], piece])
        return big

    def segment(self, req: SegmentRequest) -> SegmentReply:
        start = time.perf_counter()
        roles = sorted(req.categories)
        if roles != ["A", "B"]:
            raise InvalidArgument(f"categories: expected roles A and B, got {roles}")
        fused = self.fuse(req)
        objects = self.objects(self._scene_points(fused))
        if len(objects) < 2:
            raise NotFound(
                f"found {len(objects)} object(s) in the workspace, expected 2 (A: {req.categories['A']}, B: {req.categories['B']}); "
                "is one missing, out of the workspace box, or hidden from every camera?"
            )
        first, second = objects[0], objects[1]
        axis = "xy".index(self.cfg.a_side[1])
        sign = 1.0 if self.cfg.a_side[0] == "+" else -1.0
        a, b = (first, second) if sign * first[:, axis].mean() > sign * second[:, axis].mean() else (second, first)
        stats = {
            "fused_points": float(len(fused)),
            "clusters": float(len(objects)),
            "points_A": float(len(a)),
            "points_B": float(len(b)),
            "seconds": time.perf_counter() - start,
        }
        return SegmentReply({"A": a.astype(np.float32), "B": b.astype(np.float32)}, stats)

    def locate(self, req: LocateRequest) -> LocateReply:
        reference = np.asarray(req.reference, np.float64)
        if reference.ndim != 2 or reference.shape[1:] != (3,) or len(reference) < self.cfg.min_object_points:
            raise InvalidArgument(f"reference: expected at least {self.cfg.min_object_points} points (N, 3), got {reference.shape}")
        if not np.all(np.isfinite(reference)):
            raise InvalidArgument("reference: contains NaN or infinite coordinates")
        points = self._scene_points(self.fuse(req))
        if req.static is not None:
            static = np.asarray(req.static, np.float64)
            if static.ndim != 2 or static.shape[1:] != (3,) or not np.all(np.isfinite(static)):
                raise InvalidArgument(f"static: expected finite points (N, 3), got {static.shape}")
            if len(static):
                # a mug brought up to a rack's peg merges with the rack into one cluster, mostly rack
                points = points[cKDTree(static).query(points)[0] > self.cfg.static_distance]
        expected = transform_points(req.expected.matrix, reference)
        clusters = self.objects(points)
        tree = cKDTree(expected)
        # a hand's fingers can cut a held object in two, so every cluster mostly near it is it
        near = [c for c in clusters if np.mean(tree.query(c)[0] < self.cfg.locate_distance) > 0.5]
        if not near:
            raise NotFound(f"no object within {self.cfg.locate_distance * 100:.0f} cm of where it was expected: it fell, or is hidden")
        seen = np.concatenate(near)
        # the new view registered onto the earlier one: every point seen now has a counterpart
        # there (that cloud is the fuller one), not the other way round
        source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(seen))
        # point-to-point: point-to-plane slid off a bottle (near-symmetric, its normals hardly
        # pin a turn about its axis) 10-17 cm in the test below
        target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(expected))
        reg = o3d.pipelines.registration
        T = np.eye(4)
        for distance in self.cfg.locate_distance / np.array([1, 2, 4, 8]):  # coarse to fine
            result = reg.registration_icp(source, target, distance, T, reg.TransformationEstimationPointToPoint())
            T = result.transformation
        # the earlier cloud lacks what lay within `plane_distance` of the table (cut as table):
        # the seen points that, taken back to where it was seen, fall there have no counterpart
        # and pulled the fit toward the object's base (a mug tilted in the hand to hang, its
        # bottom in view: 3-5 mm off along the hand's axis, 2-2.6 mm with them left out)
        back = transform_points(np.linalg.inv(req.expected.matrix) @ T, seen)
        comparable = seen[back[:, 2] > self.cfg.table_height + self.cfg.plane_distance + self.cfg.voxel]
        if len(comparable) >= self.cfg.min_object_points and len(comparable) < len(seen):
            source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(comparable))
            for distance in self.cfg.locate_distance / np.array([2, 4, 8]):
                result = reg.registration_icp(source, target, distance, T, reg.TransformationEstimationPointToPoint())
                T = result.transformation
        motion = np.linalg.inv(T) @ req.expected.matrix
        return LocateReply(Pose(motion), float(result.fitness), float(result.inlier_rmse), seen.astype(np.float32))

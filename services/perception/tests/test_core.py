"""Perception's core alone, on depth images rendered here with open3d: two boxes on the table
come back as two clouds, A the one on A's side; bad frames are clear errors."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from rndf_perception.config import PerceptionConfig
from rndf_perception.core import PerceptionCore
from rndf_protocol import InvalidArgument, NotFound
from rndf_protocol.messages import CameraFrame, Pose, SegmentRequest

TABLE = 0.625
K = np.array([[300.0, 0.0, 160.0], [0.0, 300.0, 120.0], [0.0, 0.0, 1.0]])


def _look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Camera pose in OpenCV axes (z forward, y down) looking from `eye` at `target`."""
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = eye
    return T


def _frames(boxes: list[tuple[np.ndarray, np.ndarray]]) -> list[CameraFrame]:
    scene = o3d.t.geometry.RaycastingScene()
    table = o3d.geometry.TriangleMesh.create_box(1.2, 1.6, 0.02).translate([0.1, -0.8, TABLE - 0.02])
    for centre, size in boxes:
        box = o3d.geometry.TriangleMesh.create_box(*size).translate(centre - size / 2 + [0, 0, size[2] / 2])
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(box))
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(table))
    frames = []
    for eye in ([1.3, 0.0, 1.2], [0.6, 0.8, 1.2], [0.6, -0.8, 1.2]):
        T = _look_at(np.array(eye), np.array([0.6, 0.0, TABLE]))
        rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(o3d.core.Tensor(K), o3d.core.Tensor(np.linalg.inv(T)), 320, 240)
        hit = scene.cast_rays(rays)["t_hit"].numpy()  # along each ray; rays have unit-z in the camera frame
        directions = rays.numpy()[..., 3:6] @ T[:3, :3]  # back into the camera frame
        depth = hit * directions[..., 2]
        frames.append(CameraFrame(np.where(np.isfinite(depth), depth, 0.0), K, Pose(T)))
    return frames


@pytest.fixture(scope="module")
def core():
    return PerceptionCore(PerceptionConfig())


def test_two_boxes_on_the_table_are_two_clouds_with_A_on_its_side(core):
    a_centre, b_centre = np.array([0.6, 0.2, TABLE]), np.array([0.6, -0.2, TABLE])
    frames = _frames([(a_centre, np.array([0.08, 0.08, 0.1])), (b_centre, np.array([0.06, 0.1, 0.06]))])
    reply = core.segment(SegmentRequest(frames, {"A": "mug", "B": "bowl"}))
    for role, centre, height in (("A", a_centre, 0.1), ("B", b_centre, 0.06)):
        cloud = reply.clouds[role]
        assert len(cloud) > 100
        assert np.linalg.norm(cloud[:, :2].mean(0) - centre[:2]) < 0.02, role
        assert cloud[:, 2].max() == pytest.approx(TABLE + height, abs=0.005), role
        assert cloud[:, 2].min() > TABLE, f"{role}: the table is no part of an object"


def test_one_object_is_not_found_and_bad_requests_are_invalid(core):
    frames = _frames([(np.array([0.6, 0.2, TABLE]), np.array([0.08, 0.08, 0.1]))])
    with pytest.raises(NotFound, match="found 1 object"):
        core.segment(SegmentRequest(frames, {"A": "mug", "B": "bowl"}))
    with pytest.raises(InvalidArgument, match="roles A and B"):
        core.segment(SegmentRequest(frames, {"A": "mug"}))


def test_the_same_frames_give_the_same_clouds(core):
    """The table's RANSAC is seeded: noisy depth, segmented again and again, to the bit."""
    frames = _frames(
        [(np.array([0.6, 0.2, TABLE]), np.array([0.08, 0.08, 0.1])), (np.array([0.6, -0.2, TABLE]), np.array([0.06, 0.1, 0.06]))]
    )
    rng = np.random.default_rng(0)
    noisy = [CameraFrame(f.depth + rng.normal(0, 0.002, f.depth.shape) * (f.depth > 0), f.intrinsics, f.T_world_cam) for f in frames]
    replies = [core.segment(SegmentRequest(noisy, {"A": "mug", "B": "bowl"})) for _ in range(4)]
    for reply in replies[1:]:
        for role in ("A", "B"):
            np.testing.assert_array_equal(reply.clouds[role], replies[0].clouds[role])

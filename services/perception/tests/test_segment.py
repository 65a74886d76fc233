"""Perception on rendered scenes, scored against the simulator's ground-truth masks."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from rndf_perception.core import PerceptionCore
from rndf_protocol import InvalidArgument, NotFound
from rndf_protocol.messages import CameraFrame, Pose, SegmentRequest
from rndf_sim.objects import make_object
from rndf_sim.world import TABLE_HEIGHT, World

PAIRS = [("rack", "mug", 1040), ("mug", "bowl", 1041), ("container", "bottle", 1042)]


@pytest.fixture(scope="module")
def world():
    w = World()
    yield w
    w.close()


def _scene(world: World, cat_a: str, cat_b: str, instance: int) -> None:
    rng = np.random.default_rng(instance)
    for role, cat, y in (("A", cat_a, 0.18), ("B", cat_b, -0.18)):
        world.place_upright(role, make_object(cat, instance), rng, xy=np.array([0.55, y]))


def _frames(world: World, cameras: int, noise: float) -> list[CameraFrame]:
    return [
        CameraFrame(np.nan_to_num(depth, posinf=0.0), cam.intrinsics.matrix, Pose(cam.T_world_cam))
        for cam, depth, _ in world.capture(cameras, noise, np.random.default_rng(0))
    ]


def _precision_recall(found: np.ndarray, truth: np.ndarray, tol: float) -> tuple[float, float]:
    precision = float(np.mean(cKDTree(truth).query(found)[0] < tol))
    recall = float(np.mean(cKDTree(found).query(truth)[0] < tol))
    return precision, recall


@pytest.mark.parametrize(("cameras", "noise"), [(4, 0.0), (4, 0.002), (1, 0.0)])
@pytest.mark.parametrize(("cat_a", "cat_b", "instance"), PAIRS)
def test_segmentation_matches_ground_truth(world, cat_a, cat_b, instance, cameras, noise):
    _scene(world, cat_a, cat_b, instance)
    frames = world.capture(cameras, noise, np.random.default_rng(0))
    req = SegmentRequest(_frames(world, cameras, noise), {"A": cat_a, "B": cat_b})
    reply = PerceptionCore().segment(req)
    tol = 0.006 + 3 * noise
    for role in ("A", "B"):
        truth = world.object_cloud(role, frames)
        truth = truth[truth[:, 2] > TABLE_HEIGHT + 0.008]  # the table-plane margin is removed by design
        precision, recall = _precision_recall(reply.clouds[role], truth, tol)
        assert precision > 0.97, (role, precision)
        assert recall > 0.9, (role, recall)


def test_missing_object_fails_clearly(world):
    _scene(world, "rack", "mug", 1043)
    world.remove("B")
    with pytest.raises(NotFound, match=r"found 1 object\(s\).*expected 2"):
        PerceptionCore().segment(SegmentRequest(_frames(world, 4, 0.0), {"A": "rack", "B": "mug"}))


def test_bad_requests(world):
    with pytest.raises(InvalidArgument, match="frames"):
        PerceptionCore().segment(SegmentRequest([], {"A": "rack", "B": "mug"}))
    with pytest.raises(InvalidArgument, match="roles A and B"):
        PerceptionCore().segment(SegmentRequest(_frames(world, 1, 0.0), {"A": "rack"}))

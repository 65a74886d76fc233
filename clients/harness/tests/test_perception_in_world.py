"""Perception on rendered scenes, scored against the simulator's ground-truth masks."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from rndf_perception.core import PerceptionCore
from rndf_protocol import InvalidArgument, NotFound
from rndf_protocol.messages import CameraFrame, LocateRequest, Pose, SegmentRequest, transform_points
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


def _surface_gap(T: np.ndarray, truth: np.ndarray, points: np.ndarray) -> float:
    """How far the surface moved by T lies from where it truly is (95th percentile, m): a turn
    about a bowl's axis of symmetry cannot be seen, and does not count."""
    return float(np.percentile(cKDTree(transform_points(truth, points)).query(transform_points(T, points))[0], 95))


@pytest.mark.parametrize(("cat_a", "cat_b", "instance"), PAIRS)
def test_locate_finds_an_object_that_moved_otherwise_than_expected(world, cat_a, cat_b, instance):
    """B as a hand would hold it: lifted, but slid 1.5 cm and turned 10 deg in the fingers on
    the way; `locate` is told only of the lift and finds the whole motion from a new view."""
    _scene(world, cat_a, cat_b, instance)
    reference = PerceptionCore().segment(SegmentRequest(_frames(world, 4, 0.0), {"A": cat_a, "B": cat_b})).clouds["B"]
    lift = np.eye(4)
    lift[2, 3] = 0.12
    centre = reference.mean(0)
    slip = np.eye(4)
    slip[:3, :3] = Rotation.from_rotvec(np.radians(10) * np.array([0.6, 0.0, 0.8])).as_matrix()
    slip[:3, 3] = centre - slip[:3, :3] @ centre + [0.015, -0.005, 0.0]
    truth = lift @ slip
    world.set_pose("B", truth @ world.pose("B"))  # held still in the air: no physics step
    reply = PerceptionCore().locate(LocateRequest(_frames(world, 4, 0.002), reference, Pose(lift)))
    assert _surface_gap(lift, truth, reference) > 0.008  # what it was told is well off
    assert _surface_gap(reply.motion.matrix, truth, reference) < 0.003  # the clouds' point spacing
    assert reply.fitness > 0.9 and reply.rmse_m < 0.003
    # every point seen is on B's surface (its base too, which the table hid from the reference)
    on_B = make_object(cat_b, instance).sdf(transform_points(np.linalg.inv(world.pose("B")), reply.cloud))
    assert np.abs(on_B).max() < 0.01, "A's points were taken as B's"


def test_locate_fails_clearly(world):
    _scene(world, "rack", "mug", 1043)
    reference = PerceptionCore().segment(SegmentRequest(_frames(world, 4, 0.0), {"A": "rack", "B": "mug"})).clouds["B"]
    away = np.eye(4)
    away[0, 3] = 0.25
    with pytest.raises(NotFound, match="where it was expected"):
        PerceptionCore().locate(LocateRequest(_frames(world, 4, 0.0), reference, Pose(away)))
    for bad, why in ((reference[:3], "at least"), (np.full_like(reference, np.nan), "NaN"), (reference[:, :2], "at least")):
        with pytest.raises(InvalidArgument, match=why):
            PerceptionCore().locate(LocateRequest(_frames(world, 1, 0.0), bad, Pose.identity()))


def test_locate_leaves_out_what_has_not_moved(world):
    """A mug brought up within a centimetre of the rack (as to a peg) merges with it into one
    cluster, mostly rack: told the rack's earlier cloud, locate finds the mug."""
    _scene(world, "rack", "mug", 1043)
    clouds = PerceptionCore().segment(SegmentRequest(_frames(world, 4, 0.0), {"A": "rack", "B": "mug"})).clouds
    gap, nearest = cKDTree(clouds["A"]).query(clouds["B"])
    toward = clouds["A"][nearest[np.argmin(gap)]] - clouds["B"][np.argmin(gap)]
    move = np.eye(4)
    move[:3, 3] = toward * (1 - 0.008 / np.linalg.norm(toward))  # 8 mm apart
    world.set_pose("B", move @ world.pose("B"))
    frames = _frames(world, 4, 0.0)
    with pytest.raises(NotFound, match="where it was expected"):
        PerceptionCore().locate(LocateRequest(frames, clouds["B"], Pose(move)))
    reply = PerceptionCore().locate(LocateRequest(frames, clouds["B"], Pose(move), static=clouds["A"]))
    assert _surface_gap(reply.motion.matrix, move, clouds["B"]) < 0.003
    assert cKDTree(clouds["A"]).query(reply.cloud)[0].min() > 0.006, "none of the rack's points"
    with pytest.raises(InvalidArgument, match="static"):
        PerceptionCore().locate(LocateRequest(frames, clouds["B"], Pose(move), static=np.full((5, 3), np.nan)))


def test_locate_compares_only_what_the_earlier_view_could_see(world):
    """A mug turned 85 deg in the air, as a hand turns it to hang: its bottom, cut away with the
    table from the earlier cloud, is in view now. Those points have no counterpart and pulled
    the fit 3.5 mm toward the mug's base; left out, the mug is located within 3 mm."""
    _scene(world, "rack", "mug", 1043)
    reference = PerceptionCore().segment(SegmentRequest(_frames(world, 4, 0.0), {"A": "rack", "B": "mug"})).clouds["B"]
    centre = reference.mean(0)
    turn = np.eye(4)
    turn[:3, :3] = Rotation.from_euler("x", 85, degrees=True).as_matrix()
    turn[:3, 3] = centre - turn[:3, :3] @ centre + [0.0, 0.0, 0.15]
    world.set_pose("B", turn @ world.pose("B"))
    told = turn.copy()
    told[:3, 3] += [0.01, 0.0, -0.005]
    reply = PerceptionCore().locate(LocateRequest(_frames(world, 4, 0.002), reference, Pose(told)))
    bottom_in_view = transform_points(np.linalg.inv(turn), reply.cloud)[:, 2] < TABLE_HEIGHT + 0.006
    assert bottom_in_view.sum() > 20, "the test shows nothing: the mug's bottom is not in view"
    error = transform_points(reply.motion.matrix, centre[None])[0] - transform_points(turn, centre[None])[0]
    assert np.linalg.norm(error) < 0.003, f"{1e3 * np.linalg.norm(error):.1f} mm off"

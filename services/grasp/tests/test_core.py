"""The grasp core alone: antipodal grasps on a cylinder's surface points, the hand's fast
box test against the plain one, and bad requests."""

from __future__ import annotations

import numpy as np
import pytest

from rndf_grasp.config import GraspConfig
from rndf_grasp.core import GraspCore, _hand_hits
from rndf_protocol import InvalidArgument, NotFound
from rndf_protocol.messages import GraspRequest, Pose


def _cylinder(radius: float = 0.03, height: float = 0.12, n: int = 3000) -> np.ndarray:
    """Surface points of an upright cylinder (wall and top) standing on the table at (0.5, 0)."""
    rng = np.random.default_rng(0)
    theta, z = rng.uniform(0, 2 * np.pi, n), rng.uniform(0, height, n)
    wall = np.column_stack([radius * np.cos(theta), radius * np.sin(theta), z])
    r, phi = radius * np.sqrt(rng.uniform(0, 1, n // 4)), rng.uniform(0, 2 * np.pi, n // 4)
    top = np.column_stack([r * np.cos(phi), r * np.sin(phi), np.full(n // 4, height)])
    return np.concatenate([wall, top]) + [0.5, 0.0, 0.625]


def test_grasps_on_a_cylinder_close_across_it_within_reach():
    cloud = _cylinder()
    reply = GraspCore().propose(GraspRequest(cloud, count=5))
    assert 1 <= len(reply.grasps) <= 5
    assert reply.grasps[0].score == max(g.score for g in reply.grasps), "the best grasp comes first"
    for g in reply.grasps:
        T = g.pose.matrix
        assert np.linalg.norm(T[:3, 3] - [0, 0, 0.625]) < 0.82
        # the fingers close along the tool's y, level, across the cylinder's diameter, opened wider than it
        assert abs(T[2, 1]) < 0.2 and np.linalg.norm(T[:2, 3] - [0.5, 0.0]) < 0.01
        assert 0.06 <= g.width <= 0.08


def test_the_hand_is_clear_of_obstacles_all_along_its_way_in():
    """A shelf 5 cm over the cylinder's top: the fingers close below it from straight above, but
    the open hand would have to come down through it; only approaches from the side are left."""
    cloud = _cylinder()
    xy = np.random.default_rng(1).uniform(-0.06, 0.06, (2000, 2))
    shelf = np.column_stack([xy + [0.5, 0.0], np.full(len(xy), 0.625 + 0.12 + 0.05)])
    core = GraspCore()
    assert GraspCore(GraspConfig(approach_m=0.0)).propose(GraspRequest(cloud, shelf, count=5)).grasps[0].pose.matrix[2, 2] < -0.9
    for g in core.propose(GraspRequest(cloud, shelf, count=5)).grasps:
        assert g.pose.matrix[2, 2] > -0.8, "a grasp from above, through the shelf"


def test_gravity_s_lever_about_the_grasp_is_taken_where_b_is_put():
    """A grasp 5 cm above B's centre: no lever on the lift (the weight hangs below the hand), its
    whole height once B is laid on its side; and laid so, the best grasp is at the height of its
    centre, and the best few nearer it than those for the lift alone."""
    centre = np.array([0.5, 0.0, 0.685])
    T = np.eye(4)
    T[:3, 3] = centre + [0.0, 0.0, 0.05]
    on_its_side = np.eye(4)
    on_its_side[:3, :3] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]
    assert GraspCore._lever(centre, T, None) == pytest.approx(0.0)
    assert GraspCore._lever(centre, T, on_its_side) == pytest.approx(0.05)
    cloud = _cylinder()
    laid = np.eye(4)
    laid[:3, :3] = on_its_side[:3, :3]
    laid[:3, 3] = cloud.mean(0) - laid[:3, :3] @ cloud.mean(0) + [0.0, 0.0, 0.2]

    def off_centre(places: list[Pose]) -> np.ndarray:  # the best three's heights over B's centre
        return np.array(
            [g.pose.matrix[2, 3] - cloud.mean(0)[2] for g in GraspCore().propose(GraspRequest(cloud, count=3, places=places)).grasps]
        )

    laid_down, lifted_only = off_centre([Pose(laid)]), off_centre([])
    assert abs(laid_down[0]) < 0.01, laid_down
    assert np.abs(laid_down).mean() < 0.5 * np.abs(lifted_only).mean(), (laid_down, lifted_only)


def test_a_pair_closing_straight_up_gets_a_hand_from_the_side():
    """Contacts exactly one above the other (a flat base under its inside floor): the approach
    cannot come from above, and the frame is still a rotation, not NaN."""
    T = GraspCore()._frame(np.array([0.5, 0.0, 0.625]), np.array([0.5, 0.0, 0.629]))
    assert np.isfinite(T).all()
    assert np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-9) and np.linalg.det(T[:3, :3]) == pytest.approx(1.0)
    assert abs(T[2, 2]) < 1e-9, "the approach is level"


def test_a_finer_grid_is_tried_where_the_coarse_one_leaves_no_grasp():
    """Thinned to 3 cm cubes, a 6 cm cylinder keeps no pair of facing points (as a 4 mm grid
    merges the faces of a 3 mm bowl wall); the next grid in the list still finds its grasps."""
    cloud = _cylinder()
    with pytest.raises(NotFound):
        GraspCore(GraspConfig(voxels_m=(0.03,))).propose(GraspRequest(cloud, count=5))
    assert len(GraspCore(GraspConfig(voxels_m=(0.03, 0.004))).propose(GraspRequest(cloud, count=5)).grasps) == 5


def test_the_whole_hand_is_kept_above_the_table():
    """A grasp 1.5 cm over the table: from straight above its fingertips clear the table; tilted
    75 deg about the closing line they still do, but the side of the hand is in the table."""
    core = GraspCore()
    down = np.array([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]])  # the approach (z) straight down
    frames = np.stack([np.eye(4)] * 2)
    frames[:, :3, 3] = [0.5, 0.0, core.cfg.table_height + 0.015]
    tilt = np.deg2rad(75)
    about_y = np.array([[np.cos(tilt), 0, np.sin(tilt)], [0, 1, 0], [-np.sin(tilt), 0, np.cos(tilt)]])
    frames[0, :3, :3], frames[1, :3, :3] = down, about_y @ down
    fingertips_low = frames[:, 2, 3] + frames[:, 2, 2] * 0.0074
    assert (fingertips_low > core.cfg.table_height + 0.005).all()
    assert core._below_table(frames, 0.03).tolist() == [False, True]


def _in_box(points: np.ndarray, T: np.ndarray, centre: np.ndarray, half: np.ndarray) -> bool:
    """Every point moved into the box's frame: the plain test the service's prefiltered one must match."""
    local = (points - T[:3, 3]) @ T[:3, :3] - centre
    return bool(np.any(np.all(np.abs(local) < half, axis=1)))


def test_the_prefiltered_hand_test_is_the_plain_box_test():
    """One contact pair's approaches (turned about its closing line) against points scattered
    around the hand, many of them inside one box or another."""
    core = GraspCore()
    rng = np.random.default_rng(3)
    agreed = hits = 0
    for _ in range(40):
        p1 = rng.uniform(-0.05, 0.05, 3) + [0.5, 0.0, 0.7]
        p2 = p1 + rng.normal(size=3) / 30
        frames = np.stack([core._frame(p1, p2, tilt) for tilt in core.cfg.approach_tilts_deg])
        centres, halves = core._hand_boxes(float(np.linalg.norm(p2 - p1)) + 0.01)
        points = (p1 + p2) / 2 + rng.normal(0, 0.06, (12, 3))
        fast = _hand_hits(points, frames, centres, halves)
        plain = [any(_in_box(points, T, c, h) for c, h in zip(centres, halves, strict=True)) for T in frames]
        agreed += int(np.array_equal(fast, plain))
        hits += int(np.sum(plain))
    assert agreed == 40 and 0 < hits < 200, (agreed, hits)


def test_bad_requests():
    with pytest.raises(InvalidArgument, match="at least 30"):
        GraspCore().propose(GraspRequest(np.zeros((5, 3))))
    far = np.random.default_rng(0).normal(0, 0.02, (500, 3)) + [3.0, 0, 1.0]  # out of reach
    with pytest.raises(NotFound, match="no collision-free, reachable"):
        GraspCore().propose(GraspRequest(far))

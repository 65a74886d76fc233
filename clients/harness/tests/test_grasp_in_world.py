"""Antipodal grasps on rendered clouds of real-size objects."""

from __future__ import annotations

import numpy as np
import pytest

from rndf_grasp.config import GraspConfig
from rndf_grasp.core import FINGER_HALF, PALM_HALF, GraspCore
from rndf_protocol import NotFound
from rndf_protocol.messages import GraspRequest, Pose
from rndf_sim.objects import make_object
from rndf_sim.world import World


@pytest.fixture(scope="module")
def clouds():
    world = World()
    out = {}
    for k, category in enumerate(["mug", "bowl", "bottle"]):
        world.place_upright(category, make_object(category, 1060 + k), np.random.default_rng(k), xy=np.array([0.5, -0.2 + 0.2 * k]))
    frames = world.capture(4)
    out = {c: world.object_cloud(c, frames) for c in ["mug", "bowl", "bottle"]}
    world.close()
    return out


@pytest.mark.parametrize("category", ["mug", "bowl", "bottle"])
def test_grasps_are_antipodal_free_and_reachable(clouds, category):
    cloud = clouds[category]
    reply = GraspCore().propose(GraspRequest(cloud, count=5))
    assert 1 <= len(reply.grasps) <= 5
    scores = [g.score for g in reply.grasps]
    assert scores == sorted(scores, reverse=True)
    for g in reply.grasps:
        T = g.pose.matrix
        assert 0.005 < g.width <= 0.08
        assert np.linalg.norm(T[:3, 3] - [0, 0, 0.625]) < 0.82
        # the TCP sits between points of the object, within its extent
        assert np.all(T[:3, 3] > cloud.min(0) - 0.01) and np.all(T[:3, 3] < cloud.max(0) + 0.01)
        # no object point inside either finger pad (beyond the contacts)
        local = (cloud - T[:3, 3]) @ T[:3, :3]
        for side in (-1, 1):
            pad = np.array([0.0, side * (g.width / 2 + FINGER_HALF[1]), 0.0])
            inside = np.all(np.abs(local - pad) < FINGER_HALF * [1, 0.5, 1], axis=1)
            assert inside.sum() <= 3


def test_obstacles_exclude_grasps_that_would_hit_them(clouds):
    core = GraspCore()
    best = core.propose(GraspRequest(clouds["bottle"], count=1)).grasps[0].pose.matrix
    # a slab of obstacle points right where that grasp's palm goes
    palm = best[:3, :3] @ np.array([0, 0, -0.045]) + best[:3, 3]
    slab = palm + np.random.default_rng(0).uniform(-0.02, 0.02, (300, 3))
    try:
        others = core.propose(GraspRequest(clouds["bottle"], obstacles=slab, count=5)).grasps
    except NotFound:  # every grasp near the slab is excluded, the blocked one with them
        others = []
    # the blocked hand pose is gone; the same contacts approached from another side (a tilt
    # about the closing line) keep their palm clear of the slab and may stay
    assert not any(np.allclose(g.pose.matrix, best, atol=1e-6) for g in others)
    for g in others:
        assert not _palm_meets(g.pose.matrix, slab), "a proposed hand's palm meets the slab"


def _in_box(points: np.ndarray, T: np.ndarray, centre: np.ndarray, half: np.ndarray) -> bool:
    """Every point moved into the box's frame: the plain test the service's prefiltered one must match."""
    local = (points - T[:3, 3]) @ T[:3, :3] - centre
    return bool(np.any(np.all(np.abs(local) < half, axis=1)))


def _palm_meets(T: np.ndarray, points: np.ndarray) -> bool:
    return _in_box(points, T, np.array([0.0, 0.0, -GraspConfig().finger_depth - PALM_HALF[2]]), PALM_HALF)


def test_places_exclude_grasps_whose_hand_would_hit_a_there(clouds):
    """A container's wall where the best grasp's palm would be once the bottle is lowered into
    it: with the place given, no proposed hand meets it there."""
    core = GraspCore()
    best = core.propose(GraspRequest(clouds["bottle"], count=1)).grasps[0].pose.matrix
    place = np.eye(4)
    place[:3, 3] = [0.0, 0.3, 0.0]  # B carried 30 cm sideways
    palm = (place @ best)[:3, :3] @ np.array([0, 0, -0.045]) + (place @ best)[:3, 3]
    wall = palm + np.random.default_rng(0).uniform(-0.02, 0.02, (300, 3))
    grasps = core.propose(GraspRequest(clouds["bottle"], obstacles=wall, count=10, places=[Pose(place)])).grasps
    assert grasps and all(np.linalg.norm(g.pose.matrix[:3, 3] - best[:3, 3]) > 1e-6 for g in grasps)
    for g in grasps:
        local = (wall - (place @ g.pose.matrix)[:3, 3]) @ (place @ g.pose.matrix)[:3, :3] - [0, 0, -0.045]
        assert not np.any(np.all(np.abs(local) < PALM_HALF, axis=1))


def test_a_place_no_hand_clears_still_gets_grasps_for_the_planner_to_judge(clouds):
    core = GraspCore()
    place = np.eye(4)
    place[:3, 3] = [0.0, 0.6, 0.0]  # far enough that the box around it is nowhere near the pick
    placed = clouds["bottle"] + place[:3, 3]
    box = placed.min(0) - 0.12 + np.random.default_rng(0).uniform(0, 1, (20000, 3)) * (placed.max(0) - placed.min(0) + 0.24)
    fallback = core.propose(GraspRequest(clouds["bottle"], obstacles=box, count=5, places=[Pose(place)])).grasps
    assert len(fallback) == 5 and [g.score for g in fallback] == sorted((g.score for g in fallback), reverse=True)


def test_proposals_are_spread_not_copies_of_one_grasp(clouds):
    grasps = GraspCore().propose(GraspRequest(clouds["bottle"], count=10)).grasps
    T = [g.pose.matrix for g in grasps]
    for a in range(len(T)):
        for b in range(a):
            close = np.linalg.norm(T[a][:3, 3] - T[b][:3, 3]) < 0.015 and T[a][:3, 2] @ T[b][:3, 2] > np.cos(np.deg2rad(25))
            assert not close, (a, b)

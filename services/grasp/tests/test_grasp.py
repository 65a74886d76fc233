"""Antipodal grasps on rendered clouds of real-size objects."""

from __future__ import annotations

import numpy as np
import pytest

from rndf_grasp.core import FINGER_HALF, GraspCore
from rndf_protocol import InvalidArgument, NotFound
from rndf_protocol.messages import GraspRequest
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
    assert all(np.linalg.norm(g.pose.matrix[:3, 3] - best[:3, 3]) > 1e-6 for g in others)


def test_bad_requests():
    with pytest.raises(InvalidArgument, match="at least 30"):
        GraspCore().propose(GraspRequest(np.zeros((5, 3))))
    far = np.random.default_rng(0).normal(0, 0.02, (500, 3)) + [3.0, 0, 1.0]  # out of reach
    with pytest.raises(NotFound, match="no collision-free, reachable"):
        GraspCore().propose(GraspRequest(far))

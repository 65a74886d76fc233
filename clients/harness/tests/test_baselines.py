"""Patch Match: registering moved copies of a demo's own clouds recovers the demo's relation."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from rndf_harness.baselines import PatchMatch
from rndf_protocol import InvalidArgument
from rndf_protocol.demos import load_demos
from rndf_protocol.messages import SolveRequest
from rndf_solver.core import SHIPPED_DEMOS

DEMOS = SHIPPED_DEMOS


def _motion(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", rng.uniform(-np.pi, np.pi)).as_matrix()
    T[:3, 3] = rng.uniform(-0.05, 0.05, 3)
    return T


def _apply(T: np.ndarray, X: np.ndarray) -> np.ndarray:
    return X @ T[:3, :3].T + T[:3, 3]


def test_patch_match_carries_the_demo_motion_to_moved_clouds():
    _, _, demos = load_demos(DEMOS / "bowl_on_mug")
    demo = demos[0]
    M_A, M_B = _motion(1), _motion(2)
    reply = PatchMatch([demo]).solve(SolveRequest("bowl_on_mug", {"A": _apply(M_A, demo.cloud_A), "B": _apply(M_B, demo.cloud_B)}))
    placed = _apply(reply.T_B.matrix @ M_B, demo.cloud_B)
    expected = _apply(M_A @ demo.T_B.matrix, demo.cloud_B)
    gap = float(np.median(cKDTree(expected).query(placed)[0]))
    assert gap < 0.01, f"B lands {gap * 1000:.1f} mm from where the demo's relation puts it"
    assert reply.scores["fitness"] > 0.5


def test_patch_match_refuses_missing_clouds_and_no_demos():
    _, _, demos = load_demos(DEMOS / "bowl_on_mug")
    with pytest.raises(InvalidArgument, match="missing"):
        PatchMatch(demos[:1]).solve(SolveRequest("bowl_on_mug", {"A": demos[0].cloud_A}))
    with pytest.raises(InvalidArgument, match="demos"):
        PatchMatch([])


def test_pose_regression_learns_from_the_demos_and_returns_a_rigid_pose():
    from rndf_descriptor.core import DescriptorCore
    from rndf_harness.baselines import PoseRegression

    _, cats, demos = load_demos(DEMOS / "bowl_on_mug")
    model = PoseRegression(demos[:2], cats, DescriptorCore(device="cpu"), augmentations=4, steps=300)
    assert np.mean(model.losses[-30:]) < 0.7 * np.mean(model.losses[:30]), "the Chamfer loss did not fall"
    reply = model.solve(SolveRequest("bowl_on_mug", {"A": demos[0].cloud_A, "B": demos[0].cloud_B}))
    R = reply.T_B.matrix[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-6)

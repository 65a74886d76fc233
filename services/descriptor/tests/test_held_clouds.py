"""A cloud crosses the wire once per solve: a localisation returns the id this descriptor holds
the cloud under, and a refinement naming the ids gives what it gives on the points; an id the
descriptor does not hold is NOT_FOUND, never a refinement on nothing."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rndf_descriptor.core import HELD_CLOUDS, DescriptorCore
from rndf_descriptor.energy import EnergyConfig
from rndf_protocol import InvalidArgument
from rndf_protocol.demos import load_demos
from rndf_protocol.errors import NotFound
from rndf_protocol.messages import EnergyTerm, LocalizeRequest, RefineRequest

DEMOS = Path(__file__).resolve().parents[2] / "solver" / "rndf_solver" / "demos"
NO_POINTS = np.zeros((0, 3), np.float32)


@pytest.fixture(scope="module")
def core():
    return DescriptorCore(device="cpu", energy=EnergyConfig(refine_steps=20))


@pytest.fixture(scope="module")
def localized(core):
    """Stage A and stage B of a bowl-on-mug solve, on the descriptor that will refine."""
    _, cats, demos = load_demos(DEMOS / "bowl_on_mug")
    demo = demos[0]
    rng = np.random.default_rng(0)
    queries = rng.normal(0, 0.03, (64, 3)) + demo.cloud_A.mean(0)
    target = core.latent(cats["A"], demo.cloud_A, queries)[2][0].cpu().numpy()
    stage_A = core.localize(LocalizeRequest(cats["A"], demo.cloud_A, queries, target, starts=8))
    queries_B = rng.normal(0, 0.03, (64, 3)) + demo.cloud_B.mean(0)
    target_B = core.latent(cats["B"], demo.cloud_B, queries_B)[2][0].cpu().numpy()
    stage_B = core.localize(LocalizeRequest(cats["B"], demo.cloud_B, queries_B, target_B, starts=8))
    return cats, demo, stage_A, stage_B


def _refine(core, cats, demo, points_A, points_B, id_A="", id_B=""):
    poses = np.stack([demo.T_B.matrix, demo.T_B.matrix])
    poses[1, :3, 3] += [0.0, 0.0, 0.02]
    term = EnergyTerm(cats["A"], points_A, cloud_id=id_A)
    return core.refine(RefineRequest(cats["B"], points_B, poses, [term], collision_weight=1.0, cloud_id=id_B))


def test_a_localisation_names_the_cloud_it_searched_and_the_same_cloud_the_same(localized, core):
    cats, demo, stage_A, stage_B = localized
    assert stage_A.cloud_id and stage_B.cloud_id and stage_A.cloud_id != stage_B.cloud_id
    again = core.localize(LocalizeRequest(cats["A"], demo.cloud_A.copy(), np.zeros((4, 3)), np.zeros((4, _dim(core, cats["A"])))))
    assert again.cloud_id == stage_A.cloud_id


def _dim(core, category: str) -> int:
    return core.model(category)[0].cfg.descriptor_dim


def test_refining_by_cloud_ids_is_refining_on_the_points(localized, core):
    cats, demo, stage_A, stage_B = localized
    by_points = _refine(core, cats, demo, demo.cloud_A, demo.cloud_B)
    by_ids = _refine(core, cats, demo, NO_POINTS, NO_POINTS, stage_A.cloud_id, stage_B.cloud_id)
    np.testing.assert_allclose(by_ids.poses, by_points.poses, atol=1e-6)
    np.testing.assert_allclose(by_ids.energies, by_points.energies, atol=1e-6)
    np.testing.assert_array_equal(by_ids.penetration, by_points.penetration)


def test_a_cloud_id_this_descriptor_does_not_hold_is_not_found(localized, core):
    cats, demo, stage_A, stage_B = localized
    with pytest.raises(NotFound, match=r"terms\[0\]"):
        _refine(core, cats, demo, NO_POINTS, demo.cloud_B, "0" * 32)
    with pytest.raises(NotFound, match=r"^NOT_FOUND: points"):
        _refine(core, cats, demo, NO_POINTS, NO_POINTS, stage_A.cloud_id, stage_A.cloud_id)  # A's id is no cloud of B's category
    fresh = DescriptorCore(device="cpu")  # another replica: it never saw these clouds
    with pytest.raises(NotFound):
        fresh.refine(
            RefineRequest(cats["B"], NO_POINTS, demo.T_B.matrix[None], [EnergyTerm(cats["A"], demo.cloud_A)], cloud_id=stage_B.cloud_id)
        )


def test_no_points_and_no_id_is_a_clear_error(localized, core):
    cats, demo, _, _ = localized
    with pytest.raises(InvalidArgument, match="points: 0 points"):
        _refine(core, cats, demo, demo.cloud_A, NO_POINTS)


def test_an_evicted_cloud_is_not_found_and_its_points_still_serve(localized):
    cats, demo, _, _ = localized
    small = DescriptorCore(device="cpu", energy=EnergyConfig(refine_steps=5))
    queries = np.zeros((4, 3))
    target = np.zeros((4, _dim(small, cats["A"])))
    first = small.localize(LocalizeRequest(cats["A"], demo.cloud_A, queries, target, starts=2))
    for k in range(HELD_CLOUDS + 1):  # more clouds than it holds
        small.localize(LocalizeRequest(cats["A"], demo.cloud_A + [0.001 * (k + 1), 0.0, 0.0], queries, target, starts=2))
    with pytest.raises(NotFound):
        _refine(small, cats, demo, NO_POINTS, demo.cloud_B, first.cloud_id)
    assert len(_refine(small, cats, demo, demo.cloud_A, demo.cloud_B).poses) == 2

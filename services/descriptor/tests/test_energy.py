"""The pair energy (EBM): fitted from demos it pulls perturbed poses back toward the
demonstrated one; refinement against A's collision term pushes B out of A and reports how much
of B is inside A; bad input is refused."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from rndf_descriptor.core import DescriptorCore
from rndf_descriptor.energy import CLEARANCE_M, EnergyConfig
from rndf_protocol import InvalidArgument
from rndf_protocol.demos import load_demos
from rndf_protocol.messages import EnergyTerm, EnergyTrainRequest, RefineRequest

DEMOS = Path(__file__).resolve().parents[2] / "solver" / "rndf_solver" / "demos"


@pytest.fixture(scope="module")
def core():
    return DescriptorCore(device="cpu", energy=EnergyConfig(train_steps=40, augmentations=2, refine_steps=30))


@pytest.fixture(scope="module")
def bowl_on_mug():
    _, cats, demos = load_demos(DEMOS / "bowl_on_mug")
    return cats, demos[:4]


@pytest.fixture(scope="module")
def fitted(core, bowl_on_mug):
    cats, demos = bowl_on_mug
    return core.train_energy(EnergyTrainRequest(cats["A"], cats["B"], demos, seed=0))


def _final(demo) -> np.ndarray:
    T = demo.T_B.matrix
    return demo.cloud_B @ T[:3, :3].T + T[:3, 3]


def test_fitted_energy_pulls_perturbed_demos_back(fitted):
    assert fitted.parameters.ndim == 1 and fitted.hidden == 64 and fitted.model_version
    figures = fitted.figures
    assert figures["chamfer_refined_mm"] < 0.85 * figures["chamfer_perturbed_mm"], figures
    assert figures["train_steps"] == 40  # what a re-teach of the same task needs to fit it alike


def test_refine_ranks_candidates_by_energy_and_improves_a_shifted_pose(core, fitted, bowl_on_mug):
    cats, demos = bowl_on_mug
    demo = demos[0]
    shifted = demo.T_B.matrix.copy()
    shifted[:3, 3] += [0.03, -0.02, 0.02]
    reply = core.refine(
        RefineRequest(
            cats["B"],
            demo.cloud_B,
            np.stack([shifted, demo.T_B.matrix]),
            [EnergyTerm(cats["A"], demo.cloud_A, fitted.parameters, fitted.hidden)],
        )
    )
    assert reply.poses.shape == (2, 4, 4) and np.all(np.diff(reply.energies) >= 0)
    np.testing.assert_allclose(
        reply.poses[:, :3, :3] @ reply.poses[:, :3, :3].transpose(0, 2, 1), np.broadcast_to(np.eye(3), (2, 3, 3)), atol=1e-5
    )
    final = _final(demo)

    def gap(T: np.ndarray) -> float:
        return float(np.median(cKDTree(final).query(demo.cloud_B @ T[:3, :3].T + T[:3, 3])[0]))

    moved_from_shift = min(gap(T) for T in reply.poses)
    assert moved_from_shift < gap(shifted), "refinement moved no candidate closer to the demonstrated pose"


def test_refining_in_parts_at_once_gives_what_one_batch_gives(core, fitted, bowl_on_mug):
    from rndf_descriptor.energy import PairEnergy, Term, refine

    cats, demos = bowl_on_mug
    demo = demos[1]
    rng = np.random.default_rng(5)
    poses = np.stack([demo.T_B.matrix] * 5)
    poses[:, :3, 3] += rng.normal(0, 0.02, (5, 3))
    model_A, latent_A, _, _ = core.latent(cats["A"], demo.cloud_A)
    model_B, latent_B, fit_B, _, _ = core._encoded(cats["B"], *core._entry(cats["B"], demo.cloud_B), None)
    energy = PairEnergy.from_flat(model_A.cfg.descriptor_dim, fitted.hidden, fitted.parameters)
    one_poses, one_energies, one_through = refine(
        [Term(model_A, latent_A, energy, None)], model_B, latent_B, demo.cloud_B, poses, 0.0, 30, penetration_points=fit_B
    )
    reply = core.refine(
        RefineRequest(cats["B"], demo.cloud_B, poses, [EnergyTerm(cats["A"], demo.cloud_A, fitted.parameters, fitted.hidden)])
    )
    np.testing.assert_array_equal(reply.order, np.argsort(one_energies, kind="stable"))  # the same order of the same candidates
    np.testing.assert_allclose(reply.poses, one_poses[reply.order], rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(reply.energies, one_energies[reply.order], rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(reply.penetration, one_through[reply.order], rtol=1e-4, atol=1e-5)


def test_collision_term_moves_B_off_A(core, bowl_on_mug):
    cats, demos = bowl_on_mug
    demo = demos[0]
    sunk = demo.T_B.matrix.copy()
    sunk[2, 3] -= 0.02  # the bowl 2 cm down into the mug's walls
    model, _ = core.model(cats["A"])
    _, latent, _, _ = core.latent(cats["A"], demo.cloud_A)

    def in_clearance(T: np.ndarray) -> float:
        pts = torch.as_tensor(demo.cloud_B @ T[:3, :3].T + T[:3, 3], dtype=torch.float32)[None]
        with torch.no_grad():
            return float((model.sdf(latent, pts) < CLEARANCE_M).float().mean())

    term = EnergyTerm(cats["A"], demo.cloud_A)  # no learned energy: collision only
    reply = core.refine(RefineRequest(cats["B"], demo.cloud_B, sunk[None], [term], collision_weight=1.0, steps=40))
    before, after = in_clearance(sunk), in_clearance(reply.poses[0])
    assert before > 0.05 and after < 0.3 * before, (before, after)


def test_refine_reports_how_much_of_B_is_inside_A(core):
    _, cats, demos = load_demos(DEMOS / "mug_on_rack")
    for demo in demos[:2]:
        hung = demo.T_B.matrix
        # the mug moved sideways onto the rack's post: the post goes through it
        through_post = hung.copy()
        through_post[:2, 3] += (demo.cloud_A.mean(0) - _final(demo).mean(0))[:2]
        term = EnergyTerm(cats["A"], demo.cloud_A)  # no learned energy: the poses are only judged
        reply = core.refine(RefineRequest(cats["B"], demo.cloud_B, np.stack([hung, through_post]), [term]))
        np.testing.assert_allclose(reply.poses[list(reply.order).index(0)], hung, atol=1e-6)  # nothing to descend on
        penetration = dict(zip(reply.order.tolist(), reply.penetration.tolist(), strict=True))
        assert penetration[0] < 0.005 < penetration[1], penetration


def test_bad_energy_requests_are_refused(core, fitted, bowl_on_mug):
    cats, demos = bowl_on_mug
    demo = demos[0]
    good = RefineRequest(
        cats["B"], demo.cloud_B, demo.T_B.matrix[None], [EnergyTerm(cats["A"], demo.cloud_A, fitted.parameters, fitted.hidden)]
    )
    with pytest.raises(InvalidArgument, match=r"terms\[0\].parameters"):
        core.refine(replace(good, terms=[EnergyTerm(cats["A"], demo.cloud_A, fitted.parameters[:-3], fitted.hidden)]))
    with pytest.raises(InvalidArgument, match="terms"):
        core.refine(replace(good, terms=[]))
    with pytest.raises(InvalidArgument, match="poses"):
        core.refine(replace(good, poses=np.zeros((0, 4, 4))))
    with pytest.raises(InvalidArgument, match="category"):
        core.refine(replace(good, category="teapot"))
    with pytest.raises(InvalidArgument, match="demos"):
        core.train_energy(EnergyTrainRequest(cats["A"], cats["B"], []))
    with pytest.raises(InvalidArgument, match=r"demos\[0\].cloud_B"):
        core.train_energy(EnergyTrainRequest(cats["A"], cats["B"], [replace(demo, cloud_B=demo.cloud_B[:3])]))


def test_energies_compose_as_a_weighted_sum(core, fitted, bowl_on_mug):
    """One pose judged against two relations at once: the terms add (with their weights), and
    the clearance term adds on top."""
    from rndf_descriptor.energy import PairEnergy, Term, total_energy

    cats, demos = bowl_on_mug
    model_A, _ = core.model(cats["A"])
    model_B, _ = core.model(cats["B"])
    energy = PairEnergy.from_flat(model_A.cfg.descriptor_dim, fitted.hidden, fitted.parameters)
    latents = [core.latent(cats["A"], d.cloud_A)[1] for d in demos[:2]]
    final = _final(demos[0]) - [0.0, 0.0, 0.01]  # the bowl 1 cm down into the mug's rim
    nearest = np.argsort(cKDTree(demos[0].cloud_A).query(final)[0])[:64]
    pts = torch.from_numpy(final[nearest].astype(np.float32))
    desc_B = model_B.descriptors(core.latent(cats["B"], _final(demos[0]))[1], pts[None])[0]
    one = [Term(model_A, latents[0], energy, desc_B)]
    two = [*one, Term(model_A, latents[1], energy, desc_B, weight=0.5)]
    with torch.no_grad():
        e1 = total_energy(one, pts[None], 0.0)
        e2 = total_energy([two[1]], pts[None], 0.0)
        both = total_energy(two, pts[None], 0.0)
        with_clearance = total_energy(two, pts[None], 2.0)
    torch.testing.assert_close(both, e1 + e2)
    assert float(with_clearance - both) > 0.0, "the bowl's points at the rim lie within the clearance band"

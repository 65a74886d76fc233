"""The VN-NDF: exact SE(3) equivariance, the degenerate-encoder fix, density normalisation."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from rndf_descriptor.density import normalize_density
from rndf_descriptor.model import NDF, NDFConfig, knn_edges
from rndf_harness.dataset import render_cloud
from rndf_sim.objects import make_object


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return NDF().eval()


def _mug_cloud(seed: int = 0) -> np.ndarray:
    obj = make_object("mug", 1010)
    mesh = obj.mesh.copy()
    mesh.apply_translation(-mesh.bounds.mean(0))
    return normalize_density(render_cloud(mesh, np.random.default_rng(seed), 3, False), 256)


@torch.no_grad()
def test_descriptors_are_se3_equivariant(model):
    rng = np.random.default_rng(1)
    P = torch.from_numpy(_mug_cloud()[None])
    X = torch.from_numpy(rng.normal(0, 0.05, (1, 200, 3)).astype(np.float32))
    base = model.descriptors(model.encode(P), X)
    assert base.shape == (1, 200, NDFConfig().descriptor_dim)
    for _ in range(5):
        R = torch.from_numpy(Rotation.random(random_state=rng).as_matrix().astype(np.float32))
        t = torch.from_numpy(rng.uniform(-1, 1, 3).astype(np.float32))
        moved = model.descriptors(model.encode(P @ R.T + t), X @ R.T + t)
        assert float((moved - base).norm() / base.norm()) < 1e-4


@torch.no_grad()
def test_latent_rotates_with_the_cloud(model):
    P = torch.from_numpy(_mug_cloud()[None])
    R = torch.from_numpy(Rotation.from_euler("xyz", [0.3, -1.1, 2.0]).as_matrix().astype(np.float32))
    z, z_rot = model.encode(P).z, model.encode(P @ R.T).z
    torch.testing.assert_close(z @ R.T, z_rot, atol=1e-4, rtol=1e-4)


@torch.no_grad()
def test_one_latent_is_shared_by_many_query_sets(model):
    """A batch-1 latent queried at S point sets (a search's starts) gives each set what it gives
    that set alone, and the SDF likewise."""
    clouds = torch.from_numpy(np.stack([_mug_cloud(0), _mug_cloud(1)]))
    latent = model.encode(clouds[:1])
    sets = torch.from_numpy(np.random.default_rng(2).normal(0, 0.05, (5, 7, 3)).astype(np.float32))
    together = model.descriptors(latent, sets)
    assert together.shape == (5, 7, NDFConfig().descriptor_dim)
    for k in range(5):
        torch.testing.assert_close(together[k], model.descriptors(latent, sets[k : k + 1])[0], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(model.sdf(latent, sets)[3], model.sdf(latent, sets[3:4])[0], atol=1e-6, rtol=1e-5)
    # a batch of latents still pairs each latent with its own query set
    both = model.encode(clouds)
    torch.testing.assert_close(
        model.descriptors(both, sets[:2])[1], model.descriptors(model.encode(clouds[1:]), sets[1:2])[0], atol=1e-5, rtol=1e-5
    )


def test_edge_features_make_the_encoder_see_shape(model):
    """Without local edge features a VN-PointNet's pooled vectors are degenerate (parallel to p,
    mean zero over a centred cloud). With them, two different shapes give different latents."""
    P = torch.from_numpy(_mug_cloud()[None])
    edge, cross = knn_edges(P - P.mean(1, keepdim=True), 16)
    assert edge.shape == cross.shape == (1, 256, 16, 3)
    bowl = make_object("bowl", 1010).mesh.copy()
    bowl.apply_translation(-bowl.bounds.mean(0))
    Q = torch.from_numpy(normalize_density(render_cloud(bowl, np.random.default_rng(0), 3, False), 256)[None])
    with torch.no_grad():
        za, zb = model.encode(P).z, model.encode(Q).z
    assert float((za - zb).norm() / za.norm()) > 0.05


def test_the_pooled_edge_layer_is_the_edge_layer_on_every_edge_averaged(model):
    """`pooled_edges` computes the edge layer through Gram matrices; it must equal the layer
    applied to every (edge, point, cross) triple and averaged over the neighbours."""
    P = torch.from_numpy(_mug_cloud()[None]) * model.cfg.coord_scale
    P = P - P.mean(1, keepdim=True)
    edge, cross = knn_edges(P, model.cfg.neighbours)
    triples = torch.stack([edge, P[:, :, None].expand_as(edge), cross], 1).permute(0, 1, 4, 2, 3)  # (1, 3, 3, N, k)
    with torch.no_grad():
        explicit = model.encoder.edge(triples).mean(-1)
        pooled = model.encoder.pooled_edges(P)
    assert pooled.shape == explicit.shape == (1, model.cfg.edge_channels, 3, 256)
    torch.testing.assert_close(pooled, explicit, atol=1e-5 * float(explicit.abs().max()), rtol=1e-4)


def test_descriptor_l1_is_the_l1_distance_of_the_descriptors(model):
    """The search's loss, formed layer by layer, equals the mean L1 distance of the full
    descriptors to the target, for several query sets sharing one latent."""
    latent = model.encode(torch.from_numpy(_mug_cloud()[None]))
    queries = torch.from_numpy(np.random.default_rng(4).normal(0, 0.05, (6, 20, 3)).astype(np.float32))
    target = torch.from_numpy(np.random.default_rng(5).normal(0, 0.05, (20, model.cfg.descriptor_dim)).astype(np.float32))
    with torch.no_grad():
        full = (model.descriptors(latent, queries) - target[None]).abs().sum(-1).mean(-1)
        torch.testing.assert_close(model.descriptor_l1(latent, queries, target), full, rtol=1e-5, atol=1e-6)


def test_density_normalisation_removes_the_render_density():
    """The same surface seen densely (near camera) and sparsely (far): after normalisation the
    clouds cover the surface the same way."""
    obj = make_object("mug", 1011)
    mesh = obj.mesh.copy()
    mesh.apply_translation(-mesh.bounds.mean(0))
    dense = render_cloud(mesh, np.random.default_rng(5), 4, False)
    sparse = dense[np.random.default_rng(0).random(len(dense)) < 0.25]
    a, b = normalize_density(dense, 256), normalize_density(sparse, 256)
    assert a.shape == b.shape == (256, 3) and a.dtype == np.float32
    from scipy.spatial import cKDTree

    gap = cKDTree(a).query(b)[0].mean()
    raw_gap = cKDTree(dense[:256]).query(sparse[:256])[0].mean()
    assert gap < 0.006 and gap < raw_gap


def test_too_few_points_are_padded_not_dropped():
    pts = np.random.default_rng(0).normal(0, 0.03, (40, 3))
    out = normalize_density(pts, 256)
    assert out.shape == (256, 3)
    assert set(map(tuple, out.round(6))) <= set(map(tuple, pts.astype(np.float32).round(6)))


def test_config_errors_name_the_field():
    with pytest.raises(ValueError, match=r"NDFConfig\.latent"):
        NDFConfig(latent=0)


@torch.no_grad()
def test_encode_best_keeps_the_hypothesis_that_fits_the_cloud(model):
    """The first hypothesis stands for the whole cloud: another one replaces it only when its
    surface passes closer to the cloud's points by more than the margin, per cloud of a batch."""
    mug = _mug_cloud()
    other = normalize_density(np.random.default_rng(3).normal(0, 0.05, (2000, 3)), 256)
    fit = torch.from_numpy(mug)[None].expand(2, -1, -1)
    right, wrong = (model.encode(torch.from_numpy(c)[None]).z for c in (mug, other))
    both = torch.from_numpy(np.stack([[other, mug], [mug, other]]))
    torch.testing.assert_close(model.encode_best(both, fit, margin=0.0).z, right.expand(2, -1, -1))
    torch.testing.assert_close(model.encode_best(both, fit, margin=1.0).z, torch.cat([wrong, right]))


def test_cloud_hypotheses_move_with_the_cloud():
    from rndf_descriptor.density import FIT_POINTS, cloud_hypotheses

    cloud = render_cloud(make_object("mug", 1010).mesh, np.random.default_rng(0), 3, False)
    hypotheses, fit = cloud_hypotheses(cloud, 256, 4)
    assert hypotheses.shape == (4, 256, 3) and fit.shape == (FIT_POINTS, 3)
    assert not np.allclose(hypotheses[0], hypotheses[1]), "the subsets differ from the whole cloud"
    R, t = Rotation.from_euler("xyz", [0.4, -0.9, 2.2]).as_matrix(), np.array([0.3, -0.2, 0.5])
    moved, moved_fit = cloud_hypotheses(cloud @ R.T + t, 256, 4)
    np.testing.assert_allclose(moved, hypotheses @ R.T + t, atol=1e-5)
    np.testing.assert_allclose(moved_fit, fit @ R.T + t, atol=1e-5)
    single, none = cloud_hypotheses(cloud, 256, 1)
    np.testing.assert_array_equal(single[0], hypotheses[0])
    assert none.shape == (0, 3)

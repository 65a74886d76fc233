"""Training on a tiny generated dataset: the loss falls, checkpoints resume, weights round-trip."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rndf_descriptor.model import NDFConfig
from rndf_descriptor.training import TrainConfig, lr_factor, train
from rndf_descriptor.weights import load_weights
from rndf_harness.dataset import DatasetSpec, generate
from rndf_protocol.messages import DescriptorsRequest

SMALL = NDFConfig(edge_channels=8, neighbours=8, hidden=16, encoder_blocks=1, latent=16, decoder_width=32, decoder_blocks=2)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("ndf")
    for split in ("train", "test"):
        generate(DatasetSpec("bowl", 12, root, split=split, seed=2), workers=1)
    return root


def _cfg(data, tmp_path, steps):
    return TrainConfig(
        ("bowl",),
        data,
        tmp_path / "run",
        tmp_path / "ndf.safetensors",
        batch=4,
        queries=128,
        lr=2e-3,
        max_steps=steps,
        checkpoint_every=10,
        eval_every=10,
        log_every=5,
        threads=1,
        model=SMALL,
    )


def test_loss_falls_and_training_resumes(data, tmp_path):
    first = train(_cfg(data, tmp_path, 20))
    ckpt = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=False)
    assert ckpt["step"] == 20
    second = train(_cfg(data, tmp_path, 40))  # resumes at 20, stops at 40
    ckpt = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=False)
    assert ckpt["step"] == 40 and second["step"] == 40
    losses = [h["loss"] for h in ckpt["history"] if "loss" in h]
    assert len(losses) == 8, "one logged loss per 5 steps, across both runs"
    assert np.mean(losses[-2:]) < 0.8 * np.mean(losses[:2]), losses
    assert first["sdf_l1_mm"] > 0
    assert (tmp_path / "run" / "loss.png").stat().st_size > 1000


def test_exported_weights_reproduce_the_model(data, tmp_path):
    train(_cfg(data, tmp_path, 10))
    model, meta = load_weights(tmp_path / "ndf.safetensors")
    assert meta["info"]["training"]["categories"] == ["bowl"] and meta["version"].startswith("ndf@")
    state = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=False)["model"]
    for k, v in model.state_dict().items():
        torch.testing.assert_close(v, state[k])
    pts = torch.from_numpy(np.random.default_rng(0).normal(0, 0.05, (1, 64, 3)).astype(np.float32))
    with torch.no_grad():
        assert model(pts, pts).shape == (1, 64)


def test_fine_tuning_starts_from_the_given_weights(data, tmp_path):
    import dataclasses

    train(_cfg(data, tmp_path / "base", 10))
    base, _ = load_weights(tmp_path / "base" / "ndf.safetensors")
    tuned_cfg = dataclasses.replace(_cfg(data, tmp_path / "tuned", 1), init=tmp_path / "base" / "ndf.safetensors", lr=1e-9)
    train(tuned_cfg)
    tuned, meta = load_weights(tmp_path / "tuned" / "ndf.safetensors")
    assert meta["info"]["train_config"]["init"].endswith("ndf.safetensors")
    for k, v in base.state_dict().items():  # one step at a vanishing rate: still the base model
        torch.testing.assert_close(tuned.state_dict()[k], v, atol=1e-6, rtol=0)
    wrong = dataclasses.replace(tuned_cfg, run_dir=tmp_path / "wrong", model=dataclasses.replace(SMALL, latent=8))
    with pytest.raises(ValueError, match="init"):
        train(wrong)


def test_the_trained_point_count_travels_with_the_weights(data, tmp_path, monkeypatch):
    import dataclasses

    from rndf_descriptor import core as core_module
    from rndf_descriptor.core import DescriptorCore

    train(dataclasses.replace(_cfg(data, tmp_path, 2), points=96))
    model, meta = load_weights(tmp_path / "ndf.safetensors")
    assert model.input_points == 96 and meta["info"]["training"]["points"] == 96
    sizes = []
    real = core_module.cloud_hypotheses

    def recorded(points, n_points, count):
        hypotheses, fit_points = real(points, n_points, count)
        sizes.append(hypotheses.shape[1])
        return hypotheses, fit_points

    monkeypatch.setattr(core_module, "cloud_hypotheses", recorded)
    cloud = np.random.default_rng(0).normal(0, 0.05, (500, 3))
    DescriptorCore(tmp_path / "ndf.safetensors", device="cpu").descriptors(DescriptorsRequest("bowl", cloud, cloud[:5]))
    assert sizes == [96], "the service normalises clouds to the model's own training size"


def test_keypoint_queries_draw_near_surface_queries_at_labelled_keypoints(data):
    from rndf_descriptor.training import CloudSet

    clouds = CloudSet(data, "train", ("bowl",), 64)
    assert clouds.at_keypoint.shape == clouds.sdf.shape and clouds.at_keypoint.any()
    half = clouds.queries.shape[1] // 2

    def share_at_keypoints(fraction: float) -> float:
        rng = np.random.default_rng(0)
        _, queries, _ = clouds.batch(rng, 64, 64, keypoint_queries=fraction)
        rng = np.random.default_rng(0)
        idx = rng.integers(len(clouds), size=64)  # the same rows the batch drew
        near = queries[:, :32].numpy()
        hits = [np.isin(near[r], clouds.queries[i, :half][clouds.at_keypoint[i, :half]]).all(-1) for r, i in enumerate(idx)]
        return float(np.mean(hits))

    uniform, weighted = share_at_keypoints(0.0), share_at_keypoints(0.5)
    assert weighted >= 0.5 and weighted > uniform + 0.2, (uniform, weighted)
    with pytest.raises(ValueError, match="keypoint_queries"):
        TrainConfig(("bowl",), keypoint_queries=1.5)
    from rndf_descriptor.training import _at_keypoint

    no_keypoints = _at_keypoint(clouds.queries[:2], np.zeros((2, 0, 3), np.float32))  # a user's meshes may have none
    assert no_keypoints.shape == (2, clouds.queries.shape[1]) and not no_keypoints.any()


def test_the_learning_rate_decays_over_the_steps_or_over_the_minutes_as_configured(data, tmp_path):
    by_steps = _cfg(data, tmp_path, 100)
    by_minutes = TrainConfig(("bowl",), max_steps=100, max_minutes=60.0, schedule="minutes")
    assert lr_factor(by_steps, 0, 59.0) == pytest.approx(1.0)
    assert lr_factor(by_steps, 50, 0.0) == pytest.approx(0.55) and lr_factor(by_steps, 100, 0.0) == pytest.approx(0.1)
    assert lr_factor(by_minutes, 99, 0.0) == pytest.approx(1.0)
    assert lr_factor(by_minutes, 0, 30.0) == pytest.approx(0.55) and lr_factor(by_minutes, 0, 90.0) == pytest.approx(0.1)
    with pytest.raises(ValueError, match=r"TrainConfig\.schedule"):
        TrainConfig(("bowl",), schedule="epochs")

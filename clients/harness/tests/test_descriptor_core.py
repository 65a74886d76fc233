"""The descriptor core with the shipped weights: validation, descriptors, and localisation."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rndf_descriptor.core import DescriptorCore
from rndf_descriptor.localize import LocalizeConfig
from rndf_descriptor.weights import WEIGHTS_DIR
from rndf_harness.dataset import render_cloud
from rndf_protocol import InvalidArgument
from rndf_protocol.messages import DescriptorsRequest, EncodeRequest, LocalizeRequest, Pose
from rndf_sim.objects import CATEGORIES, make_object


@pytest.fixture(scope="module")
def core():
    return DescriptorCore(device="cpu")


def _cloud(category: str, instance: int, T: np.ndarray | None = None, seed: int = 0) -> np.ndarray:
    mesh = make_object(category, instance).mesh.copy()
    if T is not None:
        mesh.apply_transform(T)
    centre = mesh.bounds.mean(0)
    mesh.apply_translation(-centre)
    return render_cloud(mesh, np.random.default_rng(seed), 4, False) + centre


def test_shipped_weights_cover_every_category(core):
    assert core.categories == sorted(CATEGORIES)


def test_weights_from_one_file_or_a_folder_serve_every_category_they_name(tmp_path):
    # `rndf teach/eval --weights`: other models than the shipped ones, e.g. the shared one alone
    shared = DescriptorCore(WEIGHTS_DIR / "ndf_shared.safetensors", device="cpu")
    assert shared.categories == sorted(CATEGORIES)
    assert {version.split("@")[0] for _, version in shared.models.values()} == {"ndf_shared"}
    # in a folder the first file by name that names a category serves it
    shutil.copy(WEIGHTS_DIR / "ndf_shared.safetensors", tmp_path / "ndf_shared.safetensors")
    shutil.copy(WEIGHTS_DIR / "ndf_rack.safetensors", tmp_path / "ndf_rack.safetensors")
    folder = DescriptorCore(tmp_path, device="cpu")
    assert folder.categories == sorted(CATEGORIES)
    assert folder.models["rack"][1].startswith("ndf_rack@") and folder.models["mug"][1].startswith("ndf_shared@")
    # several sources joined by os.pathsep: a candidate first, the rest from the shipped folder
    layered = DescriptorCore(f"{WEIGHTS_DIR / 'ndf_shared.safetensors'}{os.pathsep}{WEIGHTS_DIR}", device="cpu")
    assert {c for c, (_, version) in layered.models.items() if version.startswith("ndf_shared@")} == set(CATEGORIES)
    later_first = DescriptorCore(f"{WEIGHTS_DIR / 'ndf_rack.safetensors'}{os.pathsep}{tmp_path}", device="cpu")
    assert later_first.models["rack"][1].startswith("ndf_rack@") and later_first.models["bowl"][1].startswith("ndf_shared@")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="no NDF weights"):
        DescriptorCore(tmp_path / "empty", device="cpu")


def test_the_localize_benchmark_refuses_weights_it_would_not_use():
    import argparse

    from rndf_harness.cli_models import _report

    with pytest.raises(SystemExit, match="--weights is for `ndf`"):
        _report(argparse.Namespace(model="localize", weights="runs/m"))


def test_a_point_transfers_by_nearest_descriptor_to_where_it_went_on_the_moved_object(core):
    # the report's transfer figures: a mug seen afresh in another pose (its own cloud sample)
    from rndf_descriptor.density import normalize_density
    from rndf_harness.ndf_report import transfer_point

    model = core.models["mug"][0]
    obj = make_object("mug", 1003)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [2.2, 0.3, -1.0]).as_matrix()
    T[:3, 3] = [-0.1, 0.25, 0.05]
    src = normalize_density(_cloud("mug", 1003), model.input_points)
    dst = normalize_density(_cloud("mug", 1003, T, seed=1), model.input_points)
    truth = T[:3, :3] @ obj.keypoints["handle_centre"] + T[:3, 3]
    found = transfer_point(model, src, obj.keypoints["handle_centre"], dst)
    # 4000 candidates over the box leave about 1 cm between neighbours; the mug's other
    # keypoints lie 59-69 mm from its handle centre
    assert np.linalg.norm(found - truth) < 0.02


@pytest.mark.parametrize(
    ("points", "message"),
    [
        (np.zeros((0, 3)), "at least 32"),
        (np.zeros((10, 3)), "at least 32"),
        (np.random.default_rng(0).normal(0, 100.0, (500, 3)), "spans"),
        (np.zeros((500, 3)), "spans"),
    ],
)
def test_bad_clouds_are_invalid_argument(core, points, message):
    with pytest.raises(InvalidArgument, match=message):
        core.encode(EncodeRequest("mug", points))


def test_nan_and_unknown_category(core):
    pts = np.random.default_rng(0).normal(0, 0.05, (300, 3))
    bad = pts.copy()
    bad[3, 0] = np.nan
    with pytest.raises(InvalidArgument, match="NaN"):
        core.encode(EncodeRequest("mug", bad))
    with pytest.raises(InvalidArgument, match="unknown 'teapot'"):
        core.encode(EncodeRequest("teapot", pts))


def test_descriptors_shape_and_version(core):
    pts = _cloud("mug", 1020)
    reply = core.descriptors(DescriptorsRequest("mug", pts, pts[:10]))
    assert reply.descriptors.shape == (10, 640) and reply.model_version.startswith(
        "ndf_mug@"
    )  # per-category fine-tunes win over the shared model
    enc = core.encode(EncodeRequest("mug", pts))
    assert enc.latent.shape == (128, 3)


def test_localize_recovers_a_known_rigid_motion(core):
    """The same cloud moved by a known T: the pose found for the target descriptors is T."""
    cloud = _cloud("mug", 1021)
    obj = make_object("mug", 1021)
    rng = np.random.default_rng(3)
    query = obj.keypoints["handle_centre"] + rng.normal(0, 0.015, (64, 3))
    target = core.descriptors(DescriptorsRequest("mug", cloud, query)).descriptors
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [0.7, -0.4, 2.1]).as_matrix()
    T[:3, 3] = [0.3, -0.2, 0.1]
    moved = cloud @ T[:3, :3].T + T[:3, 3]
    reply = core.localize(LocalizeRequest("mug", moved, query, target, seed=1))
    best = reply.poses[0]
    found_points = query @ best[:3, :3].T + best[:3, 3]
    true_points = query @ T[:3, :3].T + T[:3, 3]
    # Gauss-Newton's last steps settle it exactly (Adam alone, 50 steps, stopped 2-30 mm short)
    assert np.median(np.linalg.norm(found_points - true_points, axis=1)) < 0.002
    assert reply.losses[0] <= reply.losses[-1] and len(reply.poses) == LocalizeConfig().refine_starts


def test_the_two_level_screen_keeps_the_starts_a_full_screen_would(core):
    """Screening every start on half the points and the best 64 on the rest refines the same
    starts as screening all of them on all the points (the best few on all are among the best
    eighth on half)."""
    from dataclasses import replace

    from rndf_descriptor.localize import localize

    cloud = _cloud("mug", 1022)
    obj = make_object("mug", 1022)
    query = obj.keypoints["handle_centre"] + np.random.default_rng(4).normal(0, 0.02, (64, 3))
    model, latent, target, _ = core.latent("mug", cloud, query)
    moved = Rotation.from_euler("xyz", [1.1, 0.3, -0.8]).apply(cloud)
    _, latent, _, _ = core.latent("mug", moved)
    two = localize(model, latent, moved, query, target[0].numpy(), LocalizeConfig())
    one = localize(model, latent, moved, query, target[0].numpy(), replace(LocalizeConfig(), screen_keep=LocalizeConfig().screen_starts))
    np.testing.assert_allclose(two.poses, one.poses, atol=1e-6)
    np.testing.assert_allclose(two.losses, one.losses, rtol=1e-6)


def test_a_share_of_starts_turns_about_z_only():
    from rndf_descriptor.localize import _initial_poses

    cloud = np.random.default_rng(0).uniform(-0.05, 0.05, (200, 3))
    R, t = _initial_poses(cloud, np.zeros(3), 40, np.random.default_rng(1), None, upright=0.25)
    assert R.shape == (40, 3, 3) and t.shape == (40, 3)
    np.testing.assert_allclose(R[:10, 2], np.broadcast_to([0, 0, 1.0], (10, 3)), atol=1e-12)  # z axis kept
    assert np.all(np.abs(R[10:, 2, 2]) < 0.9999), "the rest are uniform over SO(3)"
    with pytest.raises(ValueError, match="upright_starts"):
        LocalizeConfig(upright_starts=1.5)


def test_localize_validates_its_inputs(core):
    cloud = _cloud("bowl", 1022)
    with pytest.raises(InvalidArgument, match="rows for"):
        core.localize(LocalizeRequest("bowl", cloud, np.zeros((5, 3)), np.zeros((4, 640))))
    with pytest.raises(InvalidArgument, match="columns"):
        core.localize(LocalizeRequest("bowl", cloud, np.zeros((5, 3)), np.zeros((5, 7))))
    with pytest.raises(InvalidArgument, match="query_points"):
        core.localize(LocalizeRequest("bowl", cloud, np.zeros((0, 3)), np.zeros((0, 640)), reference=Pose.identity()))


def test_concurrent_requests_are_batched_and_answered_correctly(core):
    from concurrent.futures import ThreadPoolExecutor

    clouds = [_cloud(c, 1030 + i) for i, c in enumerate(["mug", "mug", "bowl", "mug", "rack", "mug", "bottle", "mug"])]
    cats = ["mug", "mug", "bowl", "mug", "rack", "mug", "bottle", "mug"]
    single = DescriptorCore(device="cpu")  # its own latent cache: the clouds are new to `core` below
    alone = [
        single.descriptors(DescriptorsRequest(c, p, p[: 5 + i])).descriptors for i, (c, p) in enumerate(zip(cats, clouds, strict=True))
    ]
    before, wait = core.batcher.batches_run, core.batcher.max_wait_s
    # each caller prepares its cloud (farthest-point sampling) before it joins the queue: a wait
    # longer than their spread, so that sharing does not hang on this machine's speed
    core.batcher.max_wait_s = 0.5
    try:
        with ThreadPoolExecutor(8) as pool:
            together = list(
                pool.map(lambda i: core.descriptors(DescriptorsRequest(cats[i], clouds[i], clouds[i][: 5 + i])).descriptors, range(8))
            )
    finally:
        core.batcher.max_wait_s = wait
    for a, b in zip(alone, together, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-5)
    assert core.batcher.batches_run - before < 8, "concurrent requests must share forward passes"
    assert core.batcher.largest_batch > 1


def test_a_cloud_seen_again_is_not_encoded_again(monkeypatch):
    core = DescriptorCore(device="cpu")
    model, _ = core.model("mug")
    encodes = []
    real = model.encode
    monkeypatch.setattr(model, "encode", lambda pts: encodes.append(1) or real(pts))
    cloud = _cloud("mug", 1022)
    first = core.descriptors(DescriptorsRequest("mug", cloud, cloud[:7])).descriptors
    again = core.descriptors(DescriptorsRequest("mug", cloud.copy(), cloud[:7])).descriptors
    np.testing.assert_allclose(again, first, rtol=1e-6, atol=1e-6)
    assert len(encodes) == 1, "the same points (another array) reuse the latent"
    core.descriptors(DescriptorsRequest("mug", cloud + 0.001, cloud[:7]))
    assert len(encodes) == 2, "moved points are a new cloud"


def test_worker_processes_answer_as_the_request_thread_does_and_survive_a_killed_worker(core):
    """Searches and refinement parts in worker processes: the same poses as in-thread, the
    searched latent kept for the refinement, bad input refused before it is sent, and a killed
    worker a typed error after which the pool works again."""
    import os
    import signal

    from rndf_protocol import Unavailable
    from rndf_protocol.messages import EnergyTerm, RefineRequest

    cloud = _cloud("mug", 1040)
    query = make_object("mug", 1040).keypoints["handle_centre"] + np.random.default_rng(6).normal(0, 0.015, (64, 3))
    target = core.descriptors(DescriptorsRequest("mug", cloud, query)).descriptors
    moved = Rotation.from_euler("xyz", [0.4, 0.2, -1.3]).apply(cloud) + [0.1, 0.0, 0.05]
    search = LocalizeRequest("mug", moved, query, target, seed=2)
    rim = _cloud("bowl", 1041)
    candidates = np.tile(np.eye(4), (3, 1, 1))
    candidates[:, :3, 3] = np.random.default_rng(7).normal(0, 0.01, (3, 3))
    refine = RefineRequest("bowl", rim, candidates, [EnergyTerm("mug", moved)], collision_weight=1.0)
    in_thread = core.localize(search), core.refine(refine)

    workers = DescriptorCore(device="cpu", processes=2)
    try:
        workers.wait_ready()
        found = workers.localize(search)
        np.testing.assert_array_equal(found.poses, in_thread[0].poses)
        np.testing.assert_array_equal(found.losses, in_thread[0].losses)
        assert len(workers._held) == 1, "the searched latent is kept for the refinement"
        refined = workers.refine(refine)
        np.testing.assert_array_equal(refined.poses, in_thread[1].poses)
        np.testing.assert_array_equal(refined.order, in_thread[1].order)
        with pytest.raises(InvalidArgument, match="NaN"):
            workers.localize(LocalizeRequest("mug", np.full((100, 3), np.nan), query, target))
        for pid in workers._workers.pids():
            os.kill(pid, signal.SIGKILL)
        with pytest.raises(Unavailable, match="worker process died"):
            workers.localize(search)
        np.testing.assert_array_equal(workers.localize(search).poses, in_thread[0].poses)
    finally:
        workers.close()


def test_the_report_transfers_to_each_real_mug_from_every_procedural_source():
    from pathlib import Path

    from rndf_descriptor.weights import load_weights
    from rndf_harness.ndf_report import _real_figures

    model, _ = load_weights(WEIGHTS_DIR / "ndf_mug.safetensors")
    real = _real_figures(model, "mug", Path(__file__).resolve().parents[3] / "assets" / "real-meshes", sources=2)
    assert real["objects"] == ["blue_cup", "mug"] and real["sources"] == 2
    assert real["sdf_l1"] < 5.0  # the shipped mug completes both scans to within a few mm near their surface
    assert 0.0 <= real["keypoint_within_20mm"] <= 1.0 and real["keypoint_transfer_mm"] < 100.0

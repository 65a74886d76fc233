"""`rndf report ndf`: the shipped weights' quality figures, recomputed in a few minutes.

Per category, on test instances (never trained on):
  sdf_l1 (mm, queries within 5 mm of the surface), sdf_l1_keypoints (the same within 3 cm of a
  labelled keypoint: thin parts such as pegs and handles) and iou (occupancy of the box queries);
  equivariance_rel_err: |f(R X + t | R P + t) - f(X | P)| / |f(X | P)| for random (R, t);
  keypoint_transfer_mm: a semantic point's descriptor on one instance, searched by nearest
  descriptor over points around another instance in another pose; median error to its truth.
And on the real scanned meshes beside the checkout: near-surface SDF error of clouds rendered
the same way, and transfer of a point from procedural instances to them.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from rndf_descriptor.density import normalize_density
from rndf_descriptor.model import NDF
from rndf_descriptor.training import CloudSet, evaluate_sdf
from rndf_descriptor.weights import WEIGHTS_DIR, load_category_models

# which stored keypoint each category transfers; pegs are interchangeable, so the nearest peg
# tip of the target counts (a rack with three pegs has three right answers)
TRANSFER_KEYPOINT = {
    "mug": "handle_centre",
    "bowl": "cavity_bottom",
    "bottle": "cap_centre",
    "rack": "peg0_tip",
    "container": "floor_centre",
}
# the procedural point transferred to real meshes, whose truth there is their `top_centre` (the
# centre of the topmost ring of vertices: a mug's or bowl's rim, a bottle's cap, a box's rim)
REAL_KEYPOINT = {"mug": "rim_centre", "bowl": "rim_centre", "bottle": "cap_centre", "container": "rim_centre"}


def _models(weights: str) -> dict[str, tuple[NDF, str]]:
    out = load_category_models(weights)
    if not out:
        raise FileNotFoundError(f"no NDF weights in {WEIGHTS_DIR}: train them with `rndf train ndf`")
    return out


@torch.no_grad()
def equivariance_error(model: NDF, points: np.ndarray, seed: int = 0, trials: int = 8) -> float:
    rng = np.random.default_rng(seed)
    P = torch.from_numpy(points[None].astype(np.float32))
    X = P[:, rng.choice(P.shape[1], 128)] + torch.from_numpy(rng.normal(0, 0.01, (1, 128, 3)).astype(np.float32))
    base = model.descriptors(model.encode(P), X)
    errs = []
    for _ in range(trials):
        R = torch.from_numpy(Rotation.random(random_state=rng).as_matrix().astype(np.float32))
        t = torch.from_numpy(rng.uniform(-0.5, 0.5, 3).astype(np.float32))
        moved = model.descriptors(model.encode(P @ R.T + t), X @ R.T + t)
        errs.append(float((moved - base).norm() / base.norm()))
    return float(np.mean(errs))


def _descriptor_at(model: NDF, cloud: np.ndarray, point: np.ndarray) -> torch.Tensor:
    """The descriptor (D,) of `point` on `cloud`."""
    latent = model.encode(torch.from_numpy(cloud[None].astype(np.float32)))
    return model.descriptors(latent, torch.from_numpy(point[None, None].astype(np.float32)))[0, 0]


def _nearest_by_descriptor(model: NDF, targets: torch.Tensor, dst_cloud: np.ndarray, candidates: int = 4000, seed: int = 0) -> np.ndarray:
    """For each target descriptor (S, D), the point (S, 3) around dst_cloud nearest to it (L1);
    dst_cloud's candidates are described once for all targets."""
    rng = np.random.default_rng(seed)
    lo, hi = dst_cloud.min(0) - 0.04, dst_cloud.max(0) + 0.04
    cand = rng.uniform(lo, hi, (candidates, 3)).astype(np.float32)
    dst = model.encode(torch.from_numpy(dst_cloud[None].astype(np.float32)))
    desc = torch.cat([model.descriptors(dst, c[None])[0] for c in torch.from_numpy(cand).split(1000)])
    return np.stack([cand[int((desc - target).abs().sum(-1).argmin())] for target in targets])


@torch.no_grad()
def transfer_point(
    model: NDF, src_cloud: np.ndarray, src_point: np.ndarray, dst_cloud: np.ndarray, candidates: int = 4000, seed: int = 0
) -> np.ndarray:
    """The point around dst_cloud whose descriptor is nearest (L1) to src_point's on src_cloud."""
    return _nearest_by_descriptor(model, _descriptor_at(model, src_cloud, src_point)[None], dst_cloud, candidates, seed)[0]


def _keypoint_errors(model: NDF, data_dir: Path, category: str, pairs: int) -> list[float]:
    shards = sorted((data_dir / "test" / category).glob("shard_*.npz"))
    with np.load(shards[0]) as d:
        names = list(d["keypoint_names"])
        keypoints, raw = d["keypoints"], d["points"]
        instances = d["instances"]
    clouds = [normalize_density(c, model.input_points, seed=i) for i, c in enumerate(raw[: 2 * pairs + 8])]
    kp = TRANSFER_KEYPOINT[category]
    truth_cols = [i for i, n in enumerate(names) if (n.endswith("_tip") if category == "rack" else n == kp)]
    src_col = names.index(kp)
    errors = []
    rng = np.random.default_rng(0)
    for _ in range(pairs):
        a, b = rng.choice(len(clouds), 2, replace=False)
        if instances[a] == instances[b] or np.isnan(keypoints[a, src_col]).any():
            continue
        found = transfer_point(model, clouds[a], keypoints[a, src_col], clouds[b], seed=int(a))
        truths = keypoints[b, truth_cols]
        truths = truths[~np.isnan(truths).any(1)]
        errors.append(float(np.linalg.norm(truths - found, axis=1).min() * 1000))
    return errors


@torch.no_grad()
def _real_figures(model: NDF, category: str, real_dir: Path, sources: int = 8, views: int = 4, seed: int = 0) -> dict:
    """Clouds of the real meshes rendered as training clouds are, `views` renders of each; SDF
    error, and transfer of the point from `sources` procedural test instances to each render.
    Both counts matter: over one render of each real object the bottle's median transfer moved
    from 19 to 28 mm between two draws, so such a figure is mostly the render's luck."""
    from rndf_harness.dataset import make_sample
    from rndf_sim.objects import SPLITS, load_mesh_directory, make_object

    rng = np.random.default_rng(seed)
    objs = load_mesh_directory(real_dir / category, category)
    kp = REAL_KEYPOINT[category]
    targets = []  # the point's descriptor on each procedural source, computed once for every render
    for instance in SPLITS["test"][:sources]:
        src = make_sample(make_object(category, instance), rng)
        targets.append(_descriptor_at(model, normalize_density(src["points"], model.input_points), src["keypoints"][kp]))
    sdf_errs, transfer = [], []
    for obj in objs:
        for _ in range(views):
            sample = make_sample(obj, rng)
            cloud = normalize_density(sample["points"], model.input_points)
            q = torch.from_numpy(sample["queries"][None])
            pred = model(torch.from_numpy(cloud[None]), q)[0].numpy()
            near = np.abs(sample["sdf"]) < 0.005
            sdf_errs.append(float(np.abs(pred - sample["sdf"])[near].mean() * 1000))
            truth = sample["keypoints"]["top_centre"]
            found = _nearest_by_descriptor(model, torch.stack(targets), cloud)
            transfer += (np.linalg.norm(found - truth, axis=1) * 1000).tolist()
    return {
        "objects": [o.name for o in objs],
        "sdf_l1": float(np.mean(sdf_errs)),
        "keypoint_transfer_mm": round(float(np.median(transfer)), 2),
        "keypoint": kp,
        "keypoint_within_20mm": round(float(np.mean(np.array(transfer) < 20)), 3),
        "sources": sources,
        "views": views,
    }


def report(data_dir: Path, real_dir: Path | None = None, samples: int = 64, weights: str = "") -> dict:
    """weights: as `load_category_models` takes them (files or folders joined by ':'); empty: the shipped ones."""
    out: dict[str, dict] = {}
    for category, (model, version) in sorted(_models(weights).items()):
        test = CloudSet(data_dir, "test", (category,), model.input_points)
        sdf = evaluate_sdf(model, test, samples=samples)
        errors = _keypoint_errors(model, data_dir, category, pairs=max(8, samples // 4))
        entry = {
            "model": version,
            "sdf_l1": round(sdf["sdf_l1_mm"], 3),
            "sdf_l1_keypoints": round(sdf["sdf_l1_keypoints_mm"], 3) if "sdf_l1_keypoints_mm" in sdf else None,
            "iou": round(sdf["iou"], 4),
            "equivariance_rel_err": equivariance_error(model, test.points[0]),
            "keypoint_transfer_mm": round(float(np.median(errors)), 2),
            "keypoint": TRANSFER_KEYPOINT[category],
            "keypoint_within_20mm": round(float(np.mean(np.array(errors) < 20)), 3),
        }
        if real_dir is not None and category in REAL_KEYPOINT and (real_dir / category).is_dir():
            entry["real"] = _real_figures(model, category, real_dir)
        out[category] = entry
    return out


def localize_benchmark(category: str = "mug", problems: int = 6, seed: int = 0, configs: dict | None = None) -> dict:
    """Time and success of pose localisation, default search vs the reference settings, on the
    same problems: query points around a semantic point of one test instance (upright), the
    other instance in a uniformly random pose; success when the found pose carries that point
    within 20 mm of its truth on the other instance."""
    from rndf_descriptor.core import DescriptorCore
    from rndf_descriptor.localize import LocalizeConfig, localize
    from rndf_harness.dataset import render_cloud
    from rndf_sim.objects import SPLITS, make_object

    configs = configs or {"default": LocalizeConfig(), "reference": LocalizeConfig.reference()}
    core = DescriptorCore(device="cpu")
    kp = TRANSFER_KEYPOINT[category]
    rng = np.random.default_rng(seed)
    ids = rng.choice(SPLITS["test"], 2 * problems, replace=False)
    out: dict[str, dict] = {name: {"seconds": [], "errors_mm": []} for name in configs}
    for k in range(problems):
        src, dst = make_object(category, int(ids[2 * k])), make_object(category, int(ids[2 * k + 1]))
        src_mesh = src.mesh.copy()
        src_centre = src_mesh.bounds.mean(0)
        src_mesh.apply_translation(-src_centre)
        src_cloud = render_cloud(src_mesh, rng, 4, False) + src_centre
        query = src.keypoints[kp] + rng.normal(0, 0.015, (500, 3))
        model, _, desc, _ = core.latent(category, src_cloud, query)
        T = np.eye(4)
        T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
        T[:3, 3] = rng.uniform(-0.3, 0.3, 3)
        mesh = dst.mesh.copy()
        mesh.apply_transform(T)
        centre = mesh.bounds.mean(0)  # the raycaster's cameras look at the origin
        mesh.apply_translation(-centre)
        dst_cloud = render_cloud(mesh, rng, 4, False) + centre
        _, dst_latent, _, _ = core.latent(category, dst_cloud)
        truth = T[:3, :3] @ dst.keypoints[kp] + T[:3, 3]
        for name, cfg in configs.items():
            start = time.perf_counter()
            res = localize(model, dst_latent, dst_cloud, query, desc[0].numpy(), cfg)
            out[name]["seconds"].append(time.perf_counter() - start)
            best = res.poses[0]
            out[name]["errors_mm"].append(float(np.linalg.norm(best[:3, :3] @ src.keypoints[kp] + best[:3, 3] - truth) * 1000))
    summary = {}
    for name, r in out.items():
        errs = np.array(r["errors_mm"])
        summary[name] = {
            "median_s": float(np.median(r["seconds"])),
            "success": f"{int((errs < 20).sum())}/{len(errs)}",
            "median_error_mm": float(np.median(errs)),
        }
    summary["speedup"] = summary["reference"]["median_s"] / summary["default"]["median_s"] if "reference" in summary else None
    return {"category": category, "keypoint": kp, "problems": problems, **summary}

"""Train the NDF on the shards `rndf dataset` writes (CPU-sized; resumable; plots its curves).

    rndf train ndf --categories mug bowl bottle rack container --minutes 120

Checkpoints (model, optimiser, step, history) go to `runs/ndf/<name>/checkpoint.pt` every few
hundred steps, written to a temporary file and renamed, so a killed run resumes where it was.
At the end the weights are exported to safetensors with their config and figures as metadata.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from rndf_descriptor.density import DEFAULT_POINTS, normalize_density
from rndf_descriptor.model import NDF, NDFConfig
from rndf_descriptor.weights import save_weights

SDF_CLAMP_M = 0.05
# near-surface queries this close to one of the instance's labelled keypoints count as "at a
# keypoint" for `TrainConfig.keypoint_queries` (a rack's peg mid and tip cover most of the peg)
KEYPOINT_RADIUS_M = 0.03
SCHEDULES = ("steps", "minutes")


@dataclass(frozen=True)
class TrainConfig:
    categories: tuple[str, ...]
    data_dir: Path = Path("data/ndf")
    run_dir: Path = Path("runs/ndf/shared")
    out: Path | None = None
    init: Path | None = None  # weights to start from when there is no checkpoint (fine-tuning)
    batch: int = 16
    queries: int = 512
    points: int = DEFAULT_POINTS  # cloud size after density normalisation; shipped with the weights
    lr: float = 5e-4
    # fraction of the near-surface queries drawn from those at a labelled keypoint: thin parts
    # (a rack's pegs, ~5 % of its area) get few uniform-by-area samples and were not learnt at all
    keypoint_queries: float = 0.0
    max_steps: int = 20000
    max_minutes: float = 120.0
    # what the cosine decay runs over: "steps" (repeatable to the bit) or "minutes" (the decay
    # ends when the time budget does, whatever this machine's pace; `max_steps` is then a cap)
    schedule: str = "steps"
    checkpoint_every: int = 200
    eval_every: int = 500
    log_every: int = 50
    seed: int = 0
    threads: int = 2
    model: NDFConfig = field(default_factory=NDFConfig)

    def __post_init__(self) -> None:
        if not self.categories:
            raise ValueError("categories: at least one is needed")
        for name in ("batch", "queries", "points", "max_steps", "checkpoint_every", "eval_every", "log_every", "threads"):
            if getattr(self, name) <= 0:
                raise ValueError(f"TrainConfig.{name}: must be positive, got {getattr(self, name)}")
        if self.schedule not in SCHEDULES:
            raise ValueError(f"TrainConfig.schedule: one of {SCHEDULES}, got {self.schedule!r}")
        if not 0.0 <= self.keypoint_queries <= 1.0:
            raise ValueError(f"TrainConfig.keypoint_queries: a fraction in [0, 1], got {self.keypoint_queries}")


class CloudSet:
    """All shards of some categories in memory, clouds density-normalised once (cached on disk)."""

    def __init__(self, data_dir: Path, split: str, categories: tuple[str, ...], n_points: int = DEFAULT_POINTS) -> None:
        parts: dict[str, list[np.ndarray]] = {"points": [], "queries": [], "sdf": [], "category": [], "at_keypoint": []}
        for ci, category in enumerate(categories):
            folder = data_dir / split / category
            shards = sorted(folder.glob("shard_*.npz"))
            if not shards:
                raise FileNotFoundError(f"no shards in {folder}: run `rndf dataset --category {category} --split {split}` first")
            cache = folder / f"normalized_fps{n_points}_{len(shards)}.npy"  # named by method: a change recomputes it
            clouds = np.load(cache) if cache.exists() else None
            raw_clouds = []
            for shard in shards:
                with np.load(shard) as d:
                    parts["queries"].append(d["queries"])
                    parts["sdf"].append(d["sdf"])
                    parts["category"].append(np.full(len(d["sdf"]), ci))
                    parts["at_keypoint"].append(_at_keypoint(d["queries"], d["keypoints"]))
                    if clouds is None:
                        raw_clouds.append(d["points"])
            if clouds is None:
                raw = np.concatenate(raw_clouds)
                clouds = np.stack(
                    [normalize_density(c, n_points, seed=i) for i, c in enumerate(tqdm(raw, desc=f"normalise {category}", mininterval=10))]
                )
                tmp = cache.with_name(cache.name + f".tmp{os.getpid()}.npy")
                np.save(tmp, clouds)
                os.replace(tmp, cache)
            parts["points"].append(clouds)
        self.points = np.concatenate(parts["points"])
        self.queries = np.concatenate(parts["queries"])
        self.sdf = np.concatenate(parts["sdf"])
        self.category = np.concatenate(parts["category"])
        self.at_keypoint = np.concatenate(parts["at_keypoint"])  # (n, queries) bool
        self.categories = categories

    def __len__(self) -> int:
        return len(self.sdf)

    def batch(self, rng: np.random.Generator, size: int, n_queries: int, jitter: float = 0.0005, keypoint_queries: float = 0.0):
        idx = rng.integers(len(self), size=size)
        half = self.queries.shape[1] // 2
        near = rng.integers(0, half, (size, n_queries // 2))
        at_keypoint = round(keypoint_queries * near.shape[1])
        if at_keypoint:
            # random order with the keypoint queries first (an instance with too few fills up with others)
            order = np.argsort(rng.random((size, half)) - self.at_keypoint[idx, :half], axis=1)
            near[:, :at_keypoint] = order[:, :at_keypoint]
        far = rng.integers(half, self.queries.shape[1], (size, n_queries - n_queries // 2))
        q_idx = np.concatenate([near, far], 1)
        rows = idx[:, None]
        points = self.points[idx] + rng.normal(0, jitter, self.points[idx].shape).astype(np.float32)
        return (
            torch.from_numpy(points),
            torch.from_numpy(self.queries[rows, q_idx]),
            torch.from_numpy(self.sdf[rows, q_idx]),
        )


def _at_keypoint(queries: np.ndarray, keypoints: np.ndarray) -> np.ndarray:
    """(n, Q, 3) queries, (n, K, 3) keypoints (NaN where an instance lacks one) -> (n, Q) bool."""
    if keypoints.shape[1] == 0:  # a user's meshes may have none
        return np.zeros(queries.shape[:2], bool)
    dist = np.linalg.norm(queries[:, :, None] - keypoints[:, None], axis=-1)
    return np.nan_to_num(dist, nan=np.inf).min(-1) < KEYPOINT_RADIUS_M


def sdf_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """L1 on the clamped SDF, in millimetres-scale units so the numbers read easily."""
    return (pred.clamp(-SDF_CLAMP_M, SDF_CLAMP_M) - target.clamp(-SDF_CLAMP_M, SDF_CLAMP_M)).abs().mean() * 1000


@torch.no_grad()
def evaluate_sdf(model: NDF, data: CloudSet, samples: int = 128, near_m: float = 0.005, seed: int = 1) -> dict[str, float]:
    """Near-surface SDF L1 (mm), the same at labelled keypoints (thin parts show there), and
    occupancy IoU on the uniform queries, over `samples` clouds."""
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(data), min(samples, len(data)), replace=False)
    errs, at_keypoints, inter, union = [], [], 0, 0
    half = data.queries.shape[1] // 2
    for chunk in np.array_split(idx, max(1, len(idx) // 16)):
        pts = torch.from_numpy(data.points[chunk])
        q = torch.from_numpy(data.queries[chunk])
        gt = data.sdf[chunk]
        pred = model(pts, q).numpy()
        near = np.abs(gt) < near_m
        errs.append(np.abs(pred - gt)[near])
        at_keypoints.append(np.abs(pred - gt)[near & data.at_keypoint[chunk]])
        occ_gt, occ_pred = gt[:, half:] < 0, pred[:, half:] < 0
        inter += int((occ_gt & occ_pred).sum())
        union += int((occ_gt | occ_pred).sum())
    figures = {"sdf_l1_mm": float(np.concatenate(errs).mean() * 1000), "iou": inter / max(union, 1)}
    at_keypoints = np.concatenate(at_keypoints)
    if len(at_keypoints):  # instances without keypoints have no such figure
        figures["sdf_l1_keypoints_mm"] = float(at_keypoints.mean() * 1000)
    return figures


def _plot(history: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [h["step"] for h in history if "loss" in h]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.5))
    axes[0].plot(steps, [h["loss"] for h in history if "loss" in h])
    axes[0].set(xlabel="step", ylabel="train clamped SDF L1 (mm)", yscale="log", title="training loss")
    evals = [h for h in history if "sdf_l1_mm" in h]
    if evals:
        axes[1].plot([h["step"] for h in evals], [h["sdf_l1_mm"] for h in evals], "o-", label="near-surface SDF L1 (mm)")
        ax2 = axes[1].twinx()
        ax2.plot([h["step"] for h in evals], [h["iou"] for h in evals], "s--", color="C1", label="IoU")
        ax2.set_ylabel("IoU")
        axes[1].set(xlabel="step", ylabel="mm", title="test instances")
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=100)
    os.replace(tmp, path)
    plt.close(fig)


def lr_factor(cfg: TrainConfig, step: int, minutes: float) -> float:
    """Cosine decay from 1 to 0.1 over the planned steps or minutes: late steps at a small rate
    keep from undoing early progress."""
    progress = step / cfg.max_steps if cfg.schedule == "steps" else minutes / cfg.max_minutes
    return 0.1 + 0.9 * 0.5 * (1 + np.cos(np.pi * min(1.0, progress)))


def _save_checkpoint(path: Path, state: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)


def train(cfg: TrainConfig) -> dict:
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    cfg.run_dir.mkdir(parents=True, exist_ok=True)
    train_set = CloudSet(cfg.data_dir, "train", cfg.categories, cfg.points)
    test_set = CloudSet(cfg.data_dir, "test", cfg.categories, cfg.points)
    model = NDF(cfg.model, cfg.points)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    ckpt_path = cfg.run_dir / "checkpoint.pt"
    step, history, elapsed = 0, [], 0.0
    if ckpt_path.exists():
        state = torch.load(ckpt_path, weights_only=False)
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optim"])
        step, history, elapsed = state["step"], state["history"], state["elapsed_s"]
        print(f"resumed from step {step} ({elapsed / 60:.1f} min trained)", flush=True)
    elif cfg.init is not None:
        from rndf_descriptor.weights import load_weights

        start_model, meta = load_weights(cfg.init)
        if start_model.cfg != cfg.model:
            raise ValueError(f"init: {cfg.init} has model config {start_model.cfg}, this run needs {cfg.model}")
        model.load_state_dict(start_model.state_dict())
        print(f"fine-tuning from {meta['version']}", flush=True)
    rng = np.random.default_rng([cfg.seed, step])
    start = time.time() - elapsed
    bar = tqdm(total=cfg.max_steps, initial=step, desc="train ndf", mininterval=20)
    running = []
    while step < cfg.max_steps and (time.time() - start) / 60 < cfg.max_minutes:
        points, queries, target = train_set.batch(rng, cfg.batch, cfg.queries, keypoint_queries=cfg.keypoint_queries)
        loss = sdf_loss(model(points, queries), target)
        opt.zero_grad()
        loss.backward()
        lr = cfg.lr * lr_factor(cfg, step, (time.time() - start) / 60)
        for group in opt.param_groups:
            group["lr"] = lr
        opt.step()
        step += 1
        running.append(loss.item())
        bar.update(1)
        if step % cfg.log_every == 0:
            history.append({"step": step, "loss": float(np.mean(running)), "minutes": (time.time() - start) / 60})
            bar.set_postfix(loss=f"{np.mean(running):.2f}")
            running = []
        if step % cfg.eval_every == 0:
            figures = evaluate_sdf(model, test_set)
            history.append({"step": step, **figures})
            print(f"step {step}: {json.dumps(figures)}", flush=True)
        if step % cfg.checkpoint_every == 0:
            _save_checkpoint(
                ckpt_path,
                {
                    "model": model.state_dict(),
                    "optim": opt.state_dict(),
                    "step": step,
                    "history": history,
                    "elapsed_s": time.time() - start,
                },
            )
            _plot(history, cfg.run_dir / "loss.png")
    bar.close()
    _save_checkpoint(
        ckpt_path,
        {"model": model.state_dict(), "optim": opt.state_dict(), "step": step, "history": history, "elapsed_s": time.time() - start},
    )
    return export(cfg, model, test_set)


def export(cfg: TrainConfig, model: NDF | None = None, test_set: CloudSet | None = None) -> dict:
    """Final figures on 512 test clouds, the loss plot, and the safetensors weights, from the
    run's last checkpoint (`rndf train ndf --export-only` does just this)."""
    state = torch.load(cfg.run_dir / "checkpoint.pt", weights_only=False)
    if model is None:
        model = NDF(cfg.model, cfg.points)
        model.load_state_dict(state["model"])
    model.eval()
    test_set = test_set or CloudSet(cfg.data_dir, "test", cfg.categories, cfg.points)
    figures = evaluate_sdf(model, test_set, samples=512)
    history = [h for h in state["history"] if h["step"] < state["step"] or "loss" in h] + [{"step": state["step"], **figures}]
    _plot(history, cfg.run_dir / "loss.png")
    summary = {
        "step": state["step"],
        "minutes": round(state["elapsed_s"] / 60, 1),
        "categories": list(cfg.categories),
        "points": cfg.points,
        **figures,
    }
    if cfg.out is not None:
        save_weights(model, cfg.out, {"training": summary, "train_config": {k: str(v) for k, v in asdict(cfg).items() if k != "model"}})
    print(json.dumps(summary), flush=True)
    return summary

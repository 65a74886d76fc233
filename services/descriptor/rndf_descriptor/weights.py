"""Shipped NDF weights: safetensors with the model config and training figures as metadata."""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

from rndf_descriptor.model import NDF, NDFConfig

WEIGHTS_DIR = Path(__file__).parent / "weights"


def save_weights(model: NDF, path: Path, info: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().contiguous() for k, v in model.state_dict().items()}
    meta = {"config": json.dumps(asdict(model.cfg)), "info": json.dumps(info)}
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    save_file(tensors, str(tmp), metadata=meta)
    os.replace(tmp, path)


def load_weights(path: Path, device: str | torch.device = "cpu") -> tuple[NDF, dict]:
    """-> (model in eval mode, its parameters frozen, metadata incl. `version` = name + content
    hash). Frozen: a search's and a refinement's backward passes then skip the weights' gradients."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"NDF weights not found: {path}")
    from safetensors import safe_open

    with safe_open(str(path), framework="pt") as f:
        meta = f.metadata() or {}
    if "config" not in meta:
        raise ValueError(f"{path}: not an rndf NDF weights file (no config metadata)")
    info = json.loads(meta.get("info", "{}"))
    # weights from before the point count was recorded were all trained on 256 points
    model = NDF(NDFConfig(**json.loads(meta["config"])), info.get("training", {}).get("points", 256))
    model.load_state_dict(load_file(str(path)))
    model.to(device).eval().requires_grad_(False)
    digest = hashlib.sha256(path.read_bytes()).hexdigest()[:12]
    return model, {"version": f"{path.stem}@{digest}", "info": info}


def load_category_models(weights: str | Path = "", device: str | torch.device = "cpu") -> dict[str, tuple[NDF, str]]:
    """category -> (model, version) from weights files, folders of them, or several of either
    joined by `os.pathsep` (a candidate before the shipped folder), else every shipped file. A
    shared model lists several categories in its metadata; the first file, in the order given
    and by name within a folder, that names a category wins."""
    sources = [Path(part) for part in str(weights).split(os.pathsep)] if weights else [WEIGHTS_DIR]
    files: list[Path] = []
    for source in sources:
        found = sorted(source.glob("*.safetensors")) if source.is_dir() else [source]
        if weights and not found:
            raise FileNotFoundError(f"no NDF weights (*.safetensors) in {source}")
        files += found
    models: dict[str, tuple[NDF, str]] = {}
    for f in files:
        model, meta = load_weights(f, device)
        for category in meta["info"].get("training", {}).get("categories", []):
            models.setdefault(category, (model, meta["version"]))
    return models

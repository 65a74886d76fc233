"""The descriptor service's compute: protocol messages in, protocol messages out, no Zenoh.

One NDF per category (or one shared model that lists several categories in its metadata).
Every cloud is density-normalised exactly as in training before it is encoded.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from rndf_descriptor.batching import Batcher
from rndf_descriptor.density import normalize_density
from rndf_descriptor.localize import LocalizeConfig, localize
from rndf_descriptor.model import NDF, Latent
from rndf_descriptor.weights import load_category_models
from rndf_protocol.errors import InvalidArgument, Unavailable
from rndf_protocol.messages import DescriptorsReply, DescriptorsRequest, EncodeReply, EncodeRequest, LocalizeReply, LocalizeRequest


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise Unavailable("device 'cuda' requested but no CUDA device is visible")
    return torch.device(name)


class DescriptorCore:
    def __init__(
        self,
        weights: str | Path = "",
        device: str = "auto",
        points: int = 256,
        min_points: int = 32,
        search: LocalizeConfig = LocalizeConfig(),
    ) -> None:
        self.device = resolve_device(device)
        self.search = search
        self.batcher = Batcher()
        self.points = points
        self.min_points = min_points
        self.models: dict[str, tuple[NDF, str]] = load_category_models(weights, self.device)

    @property
    def categories(self) -> list[str]:
        return sorted(self.models)

    def model(self, category: str) -> tuple[NDF, str]:
        if category not in self.models:
            if not self.models:
                raise Unavailable("no NDF weights are installed: train them with `rndf train ndf`")
            raise InvalidArgument(f"category: unknown {category!r}; this service knows {', '.join(self.categories)}")
        return self.models[category]

    def prepare(self, points: np.ndarray) -> torch.Tensor:
        """Validate and density-normalise one cloud -> (1, P, 3) tensor on the device."""
        points = np.asarray(points)
        if points.ndim != 2 or points.shape[1] != 3:
            raise InvalidArgument(f"points: expected shape (N, 3), got {points.shape}")
        if len(points) < self.min_points:
            raise InvalidArgument(f"points: {len(points)} points, at least {self.min_points} are needed")
        if not np.isfinite(points).all():
            raise InvalidArgument("points: contains NaN or infinite values")
        extent = float(np.ptp(points, axis=0).max())
        if extent < 1e-3 or extent > 2.0:
            raise InvalidArgument(f"points: the cloud spans {extent:.4f} m; expected one object in metres (1 mm - 2 m)")
        return torch.from_numpy(normalize_density(points, self.points))[None].to(self.device)

    def latent(self, category: str, points: np.ndarray, queries: np.ndarray | None = None) -> tuple[NDF, Latent, torch.Tensor | None, str]:
        """Encode (and describe `queries`), batched with concurrent callers."""
        cloud = self.prepare(points)
        model, version = self.model(category)
        q = None if queries is None else torch.as_tensor(np.asarray(queries, np.float32), device=self.device)[None]
        latent, desc = self.batcher.submit(model, cloud, q)
        return model, latent, desc, version

    def encode(self, req: EncodeRequest) -> EncodeReply:
        _, latent, _, version = self.latent(req.category, req.points)
        return EncodeReply(latent.z[0].cpu().numpy().astype(np.float32), latent.centre[0].cpu().numpy().astype(np.float64), version)

    def descriptors(self, req: DescriptorsRequest) -> DescriptorsReply:
        if len(req.queries) == 0:
            raise InvalidArgument("queries: at least one query point is needed")
        _, _, desc, version = self.latent(req.category, req.points, req.queries)
        return DescriptorsReply(desc[0].cpu().numpy(), version)

    def localize(self, req: LocalizeRequest) -> LocalizeReply:
        if len(req.query_points) == 0:
            raise InvalidArgument("query_points: at least one query point is needed")
        if len(req.query_points) != len(req.target_descriptors):
            raise InvalidArgument(f"target_descriptors: {len(req.target_descriptors)} rows for {len(req.query_points)} query points")
        if req.starts < 0:
            raise InvalidArgument(f"starts: must be >= 0, got {req.starts}")
        model, latent, _, version = self.latent(req.category, req.points)
        if req.target_descriptors.shape[1] != model.cfg.descriptor_dim:
            raise InvalidArgument(
                f"target_descriptors: {req.target_descriptors.shape[1]} columns, this model's descriptors have {model.cfg.descriptor_dim}"
            )
        cfg = replace(self.search, seed=req.seed, **({"screen_starts": req.starts} if req.starts else {}))
        result = localize(
            model,
            latent,
            np.asarray(req.points),
            np.asarray(req.query_points, np.float64),
            np.asarray(req.target_descriptors),
            cfg,
            req.reference.matrix if req.reference else None,
        )
        return LocalizeReply(result.poses, result.losses, version, {**result.timings, "steps": float(result.steps_run)})

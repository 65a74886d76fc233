"""The descriptor service's compute: protocol messages in, protocol messages out, no Zenoh.

One NDF per category (or one shared model that lists several categories in its metadata).
Every cloud is density-normalised exactly as in training before it is encoded.
"""

from __future__ import annotations

import hashlib
import threading
import time
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from rndf_descriptor.batching import Batcher
from rndf_descriptor.config import DescriptorConfig
from rndf_descriptor.density import cloud_hypotheses
from rndf_descriptor.energy import EnergyConfig, PairEnergy, Term, refine, train_energy
from rndf_descriptor.localize import LocalizeConfig, localize
from rndf_descriptor.model import NDF, Latent
from rndf_descriptor.processes import WorkerPool
from rndf_descriptor.weights import load_category_models
from rndf_protocol.errors import InvalidArgument, NotFound, Unavailable
from rndf_protocol.messages import (
    DescriptorsReply,
    DescriptorsRequest,
    EncodeReply,
    EncodeRequest,
    EnergyTrainReply,
    EnergyTrainRequest,
    LocalizeReply,
    LocalizeRequest,
    RefineReply,
    RefineRequest,
    pair_version,
    transform_points,
)

# clouds held, validated and encoded, by content: a solve localises A and B and then refines
# on both, naming them by the `cloud_id` its localisations returned (each cloud crosses the wire
# once); preparing and encoding a cloud is about a fifth of a stage
HELD_CLOUDS = 16


@dataclass(frozen=True)
class _Held:
    """A cloud this process validated and encoded."""

    points: np.ndarray  # (N, 3), as received
    latent: Latent
    fit_points: torch.Tensor  # (M, 3): where its latent hypotheses were scored; empty with one


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise Unavailable("device 'cuda' requested but no CUDA device is visible")
    return torch.device(name)


@dataclass(frozen=True)
class RefinePart:
    """A share of a refinement's candidates with everything it needs as arrays, so that a
    worker process refines it as well as a thread does."""

    category_B: str
    latent_B: tuple[np.ndarray, np.ndarray]  # z (1, C, 3), centre (1, 3)
    points_B: np.ndarray  # (N, 3), B's start cloud
    fit_B: np.ndarray | None  # (M, 3): where penetration is measured (None: sampled from points_B)
    poses: np.ndarray  # (S, 4, 4)
    terms: list[tuple[str, tuple[np.ndarray, np.ndarray], np.ndarray | None, int, float]]  # category, latent, energy, hidden, weight
    collision_weight: float
    steps: int


def _arrays(latent: Latent) -> tuple[np.ndarray, np.ndarray]:
    return latent.z.cpu().numpy(), latent.centre.cpu().numpy()


class DescriptorCore:
    def __init__(
        self,
        weights: str | Path = "",
        device: str = DescriptorConfig.device,  # the service's defaults, for tools and tests built without a config
        min_points: int = DescriptorConfig.min_points,
        search: LocalizeConfig = LocalizeConfig(),
        energy: EnergyConfig = EnergyConfig(),
        latent_hypotheses: int = DescriptorConfig.latent_hypotheses,
        processes: int = 0,  # tools and tests compute in-thread; the service's config sets its workers
    ) -> None:
        if latent_hypotheses < 1:
            raise ValueError(f"latent_hypotheses: must be at least 1, got {latent_hypotheses}")
        if processes < 0:
            raise ValueError(f"processes: must be >= 0, got {processes}")
        self.device = resolve_device(device)
        # each cloud is encoded whole and from latent_hypotheses - 1 subsets (`NDF.encode_best`)
        self.latent_hypotheses = latent_hypotheses
        self.search_cfg = search
        self.energy = energy
        self.batcher = Batcher()
        # a refinement's candidates, in two halves at once: with torch on one thread per request
        # (the service's `threads`), that is the second core's share
        self._halves = ThreadPoolExecutor(2, thread_name_prefix="refine")
        self.min_points = min_points
        self._held: OrderedDict[tuple[str, str], _Held] = OrderedDict()  # by (model version, cloud_id)
        self._held_lock = threading.Lock()
        self.models: dict[str, tuple[NDF, str]] = load_category_models(weights, self.device)
        # searches and refinement parts in worker processes (`processes` module: the GIL), each
        # computing on as many torch threads as this process does
        settings = {
            "weights": str(weights),
            "device": self.device.type,
            "min_points": min_points,
            "search": search,
            "energy": energy,
            "latent_hypotheses": latent_hypotheses,
        }
        self._workers = WorkerPool(processes, settings, torch.get_num_threads()) if processes else None

    def wait_ready(self, timeout: float = 120.0) -> None:
        """Block until the worker processes (if any) have started (each warms up before its first task)."""
        if self._workers is not None:
            self._workers.wait_ready(timeout)

    def close(self) -> None:
        if self._workers is not None:
            self._workers.close()
        self._halves.shutdown(wait=False)

    def pinned(self) -> DescriptorCore:
        """In-process there is one descriptor: the solver's backend interface, satisfied."""
        return self

    @property
    def categories(self) -> list[str]:
        return sorted(self.models)

    def model(self, category: str) -> tuple[NDF, str]:
        if category not in self.models:
            if not self.models:
                raise Unavailable("no NDF weights are installed: train them with `rndf train ndf`")
            raise InvalidArgument(f"category: unknown {category!r}; this service knows {', '.join(self.categories)}")
        return self.models[category]

    def check(self, points: np.ndarray, name: str = "points") -> np.ndarray:
        """One object's cloud, validated: (N, 3), enough points, finite, metre-sized."""
        points = np.asarray(points)
        if points.ndim != 2 or points.shape[1] != 3:
            raise InvalidArgument(f"{name}: expected shape (N, 3), got {points.shape}")
        if len(points) < self.min_points:
            raise InvalidArgument(f"{name}: {len(points)} points, at least {self.min_points} are needed")
        if not np.isfinite(points).all():
            raise InvalidArgument(f"{name}: contains NaN or infinite values")
        extent = float(np.ptp(points, axis=0).max())
        if extent < 1e-3 or extent > 2.0:
            raise InvalidArgument(f"{name}: the cloud spans {extent:.4f} m; expected one object in metres (1 mm - 2 m)")
        return points

    def prepare(self, points: np.ndarray, model: NDF) -> tuple[torch.Tensor, torch.Tensor]:
        """A validated cloud density-normalised as `model` was trained -> its latent hypotheses
        (K, P, 3) and the points that score them (M, 3), on the device."""
        hypotheses, fit_points = cloud_hypotheses(points, model.input_points, self.latent_hypotheses)
        return torch.from_numpy(hypotheses).to(self.device), torch.from_numpy(fit_points).to(self.device)

    def _entry(self, category: str, points: np.ndarray, cloud_id: str = "", name: str = "points") -> tuple[np.ndarray, tuple[str, str]]:
        """A cloud as a request brings it -> the cloud, validated here once, and its key: sent as
        points, or named by the `cloud_id` a localisation on this replica returned."""
        _, version = self.model(category)
        if cloud_id and len(points) == 0:
            with self._held_lock:
                held = self._held.get((version, cloud_id))
            if held is None:
                raise NotFound(f"{name}: cloud {cloud_id} is not held by this descriptor (evicted, or another replica's): send its points")
            return held.points, (version, cloud_id)
        points = np.ascontiguousarray(self.check(points, name))
        digest = hashlib.blake2b(
            f"{points.dtype.str}{points.shape}".encode(), digest_size=16
        )  # the same bytes as another dtype are another cloud
        digest.update(points.tobytes())
        return points, (version, digest.hexdigest())

    def _encoded(
        self, category: str, points: np.ndarray, key: tuple[str, str], queries: np.ndarray | None
    ) -> tuple[NDF, Latent, torch.Tensor, torch.Tensor | None, str]:
        """A cloud through `_entry` -> model, latent, the cloud's density-normalised fit points
        (empty with one hypothesis), descriptors at `queries`, version; a held cloud is not encoded again."""
        model, version = self.model(category)
        q = None if queries is None else torch.as_tensor(np.asarray(queries, np.float32), device=self.device)[None]
        with self._held_lock:
            held = self._held.get(key)
            if held is not None:
                self._held.move_to_end(key)
        if held is None:
            hypotheses, fit_points = self.prepare(points, model)
            latent, desc = self.batcher.submit(model, hypotheses, fit_points, q)
            self._keep(key, _Held(points, latent, fit_points))
            return model, latent, fit_points, desc, version
        if q is None:
            return model, held.latent, held.fit_points, None, version
        with torch.no_grad():
            return model, held.latent, held.fit_points, model.descriptors(held.latent, q), version

    def _keep(self, key: tuple[str, str], held: _Held) -> None:
        with self._held_lock:
            self._held[key] = held
            while len(self._held) > HELD_CLOUDS:
                self._held.popitem(last=False)

    def latent(self, category: str, points: np.ndarray, queries: np.ndarray | None = None) -> tuple[NDF, Latent, torch.Tensor | None, str]:
        """Encode (and describe `queries`), batched with concurrent callers; a cloud encoded
        recently is not encoded again."""
        model, latent, _, desc, version = self._encoded(category, *self._entry(category, points), queries)
        return model, latent, desc, version

    def encode(self, req: EncodeRequest) -> EncodeReply:
        _, latent, _, version = self.latent(req.category, req.points)
        return EncodeReply(latent.z[0].cpu().numpy().astype(np.float32), latent.centre[0].cpu().numpy().astype(np.float64), version)

    def descriptors(self, req: DescriptorsRequest) -> DescriptorsReply:
        if len(req.queries) == 0:
            raise InvalidArgument("queries: at least one query point is needed")
        _, _, desc, version = self.latent(req.category, req.points, req.queries)
        return DescriptorsReply(desc[0].cpu().numpy(), version)

    def _search_entry(self, req: LocalizeRequest) -> tuple[np.ndarray, tuple[str, str]]:
        """A search request validated -> its cloud and the cloud's key (`_entry`)."""
        model, _ = self.model(req.category)
        if len(req.query_points) == 0:
            raise InvalidArgument("query_points: at least one query point is needed")
        if len(req.query_points) != len(req.target_descriptors):
            raise InvalidArgument(f"target_descriptors: {len(req.target_descriptors)} rows for {len(req.query_points)} query points")
        if req.target_descriptors.shape[1] != model.cfg.descriptor_dim:
            raise InvalidArgument(
                f"target_descriptors: {req.target_descriptors.shape[1]} columns, this model's descriptors have {model.cfg.descriptor_dim}"
            )
        if req.starts < 0:
            raise InvalidArgument(f"starts: must be >= 0, got {req.starts}")
        return self._entry(req.category, req.points)

    def search(self, req: LocalizeRequest, key: tuple[str, str] | None = None) -> tuple[LocalizeReply, Latent, torch.Tensor]:
        """`localize` in this thread -> the reply, and the latent and fit points searched on;
        `key`: the request was validated already (by the process that passed it here)."""
        points, key = (np.asarray(req.points), key) if key is not None else self._search_entry(req)
        model, latent, fit_points, _, version = self._encoded(req.category, points, key, None)
        cfg = replace(self.search_cfg, seed=req.seed, **({"screen_starts": req.starts} if req.starts else {}))
        result = localize(
            model,
            latent,
            points,
            np.asarray(req.query_points, np.float64),
            np.asarray(req.target_descriptors),
            cfg,
            req.reference.matrix if req.reference else None,
        )
        timings = {**result.timings, "steps": float(result.steps_run)}
        return LocalizeReply(result.poses, result.losses, version, timings, key[1]), latent, fit_points

    def localize(self, req: LocalizeRequest) -> LocalizeReply:
        if self._workers is None:
            return self.search(req)[0]
        points, key = self._search_entry(req)
        reply, z, centre, fit_points = self._workers.search(req, key)
        # held here, so that the refinement that follows names it instead of sending it again
        self._keep(key, _Held(points, self._latent_of((z, centre)), torch.from_numpy(fit_points).to(self.device)))
        return reply

    def _latent_of(self, arrays: tuple[np.ndarray, np.ndarray]) -> Latent:
        return Latent(torch.from_numpy(arrays[0]).to(self.device), torch.from_numpy(arrays[1]).to(self.device))

    def train_energy(self, req: EnergyTrainRequest) -> EnergyTrainReply:
        if not req.demos:
            raise InvalidArgument("demos: at least one demonstration is needed")
        if req.steps < 0:
            raise InvalidArgument(f"steps: must be >= 0, got {req.steps}")
        model_A, version_A = self.model(req.category_A)
        model_B, version_B = self.model(req.category_B)
        pairs = [
            (self.check(d.cloud_A, f"demos[{i}].cloud_A"), transform_points(d.T_B.matrix, self.check(d.cloud_B, f"demos[{i}].cloud_B")))
            for i, d in enumerate(req.demos)
        ]
        cfg = replace(self.energy, seed=req.seed, **({"train_steps": req.steps} if req.steps else {}))
        energy, figures = train_energy(model_A, model_B, pairs, cfg, self.latent_hypotheses)
        return EnergyTrainReply(energy.flat(), cfg.hidden, figures, pair_version(version_A, version_B))

    def refine(self, req: RefineRequest) -> RefineReply:
        started = time.perf_counter()
        if not req.terms:
            raise InvalidArgument("terms: at least one A to refine against is needed")
        if len(req.poses) == 0:
            raise InvalidArgument("poses: at least one candidate pose is needed")
        if req.steps < 0 or req.collision_weight < 0:
            raise InvalidArgument("steps and collision_weight: must be >= 0")
        points_B, key_B = self._entry(req.category, req.points, req.cloud_id)
        _, latent_B, fit_B, _, version_B = self._encoded(req.category, points_B, key_B, None)
        terms, versions = [], []
        for i, term in enumerate(req.terms):
            name = f"terms[{i}].points"
            model_A, latent, _, _, version_A = self._encoded(
                term.category, *self._entry(term.category, term.points, term.cloud_id, name), None
            )
            energy = None
            if term.parameters is not None and len(term.parameters):
                try:
                    PairEnergy.from_flat(model_A.cfg.descriptor_dim, term.hidden, term.parameters)  # checked here, built where it runs
                except ValueError as exc:
                    raise InvalidArgument(f"terms[{i}].{exc}") from None
                energy = np.asarray(term.parameters, np.float32)
            terms.append((term.category, _arrays(latent), energy, term.hidden, term.weight))
            versions.append(pair_version(version_A, version_B))
        poses = np.asarray(req.poses, np.float64)
        # two parts at once, one on each core: each candidate's descent is its own
        parts = [
            RefinePart(
                req.category,
                _arrays(latent_B),
                points_B,
                fit_B.cpu().numpy() if len(fit_B) else None,  # the points its hypotheses were scored at: no second sampling
                poses[which],
                terms,
                req.collision_weight,
                req.steps or self.energy.refine_steps,
            )
            for which in np.array_split(np.arange(len(poses)), min(2, len(poses)))
        ]
        done = self._workers.refine_parts(parts) if self._workers is not None else list(self._halves.map(self.refine_part, parts))
        out, energies, through = (np.concatenate(part) for part in zip(*done, strict=True))
        order = np.argsort(energies, kind="stable")
        return RefineReply(
            out[order],
            energies[order],
            ",".join(dict.fromkeys(versions)),
            {"refine_s": time.perf_counter() - started},
            order,
            through[order],
        )

    def refine_part(self, part: RefinePart) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One part's candidates refined in this thread -> (poses, energies, penetration) in its order."""
        model_B, _ = self.model(part.category_B)
        terms = []
        for category, latent, parameters, hidden, weight in part.terms:
            model_A, _ = self.model(category)
            energy = None if parameters is None else PairEnergy.from_flat(model_A.cfg.descriptor_dim, hidden, parameters, self.device)
            terms.append(Term(model_A, self._latent_of(latent), energy, None, weight))
        fit_B = None if part.fit_B is None else torch.from_numpy(part.fit_B).to(self.device)
        return refine(
            terms,
            model_B,
            self._latent_of(part.latent_B),
            part.points_B,
            part.poses,
            part.collision_weight,
            part.steps,
            self.energy.points,
            fit_B,
        )

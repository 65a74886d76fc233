"""R-NDF teaching and solving on top of a descriptor backend (no Zenoh here).

Teach: query points around the labelled point x_AB (on the demo that has it), their target
descriptors in A's field and in B's field (B in its final pose), with the query set aligned
across demos by alternating variance minimisation: localise the set on every demo's A against
the current mean, recompute the mean, repeat.

Solve (eq. 5 and 6): localise the query set on the new A (stage A), which places the query
points in the world; then find the pose of B whose field at those points matches B's targets
(stage B): localising on B's start cloud gives P = T_B^-1.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from rndf_protocol.errors import InvalidArgument
from rndf_protocol.messages import Demo, DescriptorsRequest, LocalizeRequest, Pose, Solution, SolveReply
from rndf_solver.backend import DescriptorBackend
from rndf_solver.taskfile import CompiledTask


@dataclass(frozen=True)
class TeachConfig:
    query_points: int = 256
    query_spread_m: float = 0.025  # std of the Gaussian cloud of query points around x_AB
    rounds: int = 2
    seed: int = 0

    def __post_init__(self) -> None:
        if self.query_points < 8 or self.rounds < 1 or self.query_spread_m <= 0:
            raise ValueError("TeachConfig: query_points >= 8, rounds >= 1 and query_spread_m > 0 are required")


def _apply(T: np.ndarray, X: np.ndarray) -> np.ndarray:
    return X @ T[:3, :3].T + T[:3, 3]


def _final_B(demo: Demo) -> np.ndarray:
    return _apply(demo.T_B.matrix, demo.cloud_B)


def teach(
    name: str, categories: dict[str, str], demos: list[Demo], backend: DescriptorBackend, cfg: TeachConfig = TeachConfig()
) -> CompiledTask:
    if sorted(categories) != ["A", "B"]:
        raise InvalidArgument("categories: expected roles A and B")
    if not demos:
        raise InvalidArgument("demos: at least one demonstration is needed")
    labelled = [i for i, d in enumerate(demos) if d.keypoint is not None]
    if not labelled:
        raise InvalidArgument("demos: one demo must carry the labelled keypoint x_AB")
    ref = labelled[0]
    demos = [demos[ref], *demos[:ref], *demos[ref + 1 :]]  # the labelled demo defines the frame
    rng = np.random.default_rng(cfg.seed)
    centre = demos[0].keypoint
    X = rng.normal(0.0, cfg.query_spread_m, (cfg.query_points, 3))  # task frame: centred on x_AB
    poses = [np.eye(4) for _ in demos]
    poses[0][:3, 3] = centre
    cat_A, cat_B = categories["A"], categories["B"]

    def describe(category: str, cloud: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, str]:
        reply = backend.descriptors(DescriptorsRequest(category, cloud, points))
        return reply.descriptors, reply.model_version

    target_A, model_version = describe(cat_A, demos[0].cloud_A, _apply(poses[0], X))
    for _ in range(cfg.rounds):
        for i in range(1, len(demos)):
            reply = backend.localize(LocalizeRequest(cat_A, demos[i].cloud_A, X, target_A, seed=cfg.seed + i))
            poses[i] = reply.poses[0]
        target_A = np.mean([describe(cat_A, d.cloud_A, _apply(T, X))[0] for d, T in zip(demos, poses, strict=True)], axis=0)
    target_B = np.mean([describe(cat_B, _final_B(d), _apply(T, X))[0] for d, T in zip(demos, poses, strict=True)], axis=0)
    return CompiledTask(name, dict(categories), X, target_A, target_B, model_version, time.time(), len(demos))


def solve(task: CompiledTask, clouds: dict[str, np.ndarray], backend: DescriptorBackend, solutions: int = 3, seed: int = 0) -> SolveReply:
    missing = {"A", "B"} - set(clouds)
    if missing:
        raise InvalidArgument(f"clouds: missing {sorted(missing)}; give the clouds of A and B")
    timings: dict[str, float] = {}
    start = time.perf_counter()
    stage_A = backend.localize(LocalizeRequest(task.categories["A"], clouds["A"], task.query_points, task.target_A, seed=seed))
    timings["stage_A_s"] = time.perf_counter() - start
    world_points = _apply(stage_A.poses[0], task.query_points)
    start = time.perf_counter()
    stage_B = backend.localize(LocalizeRequest(task.categories["B"], clouds["B"], world_points, task.target_B, seed=seed + 1))
    timings["stage_B_s"] = time.perf_counter() - start
    ranked = [
        Solution(Pose(np.linalg.inv(P)), float(loss)) for P, loss in zip(stage_B.poses[:solutions], stage_B.losses[:solutions], strict=True)
    ]
    scores = {"stage_A_loss": float(stage_A.losses[0]), "stage_B_loss": float(stage_B.losses[0])}
    return SolveReply(ranked[0].T_B, ranked, scores, timings, task.version, stage_B.model_version)

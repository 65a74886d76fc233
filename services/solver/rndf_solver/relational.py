"""R-NDF teaching and solving on top of a descriptor backend (no Zenoh here).

Teach: query points around the labelled point x_AB (on the demo that has it), their target
descriptors in A's field and in B's field (B in its final pose), with the query set aligned
across demos by alternating variance minimisation: localise the set on every demo's A against
the current mean, recompute the mean, repeat. A is described on a tighter cloud (the frame
points) than B: a cloud as wide as B is described mostly by A's overall shape far from x_AB,
and found a rack's frame under its post's top instead of at a peg (docs/DESIGN.md).

The task's pair energy (EBM, eq. 8) is fitted by the descriptor service from the same demos.

Solve (eq. 5 and 6): localise the frame points on the new A (stage A), which places the task
frame F in the world; and localise B's query points, in the task frame, on B's start cloud
(stage B), which gives Q = P F with P = T_B^-1, so T_B = F Q^-1 for each task frame taken on.
The two stages are independent and run at once. Stage B's best candidates, under each frame,
are then refined on the energy (and, optionally, a collision term keeping B's points out of A),
and ranked by it, those close to stage B's best loss first and those that put B through A (by
A's SDF) after all the others. Last, for a task whose demos hang B by its handle on a peg of A
(`CompiledTask.hangs`, found when taught), every candidate that puts the handle's hole by a peg
is squared onto it (hole along the peg, its centre on the peg's axis; `rndf_solver.pegs`), one by
none is hung anew on a peg found on A's whole cloud, and those clear of the rest of A, then
those on a peg at all, are ranked first. For a task
whose demos rest B inside A (`CompiledTask.rests_in`), the task frames on an A that rests on its
base are turned upright first, and the candidates are stood on A's floor clear of its walls
(`rndf_solver.floors`); where none stands, the solve says no feasible placement.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from rndf_protocol.errors import Infeasible, InvalidArgument, NotFound
from rndf_protocol.messages import (
    Demo,
    DescriptorsRequest,
    EnergyTerm,
    EnergyTrainRequest,
    LocalizeReply,
    LocalizeRequest,
    Pose,
    RefineReply,
    RefineRequest,
    Solution,
    SolveReply,
    pair_version,
    transform_points,
)
from rndf_solver.backend import DescriptorBackend
from rndf_solver.floors import Stand, rests_in, stood_in, upright_frame, upright_in
from rndf_solver.pegs import SEAT_POST_TILT_DEG, handle_hole, seats_on_pegs, squared_on_peg
from rndf_solver.taskfile import CompiledTask

_STAGES = ThreadPoolExecutor(4, thread_name_prefix="stage-B")  # stage B beside stage A


@dataclass(frozen=True)
class TeachConfig:
    query_points: int = 256
    # std of the Gaussian cloud of query points around x_AB, in units of B's radius (mean over
    # the demos): the points must cover enough of B to pin down its orientation in stage B (at
    # 2.5 cm, a bottle's base alone, bottles were placed lying down: docs/DESIGN.md)
    query_spread: float = 1.0
    # std of A's frame points, in the same units: tight around x_AB, where A's part that B
    # relates to is (measured: rack median frame error 76 -> 33 mm at 0.3, bowl and bottle equal)
    frame_spread: float = 0.3
    rounds: int = 2
    align: bool = True  # off (the no_alignment ablation): every demo keeps the labelled demo's query points
    energy: bool = True  # fit the pair energy (EBM) too
    energy_steps: int = 0  # 0: the descriptor service's default
    seed: int = 0

    def __post_init__(self) -> None:
        if self.query_points < 8 or self.rounds < 1 or self.query_spread <= 0 or self.frame_spread <= 0 or self.energy_steps < 0:
            raise ValueError(
                "TeachConfig: query_points >= 8, rounds >= 1, query_spread > 0, frame_spread > 0 and energy_steps >= 0 are required"
            )


@dataclass(frozen=True)
class SolveConfig:
    solutions: int = 3
    refine: bool = True  # EBM refinement of stage B's candidates (off: the no_ebm ablation)
    refine_candidates: int = 4  # of stage B's, under each task frame
    # refined candidates are ranked by energy, those whose stage-B loss is within this fraction
    # of stage B's best first: the energy tells candidates 15-35 deg apart less reliably than
    # the descriptors do (it chose bottles tilted 16-35 deg, 12-30 % above the best loss)
    refine_within: float = 0.05
    frame_hypotheses: int = 2  # distinct stage-A frames that each get stage B's candidates when an energy ranks them
    collision_weight: float = 0.0
    # refined candidates with more than this fraction of B's points over 2 mm inside A are ranked
    # after all the others: a peg through a mug's wall scores as low an energy as one through its
    # handle (docs/DESIGN.md "Solver")
    max_penetration: float = 0.005
    # for a task that hangs B (`CompiledTask.hangs`), a solution that puts a hole in B's handle
    # by a peg of A is squared onto that peg, and one by none hung anew on a peg found on A's
    # whole cloud (`pegs.seats_on_pegs`): solved alone, 15 in 100 racks' pegs went through the
    # mug's wall, and on the paper's racks the hole was 7-20 cm from every peg (docs/DESIGN.md
    # "Solver"); off: the solutions as localised and refined
    seat_hangs: bool = True
    # for a task that rests B inside A (`CompiledTask.rests_in`), every solution is stood on A's
    # floor clear of its walls (`floors.stood_in`): solved alone, 11 of 20 bottles in boxes with
    # dividers went through a divider, sat on it or stood upside down (docs/DESIGN.md "Solver");
    # off: as refined
    stand_rests: bool = True
    seed: int = 0

    def __post_init__(self) -> None:
        if self.solutions < 1 or self.refine_candidates < 1 or self.frame_hypotheses < 1 or self.collision_weight < 0:
            raise ValueError("SolveConfig: solutions, refine_candidates, frame_hypotheses >= 1 and collision_weight >= 0 are required")
        if self.refine_within < 0:
            raise ValueError(f"SolveConfig.refine_within: a fraction >= 0, got {self.refine_within}")
        if not 0 <= self.max_penetration <= 1:
            raise ValueError(f"SolveConfig.max_penetration: a fraction in [0, 1], got {self.max_penetration}")


def _distinct(poses: np.ndarray, n: int, min_angle_deg: float = 30.0, min_shift_m: float = 0.02) -> list[np.ndarray]:
    """The best pose, then the next best ones that differ from all kept by a turn or a shift."""
    kept = [poses[0]]
    for T in poses[1:]:
        if len(kept) == n:
            break
        far = all(
            np.degrees(np.arccos(np.clip((np.trace(K[:3, :3].T @ T[:3, :3]) - 1) / 2, -1, 1))) > min_angle_deg
            or np.linalg.norm(K[:3, 3] - T[:3, 3]) > min_shift_m
            for K in kept
        )
        if far:
            kept.append(T)
    return kept


def _refine(
    backend: DescriptorBackend,
    task: CompiledTask,
    clouds: dict[str, np.ndarray],
    candidates: np.ndarray,
    energy: np.ndarray | None,
    collision_weight: float,
    id_A: str,
    id_B: str,
) -> RefineReply:
    """Stage B's candidates refined on the energy against A, naming both clouds by the ids their
    localisations returned (held by that descriptor: neither crosses the wire again); where the
    descriptor no longer holds one (evicted, restarted), the clouds are sent."""

    def request(by_id: bool) -> RefineRequest:
        none = np.zeros((0, 3), np.float32)
        term = EnergyTerm(task.categories["A"], none if by_id else clouds["A"], energy, task.energy_hidden, cloud_id=id_A if by_id else "")
        return RefineRequest(
            task.categories["B"], none if by_id else clouds["B"], candidates, [term], collision_weight, cloud_id=id_B if by_id else ""
        )

    if id_A and id_B:
        try:
            return backend.refine(request(by_id=True))
        except NotFound:
            pass
    return backend.refine(request(by_id=False))


def _final_B(demo: Demo) -> np.ndarray:
    return transform_points(demo.T_B.matrix, demo.cloud_B)


def _query_cloud(demos: list[Demo], cfg: TeachConfig, spread: float) -> np.ndarray:
    """Query points in the task frame: a Gaussian around x_AB, `spread` times B's radius."""
    radius = np.mean([np.linalg.norm(d.cloud_B - d.cloud_B.mean(0), axis=1).max() for d in demos])
    return np.random.default_rng(cfg.seed).normal(0.0, spread * radius, (cfg.query_points, 3))


def teach_frame(name: str, category: str, demos: list[Demo], backend: DescriptorBackend, cfg: TeachConfig = TeachConfig()) -> CompiledTask:
    """A relation of B to a fixed frame instead of to an object A (e.g. upright on the table):
    every demo's keypoint is that frame's origin (axes: the demo's world axes), B is described
    there in its final pose; solving needs where the frame goes (`place_frame`)."""
    X = _query_cloud(demos, cfg, cfg.query_spread)
    described = []
    for i, d in enumerate(demos):
        if d.keypoint is None:
            raise InvalidArgument(f"demos[{i}].keypoint: every demo of a frame task needs its frame's origin")
        reply = backend.descriptors(DescriptorsRequest(category, _final_B(d), d.keypoint + X))
        described.append((reply.descriptors, reply.model_version))
    target_B = np.mean([desc for desc, _ in described], axis=0)
    empty = np.zeros((0, target_B.shape[1]), np.float32)
    return CompiledTask(name, {"B": category}, X, np.zeros((0, 3)), empty, target_B, described[0][1], time.time(), len(demos))


def hangs_in_demos(demos: list[Demo]) -> bool:
    """Whether B hangs by its handle's hole on a peg of A in most demos (`pegs.squared_on_peg`
    finds both): 10/10 of the shipped mug-on-rack demos, 0/10 of the bowls' and bottles'."""
    hung = 0
    for d in demos:
        hole = handle_hole(d.cloud_B)
        hung += hole is not None and squared_on_peg(d.T_B.matrix, d.cloud_A, d.cloud_B, hole) is not None
    return 2 * hung > len(demos)


def rests_in_demos(demos: list[Demo]) -> tuple[bool, bool]:
    """Whether B rests inside A in most demos (`floors.rests_in`: 10/10 of the shipped bottle
    demos, 0/10 of the bowls' and the mugs'), and whether, so resting, it stands upright in most."""
    resting = [d for d in demos if rests_in(d.T_B.matrix, d.cloud_A, d.cloud_B)]
    upright = sum(upright_in(d.T_B.matrix, d.cloud_B) for d in resting)
    return 2 * len(resting) > len(demos), bool(2 * upright > len(resting))


def teach(
    name: str, categories: dict[str, str], demos: list[Demo], backend: DescriptorBackend, cfg: TeachConfig = TeachConfig()
) -> CompiledTask:
    if not demos:
        raise InvalidArgument("demos: at least one demonstration is needed")
    if sorted(categories) == ["B"]:
        return teach_frame(name, categories["B"], demos, backend, cfg)
    if sorted(categories) != ["A", "B"]:
        raise InvalidArgument("categories: expected roles A and B (or B alone, for a relation to a fixed frame)")
    labelled = [i for i, d in enumerate(demos) if d.keypoint is not None]
    if not labelled:
        raise InvalidArgument("demos: one demo must carry the labelled keypoint x_AB")
    ref = labelled[0]
    demos = [demos[ref], *demos[:ref], *demos[ref + 1 :]]  # the labelled demo defines the frame
    centre = demos[0].keypoint
    X = _query_cloud(demos, cfg, cfg.query_spread)  # task frame: centred on x_AB
    X_A = _query_cloud(demos, cfg, cfg.frame_spread)
    poses = [np.eye(4) for _ in demos]
    for T in poses:
        T[:3, 3] = centre
    cat_A, cat_B = categories["A"], categories["B"]

    def describe(category: str, cloud: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, str]:
        reply = backend.descriptors(DescriptorsRequest(category, cloud, points))
        return reply.descriptors, reply.model_version

    def mean_A() -> np.ndarray:
        return np.mean([describe(cat_A, d.cloud_A, transform_points(T, X_A))[0] for d, T in zip(demos, poses, strict=True)], axis=0)

    target_A, version_A = describe(cat_A, demos[0].cloud_A, transform_points(poses[0], X_A))
    if not cfg.align:
        target_A = mean_A()
    for _ in range(cfg.rounds if cfg.align else 0):
        for i in range(1, len(demos)):
            reply = backend.localize(LocalizeRequest(cat_A, demos[i].cloud_A, X_A, target_A, seed=cfg.seed + i))
            poses[i] = reply.poses[0]
        target_A = mean_A()
    described_B = [describe(cat_B, _final_B(d), transform_points(T, X)) for d, T in zip(demos, poses, strict=True)]
    target_B = np.mean([desc for desc, _ in described_B], axis=0)
    task = CompiledTask(
        name, dict(categories), X, X_A, target_A, target_B, pair_version(version_A, described_B[0][1]), time.time(), len(demos)
    )
    task.hangs = hangs_in_demos(demos)
    task.rests_in, task.upright = (False, False) if task.hangs else rests_in_demos(demos)
    if cfg.energy:
        fitted = backend.train_energy(EnergyTrainRequest(cat_A, cat_B, demos, cfg.energy_steps, cfg.seed))
        task.energy, task.energy_hidden, task.energy_figures = fitted.parameters, fitted.hidden, fitted.figures
    return task


def _moved(candidates: np.ndarray, placed: list) -> np.ndarray:
    """(N, 4, 4) each candidate as seated or stood (`placed[k].T_B`), or as it was where None."""
    return np.stack([T if p is None else p.T_B for T, p in zip(candidates, placed, strict=True)])


def _reordered(first: np.ndarray, *arrays: np.ndarray | None) -> list[np.ndarray | None]:
    """Each of the candidates' per-candidate arrays in the order `first` (None stays None)."""
    return [None if a is None else a[first] for a in arrays]


def solve(
    task: CompiledTask,
    clouds: dict[str, np.ndarray],
    backend: DescriptorBackend,
    cfg: SolveConfig = SolveConfig(),
    place_frame: np.ndarray | None = None,
) -> SolveReply:
    has_A = "A" in task.categories
    missing = ({"A", "B"} if has_A else {"B"}) - set(clouds)
    if missing:
        raise InvalidArgument(f"clouds: missing {sorted(missing)}; give the clouds of {' and '.join(sorted(task.categories))}")
    timings: dict[str, float] = {}
    scores: dict[str, float] = {}
    refine = has_A and cfg.refine and (len(task.energy) > 0 or cfg.collision_weight > 0)
    if not has_A and place_frame is None:
        raise InvalidArgument(f"place_frame: task {task.name!r} relates B to a fixed frame; say where that frame goes")

    # stage B in the task frame: a pose Q of the task's query points in B's start cloud; for a
    # task frame F (query points F X in the world) B's pose is P = Q F^-1 and B's motion
    # T_B = P^-1 = F Q^-1. The loss over P for F X is the loss over Q for X, so one search serves
    # every frame, and it needs nothing of stage A: the two stages run at once
    def localize_B() -> tuple[LocalizeReply, float]:
        start = time.perf_counter()
        reply = backend.localize(LocalizeRequest(task.categories["B"], clouds["B"], task.query_points, task.target_B, seed=cfg.seed + 1))
        return reply, time.perf_counter() - start

    pending_B = _STAGES.submit(localize_B)
    # for a hang, B's handle hole found beside the two stages (0.05-0.1 s of numpy)
    pending_hole = _STAGES.submit(handle_hole, clouds["B"]) if has_A and task.hangs and cfg.seat_hangs else None
    if has_A:
        start = time.perf_counter()
        stage_A = backend.localize(LocalizeRequest(task.categories["A"], clouds["A"], task.frame_points, task.target_A, seed=cfg.seed))
        timings["stage_A_s"] = time.perf_counter() - start
        scores["stage_A_loss"] = float(stage_A.losses[0])
        # with an energy to judge them, several distinct task frames each get stage B's
        # candidates (a mug's rim frame found upside down at its base scores close to the right
        # one on descriptors)
        frames = _distinct(stage_A.poses, cfg.frame_hypotheses if refine else 1)
        if task.rests_in and cfg.stand_rests:
            frames = [upright_frame(F, clouds["A"]) for F in frames]
    else:
        frames = [place_frame]
    stage_B, timings["stage_B_s"] = pending_B.result()
    scores["stage_B_loss"] = float(stage_B.losses[0])
    n = min(cfg.refine_candidates if refine else len(stage_B.poses), len(stage_B.poses))
    placed = np.linalg.inv(stage_B.poses[:n])
    candidates = np.concatenate([frame @ placed for frame in frames])
    ranking = np.tile(stage_B.losses[:n], len(frames))
    frame_of = np.repeat(np.stack(frames), n, axis=0)
    close = np.tile(stage_B.losses[:n] <= stage_B.losses[0] * (1 + cfg.refine_within), len(frames))
    penetration = None
    if refine:
        start = time.perf_counter()
        energy = task.energy if len(task.energy) else None
        refined = _refine(backend, task, clouds, candidates, energy, cfg.collision_weight, stage_A.cloud_id, stage_B.cloud_id)
        timings["refine_s"] = time.perf_counter() - start
        # by energy, but those far above their stage B's best loss after all the close ones, and
        # those through A after all; which request pose each refined one is (so its frame) is
        # known only through `order` (an older descriptor service sends neither it nor penetration)
        known = len(refined.order) == len(refined.poses)
        far = ~close[refined.order] if known else np.zeros(len(refined.poses), bool)
        measured = len(refined.penetration) == len(refined.poses)
        through = refined.penetration > cfg.max_penetration if measured else np.zeros(len(refined.poses), bool)
        order = np.lexsort((refined.energies, far, through))
        candidates, ranking = refined.poses[order], refined.energies[order]
        penetration = refined.penetration[order] if measured else None
        frame_of = frame_of[refined.order[order]] if known else None
    if pending_hole is not None and (hole := pending_hole.result()) is not None:
        # every candidate is squared, or hung anew where it is by no peg found (`seats_on_pegs`
        # ranks them); those clear of the rest of A go first, then those on a peg at all: by
        # energy alone, 6 in 100 upright racks' best was 22-62 mm off every peg where one within
        # 2 % of its energy seated (docs/DESIGN.md "Solver")
        seats, seat_rank = seats_on_pegs(candidates, clouds["A"], clouds["B"], hole)
        seated = [s for s in seats if s is not None and abs(s.axis[2]) < np.cos(np.radians(SEAT_POST_TILT_DEG))]
        if seated and not any(s.fits for s in seated):
            thinnest = min(2 * s.peg_radius for s in seated)
            raise Infeasible(
                f"no feasible placement: B's handle hole is at most {hole.span * 1e3:.0f} mm across, and every peg of A "
                f"it would hang on is {thinnest * 1e3:.0f} mm thick or more"
            )
        first = np.argsort(seat_rank, kind="stable")
        candidates, ranking, penetration, frame_of = _reordered(first, _moved(candidates, seats), ranking, penetration, frame_of)
        scores["squared_on_peg"] = float(seat_rank[first[0]] < 8)
        scores["seat_clear"] = float(seat_rank[first[0]] % 4 < 2)
        scores["hung_anew"] = float(seat_rank[first[0]] % 2)
    elif has_A and task.rests_in and cfg.stand_rests:
        # candidates stood on A's floor in their order until `solutions` stand; those that stand
        # go first. Under one frame (one up) stood candidates differ only by a turn about up,
        # which the search tries, so one that stands nowhere rules out the rest of its frame
        start = time.perf_counter()
        stands: list[Stand | None] = [None] * len(candidates)
        nowhere: set[tuple[float, ...]] = set()
        for k, T in enumerate(candidates):
            up = np.array([0.0, 0.0, 1.0]) if frame_of is None else frame_of[k][:3, 2]
            if tuple(np.round(up, 6)) in nowhere:
                continue
            stands[k] = stood_in(T, clouds["A"], clouds["B"], up, task.upright)
            if stands[k] is None:
                nowhere.add(tuple(np.round(up, 6)))
            elif sum(s is not None for s in stands) == cfg.solutions:
                break
        if not any(stands):
            centred = clouds["B"] - clouds["B"].mean(0)
            spans = np.sort(np.ptp(centred @ np.linalg.eigh(np.cov(centred.T))[1], axis=0))  # along B's main axes
            raise Infeasible(
                f"no feasible placement: B ({spans[0] * 1e3:.0f} x {spans[1] * 1e3:.0f} mm across as seen) stands on "
                "no floor of A clear of its walls, turned as solved or about A's up"
            )
        timings["stand_s"] = time.perf_counter() - start
        first = np.argsort([s is None for s in stands], kind="stable")
        candidates, ranking, penetration, frame_of = _reordered(first, _moved(candidates, stands), ranking, penetration, frame_of)
        scores["stood_on_floor"] = 1.0
        scores["stand_clearance_mm"] = stands[first[0]].clearance * 1e3
        scores["stand_shift_mm"] = stands[first[0]].shift * 1e3
    if refine:
        scores["energy"] = float(ranking[0])
        if penetration is not None:
            scores["penetration"] = float(penetration[0])
    kept = candidates[: cfg.solutions]
    ranked = [
        Solution(Pose(T), float(score), None if frame_of is None else Pose(frame_of[k]))
        for k, (T, score) in enumerate(zip(kept, ranking[: cfg.solutions], strict=True))
    ]
    model_version = pair_version(stage_A.model_version, stage_B.model_version) if has_A else stage_B.model_version
    return SolveReply(ranked[0].T_B, ranked, scores, timings, task.version, model_version)

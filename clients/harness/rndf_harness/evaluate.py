"""`rndf eval`: success over simulated trials on unseen instances, judged as the paper does.

Each trial: A and B (test instances) in random poses ("upright" on the table, or "arbitrary":
uniform SO(3) in the air), clouds rendered by the 4 cameras and segmented, the solver asked for
T_B (over Zenoh like any client), B reset to T_B @ its start pose, then the success check. In
the arbitrary setting the pair is judged with A set upright on the table and B moved with it
(the relative pose is what the solver found; a tilted A in the air would drop any B).
Deterministic per seed. Besides the verdict, each trial records how far the solution put B's
relation point (handle centre, base centre) from A's (any peg of a rack, the rim, the floor)
and B's tilt, before physics: they tell a localisation miss from a near miss.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
from tqdm import tqdm

from rndf_harness.fit import hang_fits, stand_fits
from rndf_protocol import RndfError
from rndf_protocol.messages import Demo, SolveReply, SolveRequest, transform_points
from rndf_sim.objects import SPLITS, ObjectInstance, make_object
from rndf_sim.relations import judge, relation
from rndf_sim.task_table import Relation
from rndf_sim.world import World

SolveFn = Callable[[SolveRequest], SolveReply]


def placement_error_mm(rel: Relation, A: ObjectInstance, T_A: np.ndarray, B: ObjectInstance, T_B: np.ndarray) -> float | None:
    """Distance from B's relation point to the nearest of A's (a rack's every peg counts); None
    for a user's mesh that lacks those points."""
    any_peg = rel.keypoint_A.startswith("peg")  # a mug may hang on whichever peg it is given
    names = [k for k in A.keypoints if k.startswith("peg") and k.endswith("_mid")] if any_peg else [rel.keypoint_A]
    if not names or any(k not in A.keypoints for k in names) or rel.keypoint_B not in B.keypoints:
        return None
    targets = np.array([T_A[:3, :3] @ A.keypoints[k] + T_A[:3, 3] for k in names])
    point = T_B[:3, :3] @ B.keypoints[rel.keypoint_B] + T_B[:3, 3]
    return float(np.linalg.norm(targets - point, axis=1).min() * 1000)


def with_keypoint_noise(demos: list[Demo], fraction: float, seed: int) -> list[Demo]:
    """The demos with the labelled keypoint x_AB moved `fraction` of A's size (its cloud's largest
    extent) in a random direction: the paper's Figure 5b, a user's imprecise click."""
    rng = np.random.default_rng(seed)
    out = []
    for d in demos:
        if d.keypoint is not None:
            direction = rng.normal(size=3)
            offset = fraction * float(np.ptp(d.cloud_A, axis=0).max()) * direction / np.linalg.norm(direction)
            d = Demo(d.cloud_A, d.cloud_B, d.T_B, d.keypoint + offset)
        out.append(d)
    return out


def _record(path: Path, task: str, trial: int, clouds: dict[str, np.ndarray], reply: SolveReply, reason: str) -> None:
    """One trial's clouds (thinned to keep the file small) and the solution, in the solve's frame."""
    from rndf_harness.recording import EpisodeRecording

    rng = np.random.default_rng(trial)
    thin = {role: c[rng.choice(len(c), min(len(c), 2000), replace=False)] for role, c in clouds.items()}
    rec = EpisodeRecording(path, task, trial)
    for role, cloud in thin.items():
        rec.cloud(role, cloud)
    rec.cloud("B_solved", transform_points(reply.T_B.matrix, thin["B"]))
    rec.pose("T_B", reply.T_B.matrix)
    rec.note(f"{task} trial {trial}: {reason}; scores {reply.scores}")
    rec.close()


def _instance(category: str, source: Sequence[ObjectInstance] | str, trial: int, rng: np.random.Generator) -> ObjectInstance:
    """Trial `trial`'s object: a test instance of the family `source` names, or the user's in turn."""
    if isinstance(source, str):
        return make_object(category, int(rng.choice(SPLITS["test"])), source)
    return source[trial % len(source)]


def run_trials(
    task: str,
    setting: str,
    trials: int,
    seed: int,
    solve: SolveFn,
    cameras: int = 4,
    objects: dict[str, Sequence[ObjectInstance] | str] | None = None,
    record_dir: Path | None = None,
    record_each: int = 1,
) -> dict:
    """`objects`: per category, a user's instances (e.g. real scans) used instead of procedural
    test instances, in turn, or the name of a procedural family (`rndf_sim.objects.families`)
    whose test instances are drawn instead of the category's own. `record_dir`: Rerun recordings of the first `record_each` successes
    and failures (clouds, B where the solver put it, the verdict)."""
    if setting not in ("upright", "arbitrary"):
        raise ValueError(f"setting: must be upright or arbitrary, got {setting!r}")
    rel = relation(task)
    world = World()
    outcomes = []
    recorded = {True: 0, False: 0}
    try:
        for k in tqdm(range(trials), desc=f"eval {task} {setting}"):
            rng = np.random.default_rng([seed, k])
            A, B = (_instance(c, (objects or {}).get(c, "ours"), k, rng) for c in (rel.category_A, rel.category_B))
            world.clear()
            if setting == "upright":
                T_A = world.place_upright("A", A, rng, xy=np.array([0.55, 0.18]) + rng.uniform(-0.03, 0.03, 2), fixed=True)
                T_start = world.place_upright("B", B, rng, xy=np.array([0.55, -0.18]) + rng.uniform(-0.03, 0.03, 2))
            else:
                T_A = world.place_arbitrary("A", A, rng, centre=np.array([0.55, 0.18, 0.85]))
                T_start = world.place_arbitrary("B", B, rng, centre=np.array([0.55, -0.18, 0.85]))
            frames = world.capture(cameras)
            clouds = {role: world.object_cloud(role, frames) for role in ("A", "B")}
            outcome = {"trial": k, "A": A.name, "B": B.name}
            if rel.hangs_on_peg:
                outcome["fits"] = hang_fits(A, B)
            elif rel.keypoint_A == "floor_centre":
                outcome["fits"] = stand_fits(A, B)
            try:
                reply = solve(SolveRequest(task, clouds))
            except RndfError as exc:
                outcomes.append({**outcome, "success": False, "reason": f"solve failed: {exc}"})
                continue
            world.remove("B")
            T_B = reply.T_B.matrix @ T_start
            if setting == "arbitrary":
                # success is a property of the pair's relative pose: judge it with A set upright
                # on the table and B carried along (gravity would drag any pair off a tilted A)
                world.remove("A")
                T_up = world.place_upright("A", A, rng, xy=np.array([0.55, 0.18]), fixed=True)
                T_B = T_up @ np.linalg.inv(T_A) @ T_B
                T_A = T_up
            world.add_object("B", B, T_B)
            ok, reason, checks = judge(world, task)
            if record_dir is not None and recorded[ok] < record_each:
                recorded[ok] += 1
                _record(Path(record_dir) / f"{task}_{setting}_trial{k}_{'ok' if ok else 'failed'}.rrd", task, k, clouds, reply, reason)
            outcomes.append(
                {
                    **outcome,
                    "success": ok,
                    "reason": reason,
                    "checks": checks,
                    "placement_error_mm": placement_error_mm(rel, A, T_A, B, T_B),
                    "tilt_deg": float(np.degrees(np.arccos(np.clip((T_A[:3, :3].T @ T_B[:3, :3])[2, 2], -1, 1)))),
                    "scores": reply.scores,
                    "timings": reply.timings,
                }
            )
    finally:
        world.close()
    rate = float(np.mean([o["success"] for o in outcomes])) if outcomes else 0.0
    errors = [o["placement_error_mm"] for o in outcomes if o.get("placement_error_mm") is not None]
    return {
        "task": task,
        "setting": setting,
        "trials": trials,
        "seed": seed,
        "success_rate": rate,
        "median_placement_error_mm": float(np.median(errors)) if errors else None,
        **fit_summary(outcomes),
        "outcomes": outcomes,
    }


def fit_summary(outcomes: list[dict]) -> dict:
    """For trials whose pair's fit is known (`fit.hang_fits`): how many fit, the success over
    those, and the solver's infeasible verdicts on pairs that fit and on pairs that do not."""
    known = [o for o in outcomes if o.get("fits") is not None]
    if not known:
        return {}
    fitting = [o for o in known if o["fits"]]
    infeasible = [o for o in known if o["reason"].startswith("solve failed: INFEASIBLE")]
    return {
        "pairs_that_fit": len(fitting),
        "pairs_known": len(known),
        "success_rate_where_it_fits": float(np.mean([o["success"] for o in fitting])) if fitting else None,
        "infeasible_verdicts": {"fits": sum(o["fits"] for o in infeasible), "does_not_fit": sum(not o["fits"] for o in infeasible)},
    }

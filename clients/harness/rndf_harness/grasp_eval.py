"""Grasp success in simulation: unseen objects upright on the table, grasps proposed on their
rendered cloud, picked with planned motions (pre-grasp, straight approach, close, lift 15 cm);
a success when the object rises with the hand. Runs the grasp and planner cores in this process
(a development install has them), so it measures them without the network."""

from __future__ import annotations

import numpy as np
from tqdm import tqdm

from rndf_harness.demo import LIFT_M, pick_request
from rndf_protocol import RndfError
from rndf_protocol.messages import GraspRequest
from rndf_sim.objects import SPLITS, make_object
from rndf_sim.world import HOME, World


def grasp_trials(categories: list[str], trials: int, seed: int = 0) -> dict:
    from rndf_grasp.core import GraspCore
    from rndf_planner.core import PlannerCore

    grasp, planner = GraspCore(), PlannerCore()
    world = World()
    results: dict[str, list[bool]] = {c: [] for c in categories}
    reasons: list[str] = []
    try:
        for k in tqdm(range(trials * len(categories)), desc="grasp trials"):
            category = categories[k % len(categories)]
            rng = np.random.default_rng([seed, k])
            world.clear()
            world.reset_robot(HOME, 0.08)
            obj = make_object(category, int(rng.choice(SPLITS["test"])))
            T0 = world.place_upright("B", obj, rng, xy=np.array([0.5, -0.15]) + rng.uniform(-0.05, 0.05, 2))
            cloud = world.object_cloud("B", world.capture(4))
            try:
                best = grasp.propose(GraspRequest(cloud, count=3)).grasps[0]
                plan = planner.plan(pick_request(world.joint_state()[0], best))
            except RndfError as exc:
                results[category].append(False)
                reasons.append(f"{category}: {exc.message}")
                continue
            t = plan.trajectory
            world.follow(t.times, t.positions, t.gripper)
            lifted = world.pose("B")[2, 3] - T0[2, 3] > 0.6 * LIFT_M
            results[category].append(bool(lifted))
            if not lifted:
                reasons.append(f"{category}: slipped or missed")
    finally:
        world.close()
    per = {c: f"{sum(v)}/{len(v)}" for c, v in results.items()}
    rate = float(np.mean([x for v in results.values() for x in v]))
    return {"success_rate": rate, "per_category": per, "failures": sorted(set(reasons))}

"""Perception scored against the simulator's ground-truth masks: point precision and recall of
the A and B clouds it returns, over rendered scenes of unseen objects (perception core
in-process), with 4 and 1 cameras and with depth noise."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from rndf_protocol import RndfError
from rndf_protocol.messages import CameraFrame, Pose, SegmentRequest
from rndf_sim.objects import SPLITS, make_object
from rndf_sim.task_table import RELATIONS
from rndf_sim.world import TABLE_HEIGHT, World


def perception_trials(trials: int, seed: int = 0) -> dict:
    from rndf_perception.core import PerceptionCore

    core = PerceptionCore()
    world = World()
    rows: dict[str, dict] = {}
    try:
        for cameras, noise in ((4, 0.0), (4, 0.002), (1, 0.0)):
            precision, recall, failures = [], [], 0
            for k in range(trials):
                rng = np.random.default_rng([seed, k])
                rel = list(RELATIONS.values())[k % len(RELATIONS)]
                world.clear()
                for role, cat, y in (("A", rel.category_A, 0.18), ("B", rel.category_B, -0.18)):
                    world.place_upright(
                        role, make_object(cat, int(rng.choice(SPLITS["test"]))), rng, xy=np.array([0.55, y]) + rng.uniform(-0.03, 0.03, 2)
                    )
                captured = world.capture(cameras, noise, rng)
                frames = [CameraFrame(np.nan_to_num(d, posinf=0.0), c.intrinsics.matrix, Pose(c.T_world_cam)) for c, d, _ in captured]
                try:
                    reply = core.segment(SegmentRequest(frames, {"A": rel.category_A, "B": rel.category_B}))
                except RndfError:
                    failures += 1
                    continue
                tol = 0.006 + 3 * noise
                for role in ("A", "B"):
                    truth = world.object_cloud(role, captured)
                    truth = truth[truth[:, 2] > TABLE_HEIGHT + 0.008]
                    found = reply.clouds[role]
                    precision.append(float(np.mean(cKDTree(truth).query(found)[0] < tol)))
                    recall.append(float(np.mean(cKDTree(found).query(truth)[0] < tol)))
            rows[f"{cameras} cameras, noise {noise * 1000:.0f} mm"] = {
                "precision": float(np.mean(precision)) if precision else 0.0,
                "recall": float(np.mean(recall)) if recall else 0.0,
                "scenes": trials,
                "failed_scenes": failures,
            }
    finally:
        world.close()
    return rows

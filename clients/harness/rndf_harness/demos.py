"""Demonstrations made in the simulated world: train instances in varied start poses, each final
pose built from the relation and accepted only when it passes the task's success check."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from tqdm import tqdm

from rndf_protocol.demos import save_demos
from rndf_protocol.messages import Demo, Pose
from rndf_sim.objects import SPLITS, make_object
from rndf_sim.relations import final_pose_B, judge, relation
from rndf_sim.world import World

A_XY = np.array([0.55, 0.18])
B_XY = np.array([0.55, -0.18])


MAX_DEMO_POINTS = 3000


def _thin(cloud: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A random subset keeps the render's density pattern (the descriptor normalises it) at a
    size worth shipping."""
    keep = rng.choice(len(cloud), min(len(cloud), MAX_DEMO_POINTS), replace=False)
    return cloud[keep].astype(np.float32)


def make_demos(task: str, count: int, out_dir: Path, seed: int = 0, max_tries: int = 6) -> list[Path]:
    rel = relation(task)
    rng = np.random.default_rng(seed)
    world = World()
    demos: list[Demo] = []
    try:
        bar = tqdm(total=count, desc=f"demos {task}")
        for _ in range(count * max_tries):
            if len(demos) == count:
                break
            A = make_object(rel.category_A, int(rng.choice(SPLITS["train"])))
            B = make_object(rel.category_B, int(rng.choice(SPLITS["train"])))
            world.clear()
            T_A = world.place_upright("A", A, rng, xy=A_XY + rng.uniform(-0.03, 0.03, 2), fixed=True)
            world.add_object("B", B, final_pose_B(task, A, T_A, B, rng))
            ok, _, _ = judge(world, task)
            if not ok:
                continue
            T_final = world.pose("B")
            world.remove("B")
            T_start = world.place_upright("B", B, rng, xy=B_XY + rng.uniform(-0.03, 0.03, 2))
            frames = world.capture(4)
            keypoint = T_A[:3, :3] @ A.keypoints[rel.keypoint_A] + T_A[:3, 3] if not demos else None
            clouds = [_thin(world.object_cloud(role, frames), rng) for role in ("A", "B")]
            demos.append(Demo(clouds[0], clouds[1], Pose(T_final @ np.linalg.inv(T_start)), keypoint))
            bar.update(1)
        bar.close()
    finally:
        world.close()
    if len(demos) < count:
        raise RuntimeError(f"{task}: only {len(demos)} of {count} demos passed the success check")
    return save_demos(out_dir, task, {"A": rel.category_A, "B": rel.category_B}, demos)

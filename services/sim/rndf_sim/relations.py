"""The benchmark relations: how B should end up relative to A, built from the objects' metadata,
and the paper's success check (contact after 2 s of physics, upright within 15 deg for bowl and
bottle, no contact deeper than 5 mm, and for resting relations the flip test that rejects
interpenetration).

Task        A          B       relation
mug_on_rack rack       mug     the mug hangs on the rack's first peg by its handle
bowl_on_mug mug        bowl    the bowl stands upright on the mug's rim
bottle_in_container container bottle  the bottle stands upright on the box's floor
"""

from __future__ import annotations

import numpy as np
import pybullet as pb
from scipy.spatial.transform import Rotation

from rndf_sim.objects import ObjectInstance
from rndf_sim.task_table import RELATIONS, relation
from rndf_sim.world import TABLE_HEIGHT, World

__all__ = ["RELATIONS", "final_pose_B", "flip_test", "judge", "relation"]

UPRIGHT_TOL_DEG = 15.0
MAX_PENETRATION_M = 0.005
HANG_MIN_HEIGHT_M = 0.03  # a hanging B touches A only this far above the table or more


def _frame(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Rotation whose y axis is along y and x axis as close to x as orthogonality allows."""
    y = y / np.linalg.norm(y)
    x = x - (x @ y) * y
    x = x / np.linalg.norm(x)
    return np.column_stack([x, y, np.cross(x, y)])


def final_pose_B(task: str, A: ObjectInstance, T_A: np.ndarray, B: ObjectInstance, rng: np.random.Generator) -> np.ndarray:
    """A world pose of B's canonical frame that satisfies the relation with A at T_A (before physics)."""
    rel = relation(task)
    R_A, t_A = T_A[:3, :3], T_A[:3, 3]
    if rel.name == "mug_on_rack":
        peg = R_A @ A.axes["peg0"]
        point = R_A @ A.keypoints["peg0_mid"] + t_A
        # the handle hole's axis (mug y) along the peg and the handle above the body (mug x up):
        # the body hangs below the peg, its opening to one consistent side of it
        R_B = _frame(np.array([0.0, 0.0, 1.0]) - peg[2] * peg, peg)
        handle = B.keypoints["handle_centre"]
        t_B = point - R_B @ handle
    else:
        # B upright on A's labelled support point (rim / floor), any yaw, a hair above it
        R_B = R_A @ Rotation.from_euler("z", rng.uniform(0, 2 * np.pi)).as_matrix()
        target = R_A @ (A.keypoints[rel.keypoint_A] + [0, 0, 0.003]) + t_A
        t_B = target - R_B @ B.keypoints["base_centre"]
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R_B, t_B
    return T


def _tilt_deg(T: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(T[2, 2], -1.0, 1.0))))


def judge(world: World, task: str, settle_s: float = 2.0) -> tuple[bool, str, dict[str, bool]]:
    """The paper's success check on the world's current A and B (A held fixed, B free)."""
    rel = relation(task)
    A, B = world.objects["A"], world.objects["B"]
    world.step(settle_s)
    contacts = pb.getContactPoints(A, B, physicsClientId=world.client)
    T_B = world.pose("B")
    checks = {"contact": len(contacts) > 0}
    if rel.needs_upright:
        checks["upright"] = bool(_tilt_deg(T_B) < UPRIGHT_TOL_DEG)
    checks["not_fallen"] = bool(T_B[2, 3] > 0.3)  # B did not drop to the floor
    if not rel.needs_upright:
        # hanging: A's peg carries all of B's weight. A mug slipped off onto the table or the
        # rack's base (at most 2 cm tall) that leans on A touches A too, and is no success
        low = any(c[5][2] < TABLE_HEIGHT + HANG_MIN_HEIGHT_M for c in contacts)  # c[5]: position on A
        checks["hanging"] = not low and not pb.getContactPoints(B, world.table, physicsClientId=world.client)
    deepest = -min((c[8] for c in contacts), default=0.0)  # contact distance < 0: penetration
    # the flip test applies to resting relations; a mug hanging on a peg is rightly caught by its
    # handle when the pair is turned over, so hanging relies on the penetration depth alone
    checks["no_interpenetration"] = bool(deepest < MAX_PENETRATION_M and (not rel.needs_upright or flip_test(world)))
    failed = [k for k, ok in checks.items() if not ok]
    return not failed, ("ok" if not failed else "failed: " + ", ".join(failed)), checks


def flip_test(world: World, seconds: float = 0.4) -> bool:
    """Turn the pair upside down keeping their relative pose: a B that merely rests must fall
    free of A; one stuck inside A (interpenetration) stays. Turning the pair over is done by
    turning gravity over, which is the same in the pair's frame and leaves A where it is.
    Friction is off meanwhile, so a B wedged by friction alone (a bowl's foot in a mug's
    mouth) is not mistaken for one inside A."""
    T_B = world.pose("B")
    bodies = [world.objects["A"], world.objects["B"]]
    friction = [pb.getDynamicsInfo(b, -1, physicsClientId=world.client)[1] for b in bodies]
    for b in bodies:
        pb.changeDynamics(b, -1, lateralFriction=0.0, physicsClientId=world.client)
    pb.setGravity(0, 0, 9.81, physicsClientId=world.client)
    world.step(seconds)
    free = np.linalg.norm(world.pose("B")[:3, 3] - T_B[:3, 3]) > 0.1  # free fall: 0.8 m in 0.4 s
    pb.setGravity(0, 0, -9.81, physicsClientId=world.client)
    for b, mu in zip(bodies, friction, strict=True):
        pb.changeDynamics(b, -1, lateralFriction=mu, physicsClientId=world.client)
    world.set_pose("B", T_B)
    return free

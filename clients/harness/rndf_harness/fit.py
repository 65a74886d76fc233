"""Whether a procedural mug's handle can go onto a procedural rack's peg at all, and whether a
procedural bottle can stand in a procedural container's widest compartment, from their exact
geometry: the evaluation's ground truth for the solver's "no feasible placement" verdict.

The paper's rack ranges give pegs up to 25 mm thick; our mugs' handle holes are 12-31 mm across
at their narrowest. A peg thicker than the largest circle that fits in the hole cannot go
through it. The container families hold boxes whose compartments are 3-12 cm wide and pen
holders 6-10 cm inside, our bottles are 5-11 cm across. Such a pair is judged apart: success is
reported over the pairs that fit, and the solver's infeasible verdicts on each kind.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from rndf_sim.objects import ObjectInstance

HOLE_GRID_HALF_M = 0.06  # the handle-plane window around the hole's centre: a whole handle (3.5 cm left two open)
HOLE_GRID_STEP_M = 0.0005
PEG_GRID_HALF_M = 0.004  # a peg's cross-section searched this far around its mid keypoint for the axis
STAND_TURNS = 24  # a bottle's turns about its axis tried in the compartment (15 deg apart)
STAND_LIFT_M = 0.003  # its base this far above the floor, as the judge's ideal pose has it
STAND_GAP_M = 0.0  # and the room it needs from every wall (none: touching fits)


def hole_diameter(mug: ObjectInstance) -> float | None:
    """Diameter (m) of the largest circle in the handle's plane that fits in the handle's hole
    (twice the largest distance to the mug's surface over the enclosed gap around the hole's
    centre); None for a mug without the keypoints and axes of a procedural one, or whose gap
    around that centre is not enclosed."""
    if "handle_centre" not in mug.keypoints or not {"handle", "up"} <= mug.axes.keys():
        return None
    up = mug.axes["up"]
    out = mug.axes["handle"] - (mug.axes["handle"] @ up) * up
    out /= np.linalg.norm(out)
    g = np.arange(-HOLE_GRID_HALF_M, HOLE_GRID_HALF_M + 1e-9, HOLE_GRID_STEP_M)
    a, b = np.meshgrid(g, g, indexing="ij")
    points = mug.keypoints["handle_centre"] + a[..., None] * out + b[..., None] * up  # (n, n, 3)
    gap = mug.sdf(points)
    free, _ = ndimage.label(gap > 0)
    near = np.hypot(a, b) < 0.005
    if not (near & (free > 0)).any():
        return None
    seed = np.unravel_index(np.argmax(np.where(near, gap, -np.inf)), gap.shape)
    hole = free == free[seed]
    edge = np.concatenate([hole[0], hole[-1], hole[:, 0], hole[:, -1]])
    return None if edge.any() else float(2 * gap[hole].max())


def peg_diameters(rack: ObjectInstance) -> list[float]:
    """Each peg's diameter (m): twice the largest depth inside the rack over a small cross-section
    around the peg's mid keypoint (the axis passes through it, the warp moves it by under 1 mm)."""
    diameters = []
    for name, axis in rack.axes.items():
        if not name.startswith("peg") or f"{name}_mid" not in rack.keypoints:
            continue
        u = np.cross(axis, [0.0, 0.0, 1.0] if abs(axis[2]) < 0.9 else [1.0, 0.0, 0.0])
        u /= np.linalg.norm(u)
        v = np.cross(axis, u)
        g = np.linspace(-PEG_GRID_HALF_M, PEG_GRID_HALF_M, 17)
        a, b = np.meshgrid(g, g, indexing="ij")
        points = rack.keypoints[f"{name}_mid"] + a[..., None] * u + b[..., None] * v
        diameters.append(float(2 * -rack.sdf(points).min()))
    return diameters


def hang_fits(rack: ObjectInstance, mug: ObjectInstance) -> bool | None:
    """Whether some peg of `rack` is thinner than the hole in `mug`'s handle; None where either
    lacks the generator's keypoints (a user's mesh)."""
    hole, pegs = hole_diameter(mug), peg_diameters(rack)
    if hole is None or not pegs:
        return None
    return min(pegs) < hole


def stand_fits(container: ObjectInstance, bottle: ObjectInstance) -> bool | None:
    """Whether `bottle`, standing upright STAND_LIFT_M over the floor of `container`'s widest
    compartment (its floor centre keypoint) and turned about its axis one of STAND_TURNS ways,
    keeps all its vertices STAND_GAP_M clear of the container; None where either lacks the
    generator's keypoints (a user's mesh)."""
    if "floor_centre" not in container.keypoints or "base_centre" not in bottle.keypoints:
        return None
    points = np.asarray(bottle.mesh.vertices) - bottle.keypoints["base_centre"] + [0.0, 0.0, STAND_LIFT_M]
    for turn in np.linspace(0, np.pi, STAND_TURNS, endpoint=False):
        c, s = np.cos(turn), np.sin(turn)
        turned = points @ np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
        if container.sdf(turned + container.keypoints["floor_centre"]).min() > STAND_GAP_M:
            return True
    return False

"""A hang's geometry from the clouds: the peg of A that B is placed on, and the shift across it
that threads B's handle onto it.

The solver's hang is good to about a centimetre, and a mug teleported there hangs (physics
pushes the peg out of the handle's wall, up to 13 mm deep in the saved rack scenes); a handle
carried onto the peg along a straight line has 2-4 mm to spare around it (holes >= 18 x 24 mm,
pegs 8-14 mm thick) and catches on the peg's end instead. So before the straight approach the
place is moved across the peg to where B's points, swept along the peg, keep the most clearance
from A's.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

PEG_SEARCH_RADII_M = (0.03, 0.022, 0.016)  # smaller balls when a rack's post or a peg root crowds the first
PEG_ELONGATION = 4.0  # the main axis's variance over the next one's: a peg, not a blob
PEG_REFIT_RADIUS_M = 0.008  # peg surface points lie within a peg's radius (<= 7 mm) of its axis
PEG_REFIT_HALF_LENGTH_M = 0.04  # along the axis, either side of the fit's middle
THREAD_REACH_M = 0.009  # the most a place is moved across its peg, each way (a larger move can slip the handle off it)
THREAD_COARSE_M = 0.003  # the cloud's point spacing; then 1 mm either side of the best
THREAD_NEAR_M = 0.02  # B's points farther than this from A at the place do not set the least clearance
THREAD_BOUND_M = 0.012  # gaps past this are all clear alike (a bounded nearest-point query is much quicker)


def peg_line(A: np.ndarray, B_placed: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The thin part of A that B is placed on (a peg through a mug's handle), as a point on its
    axis beside B and the axis's direction, pointing away from A's middle: the main axis of A's
    points near the ten nearest B (in the first of `PEG_SEARCH_RADII_M` where those are
    elongated), refitted to the points within `PEG_REFIT_RADIUS_M` of it (a rack's post near the
    root tilts the first fit by 4-9 deg); None when B is not that near A or no peg is found (a
    line through the most points of the ball picked the post over the peg in 9 of 77 saved rack
    scenes: no answer is safer than a wrong one)."""
    gap, _ = cKDTree(B_placed).query(A)
    nearest = np.argsort(gap)[:10]
    if gap[nearest[0]] > 0.03:
        return None
    centre = A[nearest].mean(0)
    for radius in PEG_SEARCH_RADII_M:
        local = A[np.linalg.norm(A - centre, axis=1) < radius]
        if len(local) < 8:
            return None
        middle, axis, elongation = _main_axis(local)
        if elongation >= PEG_ELONGATION:
            break
    else:
        return None
    for _ in range(3):
        offset = A - middle
        along = offset @ axis
        on_peg = A[
            (np.linalg.norm(offset - along[:, None] * axis, axis=1) < PEG_REFIT_RADIUS_M) & (np.abs(along) < PEG_REFIT_HALF_LENGTH_M)
        ]
        if len(on_peg) < 8:
            break
        middle, refit, _ = _main_axis(on_peg)
        axis = refit if refit @ axis >= 0 else -refit
    outward = centre - A.mean(0)
    outward[2] = 0.0
    axis = axis if axis @ outward >= 0 else -axis
    return middle + ((centre - middle) @ axis) * axis, axis


def _main_axis(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    middle = points.mean(0)
    values, vectors = np.linalg.eigh(np.cov((points - middle).T))
    return middle, vectors[:, 2], float(values[2] / max(values[1], 1e-12))


def threading_shift(A: np.ndarray, B_placed: np.ndarray, axis: np.ndarray, length: float) -> tuple[np.ndarray, float]:
    """(3,) shift across `axis` (within THREAD_REACH_M each way) that maximises the least distance
    from B's points, moved out along `axis` by 0 to `length`, to A's points; and that distance."""
    tree = cKDTree(A)
    near = B_placed[tree.query(B_placed, distance_upper_bound=THREAD_NEAR_M)[0] < np.inf]
    if len(near) == 0:
        return np.zeros(3), float("inf")
    u = np.cross(axis, [0.0, 0.0, 1.0] if abs(axis[2]) < 0.9 else [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)  # u, v: the plane across the peg
    path = np.linspace(0.0, length, 6)[:, None, None] * axis  # (6, 1, 3): a handle is ~1 cm thick, the peg straight

    def clearance(shifts: np.ndarray) -> np.ndarray:  # (S, 3) -> (S,)
        points = near[None, None] + path[None] + shifts[:, None, None]  # (S, 6, N, 3)
        gap, _ = tree.query(points.reshape(-1, 3), distance_upper_bound=THREAD_BOUND_M)
        gap[np.isinf(gap)] = THREAD_BOUND_M
        return gap.reshape(len(shifts), -1).min(1)

    def grid(centre: np.ndarray, half: float, step: float) -> np.ndarray:
        g = np.arange(-half, half + 1e-9, step)
        a, b = np.meshgrid(g, g, indexing="ij")
        return centre + a.reshape(-1, 1) * u + b.reshape(-1, 1) * v

    coarse = grid(np.zeros(3), THREAD_REACH_M, THREAD_COARSE_M)
    best = coarse[np.argmax(clearance(coarse))]
    fine = grid(best, 1e-3, 1e-3)
    gaps = clearance(fine)
    return fine[np.argmax(gaps)], float(gaps.max())

"""Where B stands in A: the floor of a container found in its cloud, and B set on it, upright and
clear of the walls. Shared: the solver stands its solutions with it for a task whose demos stand
B inside A (`rests_in`), and says no feasible placement where B fits on no floor of A.

The solver's placement is good to a centimetre or two and a few degrees, which a box's middle
forgives and a compartment or a pen holder does not: on the test instances of the container
families the solved bottles stood in 45 % of the boxes with dividers (the rest went through a
divider or sat on it) and in 20 % of the pen holders (docs/DESIGN.md "Solver"). So B is turned
upright about its middle (its main axis along A's up, for a task whose demos stand B so), then
moved across, the least way, to where its footprint, widened by a clearance, covers only floor:
on a height map of A's points (seen from above, in A's frame), the support under every place of
B is the highest of A's points under its footprint (a grey dilation), and a place stands when
that support is within FLOOR_BAND_M of the lowest one inside A's outline and the floor under B
is flat (no bump that B would balance on). The widest clearance of CLEARANCES_M that leaves any
such place is used, then a long footprint turned about the up; B's lowest point goes DROP_M
above the floor. Before any of it, a task frame found on an A that rests on its base is turned
upright (`upright_frame`): stage A, on containers unlike ours, finds frames upside down.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy import ndimage
from scipy.spatial import ConvexHull, Delaunay, QhullError
from scipy.spatial.transform import Rotation

from rndf_protocol.messages import transform_points
from rndf_solver.pegs import main_axis

GRID_M = 0.004  # the height map's cell
FINE_GRID_M = 0.002  # and the last search's, at no clearance: a tight fit the coarse cells hide (4x the cells)
# B's footprint kept this far from A's walls, the widest that leaves a place; a point counts for
# its whole GRID_M cell, so 0 still keeps B's cells off every cell with a wall in it
CLEARANCES_M = (0.012, 0.006, 0.003, 0.0)
FLOOR_BAND_M = 0.006  # supports within this of the lowest one are the floor (a divider's top is 4-10 cm above it)
# the floor under B's body is flat when A's points there span no more than this: a frame 6 deg off
# A's floor makes 7 mm of a 7 cm footprint (4 of 100 tumbled boxes refused at 6 mm), a bump 2 cm
FLAT_SPREAD_M = 0.012
DROP_M = 0.003  # B's lowest point set this far above the floor it stands on
UNSEEN_FLOOR_M = 0.008  # a floor not seen is this far over A's foot (the generator's walls and floors are 3-8 mm)
# B's main axis is trusted only on a body this much longer than wide (variance ratio): a squat
# jar's partial cloud leaves its axis loose, and its turn as solved is kept
UPRIGHT_ELONGATION = 2.0
BASE_BAND_M = 0.004  # A's points this near its lowest are its foot where it rests on a table
BASE_SPREAD = 0.5  # of A's outline's area (from above) that its foot spans on its base
ROUND_FOOTPRINT = 1.03  # a footprint's long side over its short one (spread of B's points from above) below which no turn helps (a 9 x 10 cm bottle fits a box 11 cm inside only turned)
YAWS_DEG = (15.0, -15.0, 30.0, -30.0, 45.0, -45.0, 60.0, -60.0, 75.0, -75.0, 90.0)  # a long footprint turned to fit
REST_BELOW_TOP_M = 0.01  # in a demo, B's lowest point this far below A's top or more: B is in A, not on it
REST_FLOOR_M = 0.025  # and this near A's lowest point: B rests on its floor (9-14 mm over it in the shipped demos)
REST_INSIDE = 0.95  # the fraction of B's points over A's outline (from above)
UPRIGHT_DEMO_DEG = 10.0  # a demo's B whose main axis is this near vertical stands upright


class Stand(NamedTuple):
    """B set on a floor of A (`stood_in`)."""

    T_B: np.ndarray  # (4, 4) B's motion, standing
    clearance: float  # m, B's footprint's room to A's walls there (one of CLEARANCES_M)
    shift: float  # m, how far B's middle was moved across from where it was solved


def _inside(outline: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N,) whether each xy point lies in the convex hull of the xy points `outline`."""
    try:
        return Delaunay(outline[ConvexHull(outline).vertices]).find_simplex(points) >= 0
    except QhullError:  # a degenerate outline (a line of points): nothing is inside it
        return np.zeros(len(points), bool)


def rests_in(T_B: np.ndarray, A: np.ndarray, B: np.ndarray) -> bool:
    """Whether B, placed by T_B (world frame, z up, A on a table), rests inside A: nearly all of B
    over A's outline, its lowest point REST_BELOW_TOP_M or more below A's top and within
    REST_FLOOR_M of A's lowest (on A's floor: the floor under B is often hidden by the walls
    from the cameras). A bowl on a mug is wider than the mug and 8-13 cm up; a mug hung on a
    rack is 7-17 cm above the rack's foot."""
    placed = transform_points(T_B, B)
    bottom = placed[:, 2].min()
    return bool(
        _inside(A[:, :2], placed[:, :2]).mean() >= REST_INSIDE
        and A[:, 2].max() >= bottom + REST_BELOW_TOP_M
        and bottom - A[:, 2].min() <= REST_FLOOR_M
    )


def upright_in(T_B: np.ndarray, B: np.ndarray) -> bool:
    """Whether B, placed by T_B, stands with its main axis within UPRIGHT_DEMO_DEG of vertical
    (and is long enough for that axis to mean anything)."""
    _, axis, elongation = main_axis(transform_points(T_B, B))
    return elongation >= UPRIGHT_ELONGATION and np.degrees(np.arccos(min(abs(axis[2]), 1.0))) < UPRIGHT_DEMO_DEG


def on_its_base(A: np.ndarray) -> bool:
    """Whether A rests on its base on something flat (a table): its points within BASE_BAND_M of
    its lowest spread, seen from above, over BASE_SPREAD of its outline's area or more (the foot
    of its walls, all round); a container tumbled in the air has a corner lowest."""
    base = A[A[:, 2] <= A[:, 2].min() + BASE_BAND_M, :2]
    if len(base) < 3:
        return False
    try:
        return ConvexHull(base).volume >= BASE_SPREAD * ConvexHull(A[:, :2]).volume
    except QhullError:  # the lowest points on a line: an edge, not a base
        return False


def upright_frame(frame: np.ndarray, A: np.ndarray) -> np.ndarray:
    """A task frame found on a container A (its z: the demos' up, out of A's opening) turned
    about its origin to stand upright where A rests on its base (`on_its_base`: A can take B only
    opening upward): stage A found 5 of 10 frames on boxes with dividers upside down, and B with
    them, and frames on pen holders 10-90 deg off (docs/DESIGN.md "Solver"). Elsewhere (A in the
    air) the frame as found."""
    if not on_its_base(A):
        return frame
    guess = frame[:3, 2] / np.linalg.norm(frame[:3, 2])
    turned = frame.copy()
    if guess[2] < 0:  # upside down: turned over about its x first
        turned[:3, :3] = Rotation.from_rotvec(np.pi * frame[:3, 0] / np.linalg.norm(frame[:3, 0])).as_matrix() @ frame[:3, :3]
        guess = -guess
    turned[:3, :3] = Rotation.align_vectors([[0.0, 0.0, 1.0]], [guess])[0].as_matrix() @ turned[:3, :3]
    return turned


def _turn(about: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rotation
    T[:3, 3] = about - rotation @ about
    return T


def _disc(radius_cells: float) -> np.ndarray:
    r = int(np.ceil(radius_cells))
    i, j = np.mgrid[-r : r + 1, -r : r + 1]
    return i**2 + j**2 <= radius_cells**2 + 1e-9


def _nearest_on_floor(on_floor: np.ndarray, allowed: np.ndarray, distance: np.ndarray, highest: float) -> tuple[int, ...] | None:
    """Of the places `allowed`, the one nearest B's middle (`distance`) among those where B's
    bottom (`on_floor`) is within FLOOR_BAND_M of the lowest; None where none is allowed or the
    lowest is above `highest` (on top of A, not in it)."""
    if not allowed.any() or (floor := on_floor[allowed].min()) > highest:
        return None
    stands = allowed & (on_floor <= floor + FLOOR_BAND_M)
    return np.unravel_index(np.argmin(np.where(stands, distance, np.inf)), on_floor.shape)


def _flat(under: np.ndarray, top: np.ndarray, unseen_floor: float) -> np.ndarray:
    """Whether the floor under B's body is flat, for each place: `under` the heights of the
    cells under the body there (stacked last, -inf where nothing is seen), `top` the highest of
    A's points under its footprint. Flat: those seen all near it and, where
    part is not seen, no higher than a floor not seen is taken to be (the top of a bump in the
    floor, seen among floor that is not, tipped 10 of 20 bottles over in the real box); both by
    FLAT_SPREAD_M."""
    seen = ~np.isinf(under)
    lowest = np.where(seen, under, np.inf).min(-1)
    level = (top - lowest <= FLAT_SPREAD_M) & (seen.all(-1) | (top <= unseen_floor + FLAT_SPREAD_M))
    return ~seen.any(-1) | level


def _stood_on_map(T: np.ndarray, A: np.ndarray, B: np.ndarray, tries: list[tuple[float, float]], grid: float) -> Stand | None:
    """`stood_in`'s search on a height map of `A` (in the frame where up is z) with cells of
    `grid`, for each (clearance, turn about up in degrees) of `tries` in turn."""
    low, high = A[:, :2].min(0), A[:, :2].max(0)
    shape = np.ceil((high - low) / grid).astype(int) + 1
    cells = np.floor((A[:, :2] - low) / grid).astype(int)
    heights = np.full(shape, -np.inf)
    np.maximum.at(heights, (cells[:, 0], cells[:, 1]), A[:, 2])
    centres = low + (np.stack(np.meshgrid(np.arange(shape[0]), np.arange(shape[1]), indexing="ij"), -1) + 0.5) * grid
    outline = _inside(A[:, :2], centres.reshape(-1, 2)).reshape(shape)
    rim, base = A[:, 2].max(), A[:, 2].min()
    # where no point of A is under B (a deep floor the cameras did not see), the floor is taken
    # to be UNSEEN_FLOOR_M over A's foot: B set there drops the rest of the way
    unseen_floor = base + UNSEEN_FLOOR_M
    highest = base + 0.5 * (rim - base)  # a lowest place above this is on top of A, not in it
    about = transform_points(T, B).mean(0)
    for clearance, yaw in tries:
        turned = _turn(about, Rotation.from_euler("z", yaw, degrees=True).as_matrix()) @ T
        placed = transform_points(turned, B)
        middle = placed[:, :2].mean(0)
        half = int(np.ceil((np.abs(placed[:, :2] - middle).max() + clearance) / grid))
        offsets = (np.stack(np.meshgrid(np.arange(-half, half + 1), np.arange(-half, half + 1), indexing="ij"), -1)) * grid
        body = _inside(placed[:, :2] - middle, offsets.reshape(-1, 2)).reshape(offsets.shape[:2])
        if not body.any():
            return None  # B's cloud is flat from above: no footprint to stand
        footprint = ndimage.binary_dilation(body, _disc(clearance / grid))
        support = ndimage.maximum_filter(heights, footprint=footprint, mode="constant", cval=-np.inf)
        inside = ndimage.binary_erosion(outline, body, border_value=0)
        on_floor = np.where(np.isinf(support), unseen_floor, support)  # B's bottom there
        distance = np.linalg.norm(centres - middle, axis=-1)
        best = _nearest_on_floor(on_floor, inside, distance, highest)
        if best is None:
            continue
        padded = np.pad(heights, half, constant_values=-np.inf)
        if not _flat(padded[best[0] : best[0] + 2 * half + 1, best[1] : best[1] + 2 * half + 1][body], support[best], unseen_floor):
            # not flat there: every place's floor judged, the nearest flat one taken
            under = np.lib.stride_tricks.sliding_window_view(padded, body.shape)[..., body]
            best = _nearest_on_floor(on_floor, inside & _flat(under, support, unseen_floor), distance, highest)
            if best is None:
                continue
        move = np.eye(4)
        move[:2, 3] = centres[best] - middle
        move[2, 3] = on_floor[best] + DROP_M - placed[:, 2].min()
        return Stand(move @ turned, clearance, float(distance[best]))
    return None


def stood_in(T_B: np.ndarray, A: np.ndarray, B: np.ndarray, up: np.ndarray, upright: bool) -> Stand | None:
    """T_B turned upright (when `upright`: B's main axis along `up`, the nearer way, about B's
    middle) and moved across `up`, the least way, and along it, so that B stands on a floor of A
    clear of A's walls (the module's docstring says how): the widest clearance first, as solved;
    then, at none, a long footprint turned about `up` (YAWS_DEG); then the same at none on cells
    of FINE_GRID_M. `A`: A's cloud (world), `B`: B's cloud where T_B takes it from. None when
    B's footprint covers no place of A's floor."""
    to_up = np.eye(4)
    to_up[:3, :3] = Rotation.align_vectors([[0.0, 0.0, 1.0]], [up])[0].as_matrix()
    T = to_up @ T_B
    if upright:
        middle, axis, elongation = main_axis(transform_points(T, B))
        if elongation >= UPRIGHT_ELONGATION:
            T = _turn(middle, Rotation.align_vectors([[0.0, 0.0, 1.0]], [axis if axis[2] >= 0 else -axis])[0].as_matrix()) @ T
    A_up = transform_points(to_up, A)
    xy = transform_points(T, B)[:, :2]
    extents = np.sort(np.linalg.svd(xy - xy.mean(0), compute_uv=False))
    turns = [(0.0, yaw) for yaw in YAWS_DEG] if extents[1] > ROUND_FOOTPRINT * extents[0] else []
    stand = _stood_on_map(T, A_up, B, [(clearance, 0.0) for clearance in CLEARANCES_M] + turns, GRID_M)
    if stand is None:
        stand = _stood_on_map(T, A_up, B, [(0.0, 0.0), *turns], FINE_GRID_M)
    return None if stand is None else Stand(np.linalg.inv(to_up) @ stand.T_B, stand.clearance, stand.shift)

"""A hang's geometry from the clouds: the peg of A that B is placed on, the hole in B's handle,
and the move that squares that hole onto the peg (or, without a hole found, threads B onto it).
Shared: the solver seats its hangs with it, the pick-and-place comes in along the peg it finds.

The solver's hang is good to a centimetre or two: set there as solved, 15 in 100 mugs had the peg
through their wall (docs/DESIGN.md "Solver"), so the solver squares its hangs too. A handle
carried onto the peg along a straight line has 2-5 mm to spare around it (holes >= 18 x 24 mm,
pegs 8-14 mm thick), and a hang tilts the hole 15-40 deg to the peg, so the body's wall beside
the hole catches on the peg's end. So before the straight approach a mug is turned about its
hole's centre until the hole faces along the peg, and moved across until that centre is on the
peg's axis (`squared_on_peg`); released there it swings down into its hang. For a B with no
handle found, the place is moved across the peg to where B's points, swept along the peg, keep
the most clearance from A's (`threading_shift`).
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from rndf_protocol.messages import transform_points

# (ball radius, the elongation that makes a peg there: the main axis's variance over the next
# one's): smaller balls when a rack's post or a peg root crowds the first; larger ones last, for
# pegs as thick as the paper's (up to 12.5 mm radius, hardly longer than wide in a 3 cm ball; a
# 15 mm peg near its tip reached 3.3-3.5 in 4.5-6 cm balls)
PEG_SEARCH = ((0.03, 4.0), (0.022, 4.0), (0.016, 4.0), (0.045, 3.0), (0.06, 3.0))
# peg surface points lie within its radius of its axis: the refit takes the points within the
# median distance from the first fit's axis and a margin; the radius reported is a low quantile
# of the refitted points' distances (the post beside a peg's root lies farther out, and a
# median of them had doubled some pegs)
PEG_RADIUS_QUANTILE = 25
PEG_REFIT_MARGIN_M = 0.003
PEG_RADIUS_RANGE_M = (0.005, 0.03)  # a measured radius is kept within this (a few points, a blur)
PEG_REFIT_HALF_LENGTH_M = 0.025  # along the axis, either side of where B is (more of a thick peg reaches the post)
THREAD_REACH_M = 0.009  # the most a place is moved across its peg, each way (a larger move can slip the handle off it)
THREAD_COARSE_M = 0.003  # the cloud's point spacing; then 1 mm either side of the best
THREAD_NEAR_M = 0.02  # B's points farther than this from A at the place do not set the least clearance
THREAD_BOUND_M = 0.012  # gaps past this are all clear alike (a bounded nearest-point query is much quicker)


class PegLine(NamedTuple):
    point: np.ndarray  # (3,) on the peg's axis, beside B
    axis: np.ndarray  # (3,) unit, pointing away from A's middle
    radius: float  # m, measured from A's points


def peg_line(A: np.ndarray, B_placed: np.ndarray) -> PegLine | None:
    """The thin part of A that B is placed on (a peg through a mug's handle): the main axis of A's
    points near the ten nearest B (in the first ball of `PEG_SEARCH` where those are
    elongated), refitted to the points within the peg's measured radius of it (a rack's post near
    the root tilts the first fit by 4-9 deg); None when B is not that near A or no peg is found
    (a line through the most points of the ball picked the post over the peg in 9 of 77 saved
    rack scenes: no answer is safer than a wrong one)."""
    gap, _ = cKDTree(B_placed).query(A)
    nearest = np.argsort(gap)[:10]
    if gap[nearest[0]] > 0.03:
        return None
    centre = A[nearest].mean(0)
    for ball, elongated in PEG_SEARCH:
        local = A[np.linalg.norm(A - centre, axis=1) < ball]
        if len(local) < 8:
            return None
        middle, axis, elongation = main_axis(local)
        if elongation >= elongated:
            break
    else:
        return None
    radius = float(np.clip(np.median(_radial(local, middle, axis)), *PEG_RADIUS_RANGE_M))
    fitted = local
    for _ in range(3):
        along = (A - middle) @ axis - (centre - middle) @ axis  # about where B is, not the ball's middle (the post's side)
        on_peg = A[(_radial(A, middle, axis) < radius + PEG_REFIT_MARGIN_M) & (np.abs(along) < PEG_REFIT_HALF_LENGTH_M)]
        if len(on_peg) < 8:
            break
        fitted = on_peg
        middle, refit, _ = main_axis(on_peg)
        axis = refit if refit @ axis >= 0 else -refit
    outward = centre - A.mean(0)
    outward[2] = 0.0
    axis = axis if axis @ outward >= 0 else -axis
    thickness = float(np.clip(np.percentile(_radial(fitted, middle, axis), PEG_RADIUS_QUANTILE), *PEG_RADIUS_RANGE_M))
    return PegLine(middle + ((centre - middle) @ axis) * axis, axis, thickness)


# a rack's pegs found on the whole of its cloud (`pegs_of`), for a hang the solve put by none
POST_REACH_M = 0.05  # the post's first fit takes the points this near the cloud's main axis
POST_FIT_ROUNDS = 4
PEG_OFF_POST_M = 0.008  # points this far outside the post's surface are of a peg (or a base)
PEG_LINK_M = 0.01  # points this near each other are of one part (the cloud's spacing is 3 mm)
PEG_MIN_POINTS = 15
PEG_MIN_LENGTH_M = 0.03
PEG_MAX_ACROSS_M = 0.035  # pegs are at most 25 mm thick; a rack's base is 5 cm across or more


class RackPeg(NamedTuple):
    middle: np.ndarray  # (3,) on its axis, halfway along the part of it seen off the post
    axis: np.ndarray  # (3,) unit, from the post out


def post_line(A: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """(point, unit axis, radius) of a rack's post from its cloud (N, 3) in any pose: the main
    axis of A's points (the post is a rack's longest part), refitted in turn to the points near
    it; the radius is the 75th percentile of their distances from it."""
    middle, axis, _ = main_axis(A)
    reach = POST_REACH_M
    for _ in range(POST_FIT_ROUNDS):
        near = A[_radial(A, middle, axis) < reach]
        if len(near) < PEG_MIN_POINTS:
            break
        middle, axis, _ = main_axis(near)
        reach = max(PEG_LINK_M, 1.6 * float(np.percentile(_radial(near, middle, axis), 60)))
    return middle, axis, float(np.percentile(_radial(A[_radial(A, middle, axis) < reach], middle, axis), 75))


def pegs_of(A: np.ndarray) -> tuple[np.ndarray, list[RackPeg]]:
    """The rack's up (along its post, the way its pegs rise outward, else the world's up) and
    every peg of it, from its cloud (N, 3) in any pose: A's points PEG_OFF_POST_M outside its
    post (`post_line`) split into parts of points within PEG_LINK_M of each other, and each part
    elongated (`peg_line`'s 3), PEG_MIN_LENGTH_M long and at most PEG_MAX_ACROSS_M wide (a base
    is wider) taken as a peg. On 120 rack clouds of every family, upright and tumbled, 209 of
    222 pegs were found, their lines within 1 cm of the true tips (the others were hidden, or
    rooted beside another peg: the two make one part too wide), and 9 parts of real racks' bases
    or feet taken for pegs."""
    middle, post, radius = post_line(A)
    off = A[_radial(A, middle, post) > radius + PEG_OFF_POST_M]
    if len(off) < PEG_MIN_POINTS:
        return post if post[2] >= 0 else -post, []
    pairs = cKDTree(off).query_pairs(PEG_LINK_M, output_type="ndarray")
    links = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(off), len(off)))
    _, part = connected_components(links, directed=False)
    pegs = []
    for k in np.unique(part):
        points = off[part == k]
        if len(points) < PEG_MIN_POINTS:
            continue
        centre, axis, elongation = main_axis(points)
        across = np.linalg.eigh(np.cov((points - centre).T))[1][:, 1]
        along = (points - centre) @ axis
        if elongation < 3.0 or np.ptp(along) < PEG_MIN_LENGTH_M or np.ptp((points - centre) @ across) > PEG_MAX_ACROSS_M:
            continue
        offset = centre - middle
        axis = axis if axis @ (offset - (offset @ post) * post) >= 0 else -axis
        pegs.append(RackPeg(centre + 0.5 * (along.max() + along.min()) * axis, axis))
    rise = sum(p.axis @ post for p in pegs)
    return post if (rise if abs(rise) > 0.1 else post[2]) >= 0 else -post, pegs


def hung_on(peg: RackPeg, up: np.ndarray, hole: Hole, way: float) -> np.ndarray:
    """(4, 4) B's motion that hangs it by its handle's hole on `peg` as a hang stands: the
    hole's axis along the peg (`way` * its axis, of its two ways), the handle above the body
    (along `up`, the rack's, square to the peg), the hole's centre on the peg's middle."""
    above = up - (up @ peg.axis) * peg.axis
    if np.linalg.norm(above) < 0.1:  # a peg along the up: any side is above
        above = np.cross(peg.axis, [1.0, 0.0, 0.0] if abs(peg.axis[0]) < 0.9 else [0.0, 1.0, 0.0])
    above /= np.linalg.norm(above)
    normal = way * hole.axis
    source = np.column_stack([normal, hole.out, np.cross(normal, hole.out)])
    target = np.column_stack([peg.axis, above, np.cross(peg.axis, above)])
    T = np.eye(4)
    T[:3, :3] = target @ source.T
    T[:3, 3] = peg.middle - T[:3, :3] @ hole.centre
    return T


def _radial(points: np.ndarray, point: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """(N, 3) -> (N,): each point's distance from the line through `point` along unit `axis`."""
    offset = points - point
    return np.linalg.norm(offset - (offset @ axis)[:, None] * axis, axis=1)


def main_axis(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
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


HOLE_WALL_BAND_M = 0.006  # points this near the circle fitted to the body are its wall
HOLE_SECTOR_DEG = 5.0  # the body's outline: the farthest reach in sectors this wide
HOLE_BASELINE_DEG = 45.0  # the body's own outline: the median of the sectors' this far either side
HOLE_HANDLE_OUT_M = 0.008  # a handle stands this far out of the body's outline, or more
HOLE_HANDLE_HALF_DEG = 25.0  # and spans at most this either side of its direction
HOLE_HANDLE_SIDE_M = 0.012  # the handle's side view: points this near the handle's plane
HOLE_THICKNESS_M = 0.008  # the handle's assumed thickness (6-11 mm), for the first guess of the hole's reach
HOLE_SLICE_M = 0.003  # the side view's slices through the hole (the cloud's point spacing)
HOLE_MIN_GAP_M = 0.006  # a gap in a slice narrower than this is not the hole


AXIS_DIRECTIONS = 600  # candidate body axes over the sphere (about 8 deg apart), then refined
AXIS_UPRIGHT_DEG = 10.0  # a body this near vertical stands on a table: upright, not the fit's tilt
HOLE_MIN_POINTS = 100  # fewer points than this show no handle
AXIS_FIT_POINTS = 600  # enough for the fit, and 5x quicker than a whole cloud (0.05 s)


def body_axis(B: np.ndarray) -> np.ndarray:
    """Unit axis of a revolved body (a mug's) from its cloud in any pose, base to opening: the
    direction along which the most points lie on a circle (within half HOLE_WALL_BAND_M of the
    circle fitted to their projection), refined twice on random directions around the best;
    pointing away from the end where the points reach in to the axis (the floor: the opening
    leaves a ring)."""
    if len(B) > AXIS_FIT_POINTS:
        B = B[np.random.default_rng(0).choice(len(B), AXIS_FIT_POINTS, replace=False)]
    centred = B - B.mean(0)

    def wall_fraction(directions: np.ndarray) -> np.ndarray:  # (D, 3) -> (D,)
        u = np.cross(directions, np.where(np.abs(directions[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        v = np.cross(directions, u)
        xy = np.stack([centred @ u.T, centred @ v.T], -1)  # (N, D, 2)
        design = np.concatenate([2 * xy, np.ones(xy.shape[:2] + (1,))], -1).transpose(1, 0, 2)  # (D, N, 3)
        target = (xy**2).sum(-1).T  # (D, N)
        normal = design.transpose(0, 2, 1) @ design + 1e-12 * np.eye(3)  # a degenerate projection stays solvable
        abk = np.linalg.solve(normal, design.transpose(0, 2, 1) @ target[..., None])[..., 0]
        radius = np.sqrt(np.maximum(abk[:, 2] + (abk[:, :2] ** 2).sum(1), 0.0))
        off = np.linalg.norm(xy.transpose(1, 0, 2) - abk[:, None, :2], axis=-1) - radius[:, None]
        return (np.abs(off) < HOLE_WALL_BAND_M / 2).mean(1)

    k = np.arange(AXIS_DIRECTIONS) + 0.5  # a Fibonacci half-sphere: an axis and its opposite are one
    z = k / AXIS_DIRECTIONS
    phi = np.pi * (1 + 5**0.5) * k
    grid = np.stack([np.sqrt(1 - z**2) * np.cos(phi), np.sqrt(1 - z**2) * np.sin(phi), z], -1)
    best = grid[np.argmax(wall_fraction(grid))]
    for spread in (0.07, 0.02):
        near = best + spread * np.random.default_rng(0).normal(size=(200, 3))
        near = np.vstack([best, near / np.linalg.norm(near, axis=1, keepdims=True)])
        best = near[np.argmax(wall_fraction(near))]
    along = centred @ best
    radial = np.linalg.norm(centred - along[:, None] * best, axis=1)
    inner = along[radial < 0.5 * np.median(radial)]
    if len(inner) and np.median(inner) > np.median(along):
        best = -best
    return best


class Hole(NamedTuple):
    centre: np.ndarray  # (3,) in B's cloud's frame
    axis: np.ndarray  # (3,) unit, through the hole
    span: float  # m: the narrower of its clear height and reach as the cloud shows them (a cloud
    # misses points, never adds them, so the hole is no wider than this)
    out: np.ndarray  # (3,) unit, from the body's axis out to the handle (square to both axes)


def handle_hole(B: np.ndarray) -> Hole | None:
    """(centre, axis) of the hole in a mug's handle, from its cloud (N, 3) in any pose: the cloud
    turned upright about its `body_axis` (one within AXIS_UPRIGHT_DEG of vertical is taken as
    upright), the hole found there (`_upright_handle_hole`) and turned back."""
    if len(B) < HOLE_MIN_POINTS:
        return None
    with np.errstate(all="ignore"):  # a flat or a single-point cloud has no circle: no hole, and no warnings
        axis = body_axis(B)
        if not np.isfinite(axis).all():
            return None
        if np.degrees(np.arccos(np.clip(axis[2], -1.0, 1.0))) < AXIS_UPRIGHT_DEG:
            return _upright_handle_hole(B)
        up, _ = Rotation.align_vectors([[0.0, 0.0, 1.0]], [axis])
        hole = _upright_handle_hole(up.apply(B))
    return None if hole is None else Hole(up.inv().apply(hole.centre), up.inv().apply(hole.axis), hole.span, up.inv().apply(hole.out))


def _upright_handle_hole(B: np.ndarray) -> Hole | None:
    """(centre, axis) of the hole in the handle of a mug standing upright, from its cloud (N, 3).
    The body's axis is the centre of the circle fitted to the points' horizontal positions
    (refitted to the points near it); seen from above, the handle is the narrow bump on the
    body's outline (bodies are warped out of round by up to 15 mm, handles stand out 26-42 mm);
    the hole's axis is horizontal, across the handle's direction. In the handle's side view the
    hole is the largest gap: at mid-reach in height, then at that height in reach (on 16
    procedural mugs as perceived, within 1 mm in reach and 0.5-7 mm in height of the
    generator's hole centre). None when no handle stands out."""
    xy = B[:, :2]
    centre = np.median(xy, 0)
    radius = float(np.median(np.linalg.norm(xy - centre, axis=1)))
    for _ in range(6):
        wall = xy[np.abs(np.linalg.norm(xy - centre, axis=1) - radius) < HOLE_WALL_BAND_M]
        if len(wall) < 3:
            return None
        # x^2 + y^2 = 2 a x + 2 b y + k: a least-squares circle (Kasa)
        (a, b, k), *_ = np.linalg.lstsq(np.column_stack([2 * wall, np.ones(len(wall))]), (wall**2).sum(1), rcond=None)
        centre, radius = np.array([a, b]), float(np.sqrt(k + a * a + b * b))
    rel = xy - centre
    reach = np.linalg.norm(rel, axis=1)
    sectors = round(360.0 / HOLE_SECTOR_DEG)
    sector = (np.floor(np.degrees(np.arctan2(rel[:, 1], rel[:, 0])) % 360.0 / HOLE_SECTOR_DEG).astype(int)) % sectors
    outline = np.full(sectors, np.nan)
    for k in np.unique(sector):
        outline[k] = reach[sector == k].max()
    half = round(HOLE_BASELINE_DEG / HOLE_SECTOR_DEG)
    around = (np.arange(sectors)[:, None] + np.arange(-half, half + 1)) % sectors
    with warnings.catch_warnings():  # sectors with no point at all are NaN, and say so
        warnings.simplefilter("ignore", RuntimeWarning)
        baseline = np.nanmedian(outline[around], axis=1)
    excess = np.nan_to_num(outline - baseline, nan=-1.0)
    top = int(np.argmax(excess))
    if excess[top] < HOLE_HANDLE_OUT_M:
        return None
    bearing = np.radians((top + 0.5) * HOLE_SECTOR_DEG)
    off = np.abs((np.arctan2(rel[:, 1], rel[:, 0]) - bearing + np.pi) % (2 * np.pi) - np.pi)
    handle = (off < np.radians(HOLE_HANDLE_HALF_DEG)) & (reach > baseline[sector] + HOLE_HANDLE_OUT_M)
    if handle.sum() < 10:
        return None
    out = rel[handle].mean(0)
    out /= np.linalg.norm(out)
    across = np.array([-out[1], out[0]])
    body_reach = float(baseline[top])
    rho, side, z = rel @ out, np.abs(rel @ across), B[:, 2]
    view = (side < HOLE_HANDLE_SIDE_M) & (rho > body_reach - 0.01)
    rho_c = 0.5 * (body_reach + np.percentile(reach[handle], 95) - HOLE_THICKNESS_M)
    z_c = 0.5 * (z[handle].min() + z[handle].max())
    height = reach_span = np.inf  # no gap seen: nothing says the hole is narrow
    for _ in range(2):
        z_c, height = _widest_gap(z[view & (np.abs(rho - rho_c) < HOLE_SLICE_M)], z_c)
        rho_c, reach_span = _widest_gap(rho[view & (np.abs(z - z_c) < HOLE_SLICE_M)], rho_c)
    return Hole(
        np.array([*(centre + rho_c * out), z_c]),
        np.array([across[0], across[1], 0.0]),
        float(min(height, reach_span)),
        np.array([*out, 0.0]),
    )


def _widest_gap(values: np.ndarray, otherwise: float) -> tuple[float, float]:
    """The middle and width of the widest gap between sorted `values`, or (`otherwise`, inf)
    where none is HOLE_MIN_GAP_M wide."""
    v = np.sort(values)
    if len(v) < 2:
        return otherwise, np.inf
    k = int(np.argmax(np.diff(v)))
    return (float(0.5 * (v[k] + v[k + 1])), float(v[k + 1] - v[k])) if v[k + 1] - v[k] >= HOLE_MIN_GAP_M else (otherwise, np.inf)


SEAT_CLEAR_M = 0.004  # a squared B this far from all of A but the peg does not touch it
SEAT_SLIDE_STEP_M = 0.005
SEAT_SLIDE_M = 0.04  # the most a squared B is slid out along its peg to clear the rest of A
SEAT_TIP_MARGIN_M = 0.012  # and its hole's centre stays this far inside the peg's tip
# a hole is taken not to fit a peg only when the peg is thicker than the hole is wide by this
# much: both are measured from partial clouds, and on 100 of rndf's own racks (where every hole
# fits) a margin of 0 refused 4 mugs that hang, 3 mm still 1 (a 14 mm hole seen on a 21 mm peg)
SEAT_FIT_MARGIN_M = 0.008
# a line this near vertical is more likely a rack's post than a peg a mug hangs on: no seat on
# it counts towards the verdict that no hang fits
SEAT_POST_TILT_DEG = 30.0


class Seat(NamedTuple):
    """A hang squared onto its peg (`squared_on_peg`)."""

    T_B: np.ndarray  # (4, 4) B's motion, its handle hole on the peg
    axis: np.ndarray  # (3,) the peg's axis, pointing away from A's middle
    clear: bool  # B's points stay SEAT_CLEAR_M from all of A but the peg
    fits: bool  # the hole, as seen, is not narrower than the peg is thick (`SEAT_FIT_MARGIN_M`)
    peg_radius: float  # m, as measured


def squared_on_peg(T_B: np.ndarray, A: np.ndarray, B: np.ndarray, hole: Hole | None) -> Seat | None:
    """T_B turned and moved so that B's handle hole faces along the peg it is on, its centre on
    the peg's axis: the least turn, about the hole's centre, that brings the hole's
    axis along the peg's, then the move across the peg; then, where B's points would meet A's
    off the peg (a mug's body, square to a peg near its root, against the post), slid out along
    the peg in SEAT_SLIDE_STEP_M steps until clear (at most SEAT_SLIDE_M, the hole kept on the
    peg; `Seat.clear` says whether it came clear). `B`: B's cloud where T_B takes it from, `hole`
    its `handle_hole`. None when B has no handle found or its hole is by no peg of A."""
    if hole is None:
        return None
    centre = transform_points(T_B, hole.centre[None])[0]
    peg = peg_line(A, centre[None])
    if peg is None:
        return None
    point, axis, radius = peg
    fits = 2 * radius < hole.span + SEAT_FIT_MARGIN_M
    normal = T_B[:3, :3] @ hole.axis
    normal = normal if normal @ axis >= 0 else -normal  # a hole goes through both ways
    turn_axis = np.cross(normal, axis)
    angle = np.arctan2(np.linalg.norm(turn_axis), normal @ axis)
    turn = np.eye(4)
    if angle > 1e-9:
        turn[:3, :3] = Rotation.from_rotvec(turn_axis / np.linalg.norm(turn_axis) * angle).as_matrix()
    on_axis = point + ((centre - point) @ axis) * axis
    turn[:3, 3] = on_axis - turn[:3, :3] @ centre
    squared = turn @ T_B
    along = (A - point) @ axis
    on_peg = _radial(A, point, axis) < radius + PEG_REFIT_MARGIN_M
    if on_peg.all():
        return Seat(squared, axis, True, fits, radius)
    rest = cKDTree(A[~on_peg])
    placed = transform_points(squared, B)
    room = along[on_peg].max() - SEAT_TIP_MARGIN_M - (on_axis - point) @ axis  # to the tip, for the hole
    for slide in np.arange(0.0, min(SEAT_SLIDE_M, room) + 1e-9, SEAT_SLIDE_STEP_M):
        if rest.query(placed + slide * axis, distance_upper_bound=SEAT_CLEAR_M)[0].min() >= SEAT_CLEAR_M:
            squared[:3, 3] += slide * axis
            return Seat(squared, axis, True, fits, radius)
    return Seat(squared, axis, False, fits, radius)


PEG_MATCH_DEG = 20.0  # a seat is on a peg `pegs_of` found when its line is this near in angle
PEG_MATCH_M = 0.01  # and its hole's centre this near the peg's axis
# a hang whose B comes this near A's lowest point (the table under a rack, or its base) is ranked
# after those that hang free: on the paper's racks the lower of two pegs let mugs touch the table
HANG_ABOVE_FOOT_M = 0.01


def _on_found_peg(seat: Seat, hole: Hole, pegs: list[RackPeg]) -> bool:
    centre = transform_points(seat.T_B, hole.centre[None])[0]
    return any(
        abs(seat.axis @ p.axis) > np.cos(np.radians(PEG_MATCH_DEG)) and _radial(centre[None], p.middle, p.axis)[0] < PEG_MATCH_M
        for p in pegs
    )


def seats_on_pegs(candidates: np.ndarray, A: np.ndarray, B: np.ndarray, hole: Hole) -> tuple[list[Seat | None], np.ndarray]:
    """Each of `candidates` (K, 4, 4) squared onto the peg its hole is by (`squared_on_peg`), and
    each one's rank (lower first): 4 x (0 on a peg of A's `pegs_of` found, 1 on a line none of
    them matches: the post, or a peg `pegs_of` missed; 2 not seated) + 2 x (0 when B is clear of
    the rest of A and HANG_ABOVE_FOOT_M above A's lowest point, else 1) + (1 when hung anew).
    A candidate by no found peg is hung anew (`hung_on`) on the found peg, and way along it,
    whose hang is clear and above A's foot, the nearest of those to its hole: on racks other
    than rndf's own the rack model put the hole 7-20 cm from every peg (docs/DESIGN.md "Solver")."""
    up, pegs = pegs_of(A)
    foot = float((A @ up).min())

    def well(seat: Seat) -> bool:
        return seat.clear and float((transform_points(seat.T_B, B) @ up).min()) >= foot + HANG_ABOVE_FOOT_M

    # (peg, its hang, whether that hangs well) for each found peg and way along it: made once,
    # and only once a candidate needs it (on our racks every candidate is by a found peg)
    hangs: list[tuple[RackPeg, Seat, bool]] | None = None
    seats: list[Seat | None] = []
    ranks = []
    for T in candidates:
        seat = squared_on_peg(T, A, B, hole)
        if seat is not None and (not pegs or _on_found_peg(seat, hole, pegs)):
            seats.append(seat)
            ranks.append(2 * (not well(seat)))
            continue
        if hangs is None:
            made = ((p, squared_on_peg(hung_on(p, up, hole, way), A, B, hole)) for p in pegs for way in (1.0, -1.0))
            hangs = [(p, hung, well(hung)) for p, hung in made if hung is not None]
        if hangs:
            centre = transform_points(T, hole.centre[None])[0]
            _, hung, hangs_well = min(hangs, key=lambda h: (not h[2], float(np.linalg.norm(centre - h[0].middle))))
            seats.append(hung)
            ranks.append(2 * (not hangs_well) + 1)
        else:
            seats.append(seat)
            ranks.append(8 if seat is None else 4 + 2 * (not well(seat)))
    return seats, np.array(ranks)

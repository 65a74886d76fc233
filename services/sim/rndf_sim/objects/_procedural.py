"""Procedural object categories built with manifold3d (exact booleans, always watertight).

Every builder takes a seeded numpy Generator and returns the solid in its canonical frame
(base centre at the origin, +z up) together with named keypoints and axes. The variety comes
from random smooth profiles (straight, tapered, bulging, flared, with or without a foot),
handles swept along random Bezier curves with elliptical sections, racks with 1-3 pegs of
random length/height/elevation, and a random smooth warp plus anisotropic scaling on top.
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Callable
from dataclasses import dataclass, field

import manifold3d as mf
import numpy as np

SEGMENTS = 48


@dataclass
class Solid:
    manifold: mf.Manifold
    keypoints: dict[str, np.ndarray] = field(default_factory=dict)
    # directions are stored as (base point, tip point) pairs so the warp moves them correctly
    axes: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    # convex pieces whose union is the solid, for a category whose collisions need its exact shape
    # (a handle's hole, a peg's thickness: a VHACD decomposition of the whole shrank mugs' holes by
    # about 3 mm a side and thickened pegs by 0.7 mm); empty: the mesh is decomposed by VHACD
    convex_parts: list[mf.Manifold] = field(default_factory=list)


def _smooth_noise(rng: np.random.Generator, s: np.ndarray, amplitude: float, knots: int = 5) -> np.ndarray:
    """A random smooth function of s in [0, 1] (cosine-interpolated knots), zero mean-ish."""
    values = rng.uniform(-amplitude, amplitude, knots)
    grid = np.linspace(0.0, 1.0, knots)
    idx = np.clip(np.searchsorted(grid, s, side="right") - 1, 0, knots - 2)
    local = (s - grid[idx]) / (grid[idx + 1] - grid[idx])
    weight = 0.5 - 0.5 * np.cos(np.pi * local)
    return values[idx] * (1 - weight) + values[idx + 1] * weight


def _profile_shape(rng: np.random.Generator, s: np.ndarray) -> np.ndarray:
    """Relative radius along a revolved body: one of straight/tapered/bulging/flared plus noise."""
    family = rng.choice(["straight", "tapered", "bulging", "flared"])
    shape = np.ones_like(s)
    if family == "tapered":
        shape += rng.uniform(-0.25, 0.25) * (s - 0.5)
    elif family == "bulging":
        shape += rng.uniform(0.05, 0.18) * np.sin(np.pi * s)
    elif family == "flared":
        shape += rng.uniform(0.08, 0.25) * np.clip(s - 0.6, 0.0, None) ** 2 / 0.16
    return shape + _smooth_noise(rng, s, 0.03)


def _revolve(contour: np.ndarray) -> mf.Manifold:
    """Revolve a CCW (radius, height) contour about +z."""
    return mf.Manifold.revolve(mf.CrossSection([contour]), SEGMENTS)


def _hollow_contour(outer_r: np.ndarray, z: np.ndarray, wall: float, floor: float) -> np.ndarray:
    """A cup-like cross-section: outer wall up, rim, inner wall down to a floor."""
    inner_mask = z >= floor
    inner_r = np.maximum(outer_r[inner_mask] - wall, 1e-3)
    inner_z = z[inner_mask]
    pts = [[0.0, 0.0]]
    pts += list(zip(outer_r, z, strict=True))
    pts += list(zip(inner_r[::-1], inner_z[::-1], strict=True))
    pts += [[0.0, inner_z[0]]]
    return np.asarray(pts, dtype=float)


def _with_foot(rng: np.random.Generator, r: np.ndarray, z: np.ndarray, height: float) -> np.ndarray:
    """Optionally inset the lowest part of the profile (a foot ring)."""
    if rng.random() < 0.5:
        return r
    foot_h = rng.uniform(0.04, 0.1) * height
    inset = rng.uniform(0.05, 0.15)
    return np.where(z < foot_h, r * (1 - inset), r)


def _bezier(p: np.ndarray, n: int) -> np.ndarray:
    t = np.linspace(0, 1, n)[:, None]
    return (1 - t) ** 3 * p[0] + 3 * (1 - t) ** 2 * t * p[1] + 3 * (1 - t) * t**2 * p[2] + t**3 * p[3]


def _tube_links(path: np.ndarray, radii: tuple[float, float, float]) -> list[mf.Manifold]:
    """A swept tube's convex links: hulls of consecutive spheroids along the path (elliptical section)."""
    blob = mf.Manifold.sphere(1.0, 16).scale(radii)
    return [
        mf.Manifold.hull(mf.Manifold.batch_boolean([blob.translate(a), blob.translate(b)], mf.OpType.Add))
        for a, b in itertools.pairwise(path)
    ]


def _tube(path: np.ndarray, radii: tuple[float, float, float]) -> mf.Manifold:
    return mf.Manifold.batch_boolean(_tube_links(path, radii), mf.OpType.Add)


# Pieces this small stay convex to a fraction of a millimetre after the warp (it bends a 12 cm peg
# by up to 5 mm), and the hull of a piece of a curved wall fills it only on its concave side, by
# the sagitta (under 1 mm for the smallest mug's 3.2 cm radius)
CONVEX_PIECE_M = 0.015
# A hollow body (a mug's, a bowl's, a box's) is cut into sectors about its axis and height bands
# instead: its outside stays exact (a hole's body side, a rim) and its inside is filled by the
# sagitta, 0.9 mm at 16 sectors for the widest mug. A bowl on a mug's rim touches 16 pieces, not
# the ~25 grid cells there, and its physics is that much cheaper (docs/DESIGN.md "Objects and
# clouds"). A solid one (a bottle's) needs no sectors: each band of it is convex but for its
# profile's curve within the band
BODY_SECTORS = 16
BODY_BAND_M = 0.025
PIECES_VERSION = 5  # names the pieces' collision cache: bump it when the cutting changes


def _pieces(solid: mf.Manifold, cutters: list[mf.Manifold]) -> list[mf.Manifold]:
    """The non-empty pieces of `solid` inside each of `cutters`."""
    pieces = (solid ^ cutter for cutter in cutters)
    return [piece for piece in pieces if not piece.is_empty()]


def _cells(solid: mf.Manifold) -> list[mf.Manifold]:
    """`solid` cut into the non-empty pieces of a grid of CONVEX_PIECE_M cubes."""
    lo, hi = np.asarray(solid.bounding_box()).reshape(2, 3)
    cube = mf.Manifold.cube([CONVEX_PIECE_M] * 3)
    corners = itertools.product(*(np.arange(a, b, CONVEX_PIECE_M) for a, b in zip(lo, hi, strict=True)))
    return _pieces(solid, [cube.translate(list(corner)) for corner in corners])


def _sectors(body: mf.Manifold, floor: float, sectors: int = BODY_SECTORS, band: float = BODY_BAND_M) -> list[mf.Manifold]:
    """A body about +z cut into `sectors` wedges (1: whole) and, in each, its floor (z < `floor`:
    a wedge of floor and wall together would be L-shaped, and its hull would fill the cavity's
    corner) and bands about `band` tall above it."""
    lo, hi = np.asarray(body.bounding_box()).reshape(2, 3)
    reach = 2.0 * float(np.abs([lo[:2], hi[:2]]).max())
    edges = np.linspace(0.0, 2 * np.pi, sectors + 1)
    wedges = (
        [mf.CrossSection.square([2 * reach, 2 * reach], center=True)]
        if sectors == 1
        else [
            mf.CrossSection([[[0.0, 0.0], [reach * np.cos(a), reach * np.sin(a)], [reach * np.cos(b), reach * np.sin(b)]]])
            for a, b in itertools.pairwise(edges)
        ]
    )
    floor += 5e-4  # cut just over the floor's top face, not through it (a sliver of it spoilt the band's hull)
    bands = np.concatenate([[lo[2] - 1e-3], np.linspace(floor, hi[2] + 1e-3, max(2, round((hi[2] - floor) / band) + 1))])
    return _pieces(
        body, [mf.Manifold.extrude(w, top - bottom).translate([0, 0, bottom]) for w in wedges for bottom, top in itertools.pairwise(bands)]
    )


def mug(rng: np.random.Generator) -> Solid:
    height = rng.uniform(0.075, 0.12)
    radius = rng.uniform(0.032, 0.048)
    wall = rng.uniform(0.003, 0.006)
    floor = rng.uniform(0.005, 0.012)
    z = np.linspace(0.0, height, 24)
    outer = _with_foot(rng, radius * _profile_shape(rng, z / height), z, height)
    body = _revolve(_hollow_contour(outer, z, wall, floor))

    # handle: a Bezier from an upper to a lower attachment, bulging outwards; the hole must let a
    # peg (<= 7 mm radius) through, so its clear span is kept above about 2.4 cm x 1.8 cm
    z_top = rng.uniform(0.7, 0.9) * height
    z_bot = rng.uniform(0.12, 0.35) * height
    thick = rng.uniform(0.006, 0.011)
    width = rng.uniform(0.008, 0.016)
    reach = rng.uniform(0.026, 0.042)
    r_top, r_bot = np.interp([z_top, z_bot], z, outer)
    lift = rng.uniform(-0.2, 0.35) * (z_top - z_bot)
    ctrl = np.array(
        [
            [r_top - wall, 0, z_top],
            [r_top + reach * rng.uniform(0.9, 1.4), 0, z_top + lift],
            [r_bot + reach * rng.uniform(0.9, 1.4), 0, z_bot - 0.3 * lift],
            [r_bot - wall, 0, z_bot],
        ]
    )
    path = _bezier(ctrl, 14)
    handle_links = _tube_links(path, (thick / 2, width / 2, thick / 2))
    handle = mf.Manifold.batch_boolean(handle_links, mf.OpType.Add)
    solid = mf.Manifold.batch_boolean([body, handle], mf.OpType.Add)
    apex = path[np.argmax(path[:, 0])]
    z_mid = 0.5 * (z_top + z_bot)
    body_r_mid = float(np.interp(z_mid, z, outer))
    hole_centre = np.array([0.5 * (apex[0] - thick / 2 + body_r_mid), 0.0, z_mid])
    return Solid(
        solid,
        keypoints={
            "handle_centre": hole_centre,
            "rim_centre": np.array([0.0, 0.0, height]),
            "base_centre": np.zeros(3),
            "cavity_bottom": np.array([0.0, 0.0, floor]),
        },
        axes={"handle": (np.array([0.0, 0.0, z_mid]), hole_centre), "up": (np.zeros(3), np.array([0, 0, height]))},
        convex_parts=[*_sectors(body, float(z[z >= floor][0])), *handle_links],  # the cavity starts at the first z at or over `floor`
    )


def bowl(rng: np.random.Generator) -> Solid:
    radius = rng.uniform(0.06, 0.095)
    depth = rng.uniform(0.035, 0.07)
    wall = rng.uniform(0.003, 0.006)
    base_r = rng.uniform(0.35, 0.6) * radius
    power = rng.uniform(0.35, 0.9)
    z = np.linspace(0.0, depth, 28)
    s = z / depth
    outer = base_r + (radius - base_r) * s**power * (1 + _smooth_noise(rng, s, 0.03))
    outer = _with_foot(rng, outer, z, depth)
    floor = rng.uniform(0.004, 0.008)
    solid = _revolve(_hollow_contour(outer, z, wall, floor))
    return Solid(
        solid,
        # the cavity starts at the first z at or over `floor`; nothing goes into a bowl, so its
        # inside may be filled by 8 sectors' sagitta (7 mm at most) for fewer pieces
        convex_parts=_sectors(solid, float(z[z >= floor][0]), sectors=BODY_SECTORS // 2),
        keypoints={
            "rim_point": np.array([outer[-1], 0.0, depth]),
            "rim_centre": np.array([0.0, 0.0, depth]),
            "base_centre": np.zeros(3),
            "cavity_bottom": np.array([0.0, 0.0, floor]),
        },
        axes={"up": (np.zeros(3), np.array([0, 0, depth]))},
    )


def bottle(rng: np.random.Generator) -> Solid:
    """rndf's own bottles: round, with a neck."""
    radius = rng.uniform(0.026, 0.042)
    height = rng.uniform(0.15, 0.26)
    shoulder = rng.uniform(0.55, 0.78)
    neck_r = rng.uniform(0.009, 0.015)
    neck_len = rng.uniform(0.08, 0.16)
    return _bottle_solid(rng, radius, height, shoulder, neck_r, neck_len)


def _bottle_solid(
    rng: np.random.Generator, radius: float, height: float, shoulder: float, neck_r: float, neck_len: float, flatten: float = 1.0
) -> Solid:
    """A revolved bottle from drawn dimensions (its profile drawn here), squeezed to `flatten` of
    its width across (a shampoo bottle's flat sides)."""
    z = np.linspace(0.0, height, 40)
    s = z / height
    body = radius * _profile_shape(rng, np.clip(s / shoulder, 0, 1))
    blend = np.clip((s - shoulder) / max(1 - neck_len - shoulder, 0.05), 0, 1)
    blend = 0.5 - 0.5 * np.cos(np.pi * blend)
    r = body * (1 - blend) + neck_r * blend
    r = _with_foot(rng, r, z, height)
    contour = np.vstack([[0.0, 0.0], np.column_stack([r, z]), [0.0, height]])
    solid = _revolve(contour)
    if flatten != 1.0:
        solid = solid.scale([1.0, flatten, 1.0])
    return Solid(
        solid,
        # 1.5 cm bands: the hull of a band bridges the profile's curve at the neck (a grasp's place)
        convex_parts=_sectors(solid, 0.0, sectors=1, band=CONVEX_PIECE_M),
        keypoints={
            "base_centre": np.zeros(3),
            "cap_centre": np.array([0.0, 0.0, height]),
            "shoulder_point": np.array([float(np.interp(shoulder * height, z, r)), 0.0, shoulder * height]),
        },
        axes={"up": (np.zeros(3), np.array([0, 0, height]))},
    )


def flat_bottle(rng: np.random.Generator) -> Solid:
    """A shampoo-like bottle: wide, its sides flattened to 40-70 % of its width, a short neck or none."""
    radius = rng.uniform(0.03, 0.05)
    height = rng.uniform(0.14, 0.26)
    shoulder = rng.uniform(0.7, 0.88)
    neck_r = rng.uniform(0.01, 0.018)
    return _bottle_solid(rng, radius, height, shoulder, neck_r, rng.uniform(0.02, 0.08), flatten=rng.uniform(0.4, 0.7))


def neckless_bottle(rng: np.random.Generator) -> Solid:
    """A jar or can: round, the top barely narrower than the body."""
    radius = rng.uniform(0.025, 0.045)
    return _bottle_solid(rng, radius, rng.uniform(0.08, 0.2), rng.uniform(0.8, 0.92), radius * rng.uniform(0.7, 0.95), 0.02)


@dataclass(frozen=True)
class Peg:
    """A straight peg of `radius` from `root` (on the post's axis or its surface) along unit `direction`."""

    root: np.ndarray
    direction: np.ndarray
    length: float
    radius: float


def _rack_solid(post_h: float, post_r: float, pegs: list[Peg], base: mf.Manifold | None = None, square_post: bool = False) -> Solid:
    """A rack from drawn dimensions: an optional base, a round or square-section post, straight pegs."""
    post = (
        mf.Manifold.cube([2 * post_r, 2 * post_r, post_h], center=True).translate([0, 0, post_h / 2])
        if square_post
        else mf.Manifold.cylinder(post_h, post_r, circular_segments=24)
    )
    parts = [post] if base is None else [base, post]
    convex_parts = [piece for part in parts for piece in _cells(part)]
    keypoints: dict[str, np.ndarray] = {"base_centre": np.zeros(3), "post_top": np.array([0, 0, post_h])}
    axes: dict[str, tuple[np.ndarray, np.ndarray]] = {"up": (np.zeros(3), np.array([0, 0, post_h]))}
    for k, peg in enumerate(pegs):
        tip = peg.root + peg.length * peg.direction
        radii = (peg.radius, peg.radius, peg.radius)
        parts.append(_tube(np.linspace(peg.root, tip, 2), radii))
        convex_parts += _tube_links(np.linspace(peg.root, tip, int(np.ceil(peg.length / CONVEX_PIECE_M)) + 1), radii)
        keypoints[f"peg{k}_tip"] = tip
        keypoints[f"peg{k}_mid"] = peg.root + 0.6 * peg.length * peg.direction
        axes[f"peg{k}"] = (peg.root, tip)
    return Solid(mf.Manifold.batch_boolean(parts, mf.OpType.Add), keypoints=keypoints, axes=axes, convex_parts=convex_parts)


def _direction(elevation: float, yaw: float) -> np.ndarray:
    """The unit vector `elevation` radians above horizontal, `yaw` about +z."""
    return np.array([np.cos(elevation) * np.cos(yaw), np.cos(elevation) * np.sin(yaw), np.sin(elevation)])


def _plate(rng: np.random.Generator, disc_radius: tuple[float, float], square_side: tuple[float, float], thickness: float) -> mf.Manifold:
    """A round or square base plate of `thickness`, centred under the post."""
    if rng.random() < 0.5:
        return mf.Manifold.cylinder(thickness, rng.uniform(*disc_radius), circular_segments=SEGMENTS)
    side = rng.uniform(*square_side)
    return mf.Manifold.cube([side, side * rng.uniform(0.8, 1.2), thickness], center=True).translate([0, 0, thickness / 2])


def rack(rng: np.random.Generator) -> Solid:
    """rndf's own racks: a thin post on a base, 1-3 thin pegs rooted high, 15-40 deg above horizontal."""
    base_h = rng.uniform(0.01, 0.02)
    post_h = rng.uniform(0.2, 0.3)
    post_r = rng.uniform(0.008, 0.014)
    base = _plate(rng, (0.06, 0.09), (0.12, 0.17), base_h)
    n_pegs = int(rng.integers(1, 4))
    azimuths = [0.0] + list(rng.uniform(0.6, 1.4, n_pegs - 1) * np.pi * np.array([1, -1])[: n_pegs - 1])
    pegs = []
    for azimuth in azimuths:
        length = rng.uniform(0.08, 0.12)
        radius = rng.uniform(0.004, 0.007)
        elevation = np.deg2rad(rng.uniform(15, 40))
        root = np.array([0.0, 0.0, rng.uniform(0.55, 0.85) * post_h])
        pegs.append(Peg(root, _direction(elevation, azimuth), length, radius))
    return _rack_solid(post_h, post_r, pegs, base)


@dataclass(frozen=True)
class PaperRackRanges:
    """The R-NDF paper's synthetic-rack ranges (its `syn_rack_cfg`); lengths in metres, angles in degrees."""

    tilt: tuple[float, float]  # peg from vertical
    yaw: tuple[float, float]
    root: tuple[float, float]  # peg root along the post, fraction of its height
    pegs: tuple[int, int]
    base_probability: float  # a thin disc or square base, else the bare post
    post_r: tuple[float, float] = (0.0125, 0.025)
    post_h: tuple[float, float] = (0.2, 0.3)
    peg_r: tuple[float, float] = (0.00575, 0.0125)
    peg_len: tuple[float, float] = (0.1, 0.15)


PAPER_RACKS: dict[str, PaperRackRanges] = {
    "easy": PaperRackRanges(tilt=(40, 50), yaw=(0, 0), root=(0.5, 0.6), pegs=(1, 1), base_probability=0.0),
    "medium": PaperRackRanges(tilt=(25, 70), yaw=(0, 180), root=(0.25, 0.75), pegs=(2, 2), base_probability=0.5),
    "hard": PaperRackRanges(tilt=(15, 90), yaw=(0, 360), root=(0.1, 0.9), pegs=(1, 3), base_probability=0.5),
}


def paper_rack(rng: np.random.Generator, ranges: PaperRackRanges) -> Solid:
    """A rack from the paper's ranges: each peg starts on the post's axis and rises outward."""
    post_h = rng.uniform(*ranges.post_h)
    post_r = rng.uniform(*ranges.post_r)
    base = _plate(rng, (0.05, 0.09), (0.07, 0.1), rng.uniform(0.001, 0.004)) if rng.random() < ranges.base_probability else None
    pegs = [
        Peg(
            np.array([0.0, 0.0, rng.uniform(*ranges.root) * post_h]),
            _direction(np.deg2rad(90 - rng.uniform(*ranges.tilt)), np.deg2rad(rng.uniform(*ranges.yaw))),
            rng.uniform(*ranges.peg_len),
            rng.uniform(*ranges.peg_r),
        )
        for _ in range(int(rng.integers(ranges.pegs[0], ranges.pegs[1] + 1)))
    ]
    return _rack_solid(post_h, post_r, pegs, base)


def real_rack(rng: np.random.Generator) -> Solid:
    """What shop racks look like: posts up to 0.4 m (round or square-section) on a round or square
    base, either one or two pegs or a mug tree (3-6 pegs around the post at two or three heights)."""
    post_h = rng.uniform(0.25, 0.4)
    square_post = rng.random() < 0.4
    post_r = rng.uniform(0.008, 0.025)
    base = _plate(rng, (0.06, 0.1), (0.1, 0.18), rng.uniform(0.005, 0.02))
    tree = rng.random() < 0.5
    n_pegs = int(rng.integers(3, 7)) if tree else int(rng.integers(1, 3))
    yaw0 = rng.uniform(0, 2 * np.pi)
    levels = rng.uniform(0.45, 0.9, int(rng.integers(2, 4)) if tree else 1) * post_h
    pegs = []
    for k in range(n_pegs):
        yaw = yaw0 + 2 * np.pi * k / n_pegs + rng.uniform(-0.2, 0.2)
        # a tree's pegs leave the post's surface; the post's own radius is then no part of the peg
        root = np.array([post_r * np.cos(yaw), post_r * np.sin(yaw), levels[k % len(levels)]])
        pegs.append(Peg(root, _direction(np.deg2rad(90 - rng.uniform(35, 75)), yaw), rng.uniform(0.06, 0.14), rng.uniform(0.004, 0.012)))
    return _rack_solid(post_h, post_r, pegs, base, square_post)


def container(rng: np.random.Generator) -> Solid:
    """rndf's own containers: open-top boxes 13-22 cm wide, 6-12 cm tall."""
    width = rng.uniform(0.13, 0.22)
    depth = rng.uniform(0.12, 0.2)
    height = rng.uniform(0.06, 0.12)
    wall = rng.uniform(0.004, 0.008)
    corner = rng.uniform(0.0, 0.025)
    return _box_solid(width, depth, height, wall, corner)


def _box_solid(
    width: float, depth: float, height: float, wall: float, corner: float, dividers: tuple[float, ...] = (), round_: bool = False
) -> Solid:
    """An open-top box (or, `round_`, a cylinder) with walls of `wall`, optionally cut into
    compartments by walls across its width at the x positions `dividers`; its floor centre is the middle of the
    widest compartment (the one a bottle goes into)."""
    if round_:
        outline = mf.CrossSection.circle(width / 2, SEGMENTS)
    elif corner > 0.003:
        outline = mf.CrossSection.square([width - 2 * corner, depth - 2 * corner], center=True).offset(
            corner, mf.JoinType.Round, circular_segments=16
        )
    else:
        outline = mf.CrossSection.square([width, depth], center=True)
    outer = mf.Manifold.extrude(outline, height)
    cavity = mf.Manifold.extrude(outline.offset(-wall, mf.JoinType.Round, circular_segments=16), height)
    solid = outer - cavity.translate([0, 0, wall])
    floor_x = 0.0
    cuts = np.sort(np.asarray(dividers, float))
    if len(cuts):
        solid = mf.Manifold.batch_boolean(
            [solid, *(mf.Manifold.cube([wall, depth - wall, height * 0.8], center=True).translate([x, 0, height * 0.4]) for x in cuts)],
            mf.OpType.Add,
        )
        edges = np.concatenate([[-width / 2 + wall], cuts, [width / 2 - wall]])
        k = int(np.argmax(np.diff(edges)))
        floor_x = 0.5 * (edges[k] + edges[k + 1])
    return Solid(
        solid,
        # a straight run of wall is convex in any wedge and its walls are upright, so one band of
        # them (a round corner's inside is filled by up to 7 mm; a bottle stands in the middle);
        # a divider is a piece of its own
        convex_parts=_sectors(solid, wall, band=height)
        if not dividers
        else [
            *_sectors(outer - cavity.translate([0, 0, wall]), wall, band=height),
            *(mf.Manifold.cube([wall, depth - wall, height * 0.8], center=True).translate([x, 0, height * 0.4]) for x in cuts),
        ],
        keypoints={
            "base_centre": np.zeros(3),
            "floor_centre": np.array([floor_x, 0.0, wall]),
            "rim_centre": np.array([0.0, 0.0, height]),
            "rim_point": np.array([width / 2, 0.0, height]),
        },
        axes={"up": (np.zeros(3), np.array([0, 0, height]))},
    )


def pen_holder(rng: np.random.Generator) -> Solid:
    """Tall and narrow, round or square: 7-10 cm across, 9-14 cm tall."""
    width = rng.uniform(0.07, 0.1)
    return _box_solid(
        width, width * rng.uniform(0.9, 1.1), rng.uniform(0.09, 0.14), rng.uniform(0.003, 0.005), 0.01, round_=rng.random() < 0.5
    )


def tray(rng: np.random.Generator) -> Solid:
    """Shallow and wide: 20-35 cm by 15-28 cm, 3-6 cm tall."""
    return _box_solid(
        rng.uniform(0.2, 0.35), rng.uniform(0.15, 0.28), rng.uniform(0.03, 0.06), rng.uniform(0.003, 0.006), rng.uniform(0.0, 0.03)
    )


def tote(rng: np.random.Generator) -> Solid:
    """A storage tote or basket: 25-35 cm by 18-28 cm, 12-20 cm tall, round a third of the time."""
    width = rng.uniform(0.25, 0.35)
    return _box_solid(
        width,
        rng.uniform(0.18, 0.28),
        rng.uniform(0.12, 0.2),
        rng.uniform(0.004, 0.008),
        rng.uniform(0.01, 0.04),
        round_=rng.random() < 0.33,
    )


def compartment_box(rng: np.random.Generator) -> Solid:
    """A box with 1-3 dividers across it (an organiser tray): 16-30 cm, 5-12 cm tall."""
    width = rng.uniform(0.16, 0.3)
    dividers = tuple(rng.uniform(-0.35, 0.35, int(rng.integers(1, 4))) * width)
    return _box_solid(width, rng.uniform(0.12, 0.22), rng.uniform(0.05, 0.12), rng.uniform(0.003, 0.006), rng.uniform(0.0, 0.02), dividers)


BUILDERS = {"mug": mug, "bowl": bowl, "bottle": bottle, "rack": rack, "container": container}
# Other families of a category, by name: `make_object(category, id, family=...)`. A category's own
# builder above is its family "ours"; "wide" (objects/__init__) mixes all of a category's families
FAMILIES: dict[str, dict[str, Callable[[np.random.Generator], Solid]]] = {
    "rack": {
        **{f"paper:{level}": functools.partial(paper_rack, ranges=ranges) for level, ranges in PAPER_RACKS.items()},
        "real": real_rack,
    },
    "container": {"pen_holder": pen_holder, "tray": tray, "tote": tote, "compartments": compartment_box},
    "bottle": {"flat": flat_bottle, "neckless": neckless_bottle},
}


def random_warp(rng: np.random.Generator, size: float):
    """A smooth, small, invertible deformation plus anisotropic scaling (keeps the mesh valid:
    the displacement gradient stays well below 1, so no face folds over)."""
    scale = rng.uniform(0.9, 1.1, 3)
    scale[:2] = scale[:2] / np.sqrt(scale[0] * scale[1]) * rng.uniform(0.95, 1.05)
    amplitude = rng.uniform(0.0, 0.025) * size
    freq = rng.uniform(0.6, 1.6, (3, 3)) * np.pi / size
    phase = rng.uniform(0, 2 * np.pi, 3)

    def warp(p: np.ndarray) -> np.ndarray:
        p = np.asarray(p, dtype=float)
        displacement = amplitude * np.sin(p @ freq.T + phase)
        # keep z=0 on the table: only bend sideways near the base
        displacement[..., 2] *= np.clip(p[..., 2] / size, 0, 1)
        return (p + displacement) * scale

    return warp

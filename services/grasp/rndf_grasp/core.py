"""Antipodal grasp proposals on a point cloud (open3d normals, numpy geometry; no Zenoh).

A grasp pose is the Panda's tool-centre frame between the fingertips: z is the approach
direction, y the closing direction, the origin midway between the contacts. Candidates are point
pairs whose joining line lies inside both contacts' friction cones; each is given the approach
closest to straight down that is perpendicular to the closing line, and that approach turned
about the closing line by a few tilts (so a grasp exists for a place that needs the hand to
come from the side, e.g. hanging a mug by its handle). Each is rejected if the fingers or the
palm would hit the object's other points or the obstacles (A), if the hand (its whole collision
mesh) would meet the table, if the arm cannot reach it (its wrist too, at the grasp and above
it), or (given the places B is bound for) if the hand would hit the obstacles at every one of
them (unless that leaves none). The hand is checked open to the grasp's width (the contacts'
span and a clearance each side: what it opens to for its way in) over the whole straight
approach, not only where it closes. Survivors are ranked by antipodality, nearness to the
centroid, how vertical the approach is, and the lever gravity has on B about the grasp on the
lift and at the first place the hand clears there (`GraspCore._lever`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import open3d as o3d
from scipy.spatial import ConvexHull

from rndf_grasp.config import MAX_OPENING_M, GraspConfig
from rndf_protocol.errors import InvalidArgument, NotFound
from rndf_protocol.messages import Grasp, GraspReply, GraspRequest, Pose, transform_points

FINGER_HALF = np.array([0.011, 0.0045, 0.02])  # a finger pad's half extents in the TCP frame (x, y, z)
PALM_HALF = np.array([0.03, 0.11, 0.015])
# how far the fingertips reach past the tool centre along the approach (the URDF's finger
# meshes): the finger boxes reach 7.6 mm farther, which is kept against B's points, but taken
# against the table it left a 3 cm shallow bowl no grasp from above (only tilted ones, whose
# hand then met the table)
FINGERTIP_PAST_TCP_M = 0.0074
# the Panda's wrist point, WRIST_BEHIND_TCP_M back along the approach from the TCP (the flange
# and the hand), and its shoulder (joint 2) above the base
WRIST_BEHIND_TCP_M = 0.21
SHOULDER_HEIGHT_M = 0.333
# the vertices of the Panda hand's collision mesh's convex hull (the URDF's, without the
# fingers) in the TCP frame, 10.5 cm past the hand's: tested against the table whole, since a
# grasp tilted 45-70 deg low on a shallow bowl had its fingertips clear and the hand 2 cm into
# the table (its bounding box, 20 cm long across the fingers, ruled out grasps that were clear)
HAND_MESH = Path(__file__).parent / "hand" / "hand.obj"
HAND_TCP_Z_M = 0.105
_hand = np.array([line.split()[1:4] for line in HAND_MESH.read_text().splitlines() if line.startswith("v ")], float)
HAND_HULL = _hand[ConvexHull(_hand).vertices] - [0.0, 0.0, HAND_TCP_Z_M]


def _corners(ranges: np.ndarray) -> np.ndarray:
    """(8, 3) corners of the box given by its (3, 2) coordinate ranges."""
    return np.array(np.meshgrid(*ranges, indexing="ij")).reshape(3, -1).T


def _normals(points: np.ndarray) -> np.ndarray:
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.012, max_nn=30))
    return np.asarray(pcd.normals)


def _hand_hits(points: np.ndarray, frames: np.ndarray, centres: np.ndarray, halves: np.ndarray) -> np.ndarray:
    """(F,) whether any of `points` (N, 3) lies in any of the hand's boxes (centres, half extents
    (K, 3) in the hand frame) at each of `frames` (F, 4, 4). The frames are one contact pair's
    approaches, turned about its closing line: they share their origin and y axis, so a point
    in a box lies within the boxes' reach along y and around it in every frame, and only those
    points are transformed (a request tests thousands of hands against 4-17 k points)."""
    if not len(points) or not len(frames):
        return np.zeros(len(frames), bool)
    d = points - frames[0, :3, 3]
    along = d @ frames[0, :3, 1]
    reach_y = float(np.max(np.abs(centres[:, 1]) + halves[:, 1]))
    reach_r2 = float(np.max((np.abs(centres[:, 0]) + halves[:, 0]) ** 2 + (np.abs(centres[:, 2]) + halves[:, 2]) ** 2))
    near = (np.abs(along) <= reach_y * (1 + 1e-9)) & (np.einsum("ij,ij->i", d, d) - along**2 <= reach_r2 * (1 + 1e-9))
    d, along = d[near], along[near]
    hit = np.zeros(len(frames), bool)
    for centre, half in zip(centres, halves, strict=True):
        # a point's y in every frame is its coordinate along the shared closing line
        inside = d[np.abs(along - centre[1]) < half[1]]
        if len(inside):
            x, z = inside @ frames[:, :3, 0].T, inside @ frames[:, :3, 2].T  # (M, F)
            hit |= ((np.abs(x - centre[0]) < half[0]) & (np.abs(z - centre[2]) < half[2])).any(axis=0)
    return hit


class GraspCore:
    def __init__(self, cfg: GraspConfig = GraspConfig()) -> None:
        self.cfg = cfg

    def _frame(self, p1: np.ndarray, p2: np.ndarray, tilt_deg: float = 0.0) -> np.ndarray:
        close = p2 - p1
        close /= np.linalg.norm(close)
        down = np.array([0.0, 0.0, -1.0])
        approach = down - (down @ close) * close
        if np.linalg.norm(approach) < 0.3:  # closing nearly vertical: approach from the side
            side = np.cross(close, [0.0, 0.0, 1.0])
            approach = side if np.linalg.norm(side) > 1e-3 else np.cross(close, [1.0, 0.0, 0.0])  # exactly vertical: any side
        approach /= np.linalg.norm(approach)
        tilt = np.deg2rad(tilt_deg)  # about the closing line, which stays perpendicular to it
        approach = np.cos(tilt) * approach + np.sin(tilt) * np.cross(close, approach)
        T = np.eye(4)
        T[:3, :3] = np.column_stack([np.cross(close, approach), close, approach])
        T[:3, 3] = (p1 + p2) / 2
        return T

    def _hand_boxes(self, width: float, swept_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """The fingers (open to `width`) and the palm as boxes: centres and half extents (3, 3);
        with `swept_m`, each box stretched back along the approach by that much (the volume the
        hand sweeps on its straight way in)."""
        half = width / 2 + FINGER_HALF[1]
        fingers = [[0.0, s * half, -FINGER_HALF[2] + self.cfg.finger_depth * 0.5] for s in (-1, 1)]
        palm = [0.0, 0.0, -self.cfg.finger_depth - PALM_HALF[2]]
        centres, halves = np.array([*fingers, palm]), np.array([FINGER_HALF, FINGER_HALF, PALM_HALF])
        centres[:, 2] -= swept_m / 2
        halves[:, 2] += swept_m / 2
        return centres, halves

    @staticmethod
    def _lever(centre: np.ndarray, T: np.ndarray, place: np.ndarray | None) -> float:
        """How far (m) gravity's line through B's centre passes from the grasp at `T`, on the lift
        (B as it stands) or, worse, at `place` (B moved there with the hand): the arm of the
        torque that turns B in the fingers. Held by its rim, a mug turned to hang has its whole
        weight 5-6 cm from the fingers and turned 10-36 deg in them on the carry; held across
        its body it moved under 1.5 mm."""
        down = np.array([0.0, 0.0, -1.0])
        arm = centre - T[:3, 3]
        lift = np.linalg.norm(np.cross(arm, down))
        if place is None:
            return float(lift)
        return float(max(lift, np.linalg.norm(np.cross(arm, place[:3, :3].T @ down))))

    def _clear_way_in(self, frames: np.ndarray, span: float, others: np.ndarray, obstacles: np.ndarray) -> tuple[np.ndarray, float]:
        """The approaches of one contact pair (`frames`, contacts `span` apart) whose open hand
        keeps clear of B's other points, the obstacles and the table all along its way in, at
        the widest of the configured clearances a side that leaves any; and that opening."""
        for clearance in self.cfg.clearances_m:
            opening = min(span + 2 * clearance, MAX_OPENING_M)
            way_in = self._hand_boxes(opening, self.cfg.approach_m)
            clear = ~(self._below_table(frames, opening) | _hand_hits(others, frames, *way_in) | _hand_hits(obstacles, frames, *way_in))
            if clear.any():
                return frames[clear], opening
        return frames[:0], 0.0

    def _wrist_reaches(self, frames: np.ndarray) -> np.ndarray:
        """(F,) whether the arm's wrist reaches where each hand frame (F, 4, 4) puts it, at the grasp
        and approach_m back along its way in: a shallow bowl's grasps tilted 35-40 deg back towards
        the robot at its far edge had the TCP in reach and the wrist 1-5 cm beyond it (no
        inverse kinematics for the hand above the grasp)."""
        shoulder = np.asarray(self.cfg.base) + [0.0, 0.0, SHOULDER_HEIGHT_M]
        ok = np.ones(len(frames), bool)
        for back in (WRIST_BEHIND_TCP_M, WRIST_BEHIND_TCP_M + self.cfg.approach_m):
            wrist = frames[:, :3, 3] - back * frames[:, :3, 2]
            ok &= np.linalg.norm(wrist - shoulder, axis=1) < self.cfg.wrist_reach_m
        return ok

    def _below_table(self, frames: np.ndarray, opening: float) -> np.ndarray:
        """(F,) whether the hand, open to `opening`, at each hand frame (F, 4, 4) would come within
        5 mm of the table with its fingertips, or 3 mm with its body (the planner's margin)."""
        finger_y = opening / 2 + 2 * FINGER_HALF[1]
        fingers = _corners(np.array([[-FINGER_HALF[0], FINGER_HALF[0]], [-finger_y, finger_y], [FINGERTIP_PAST_TCP_M] * 2]))
        height = frames[:, 2, 3] - self.cfg.table_height
        tips_low = (frames[:, 2, :3] @ fingers.T).min(axis=1) + height
        hand_low = (frames[:, 2, :3] @ HAND_HULL.T).min(axis=1) + height
        return (tips_low < 0.005) | (hand_low < 0.003)

    def _antipodal_pairs(self, pts: np.ndarray, normals: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """For sampled contacts p1, the partner p2 on the line along p1's normal (within 3 mm of
        it, at a graspable width) whose normal is best aligned; pairs in both friction cones.
        Normals of a partial, possibly hollow cloud cannot be oriented reliably: |n . u| is used."""
        cos = np.cos(np.deg2rad(self.cfg.antipodal_deg))
        firsts, seconds = [], []
        for a in rng.choice(len(pts), min(self.cfg.samples, len(pts)), replace=False):
            rel = pts - pts[a]
            t = rel @ normals[a]
            off = np.linalg.norm(rel - t[:, None] * normals[a], axis=1)
            near = (off < 0.003) & (np.abs(t) > self.cfg.min_width) & (np.abs(t) < self.cfg.max_width)
            if not near.any():
                continue
            cand = np.flatnonzero(near)
            u = rel[cand] / np.linalg.norm(rel[cand], axis=1)[:, None]
            align = np.abs((normals[cand] * u).sum(1))
            best = int(np.argmax(align))
            if align[best] > cos and abs(normals[a] @ u[best]) > cos:
                firsts.append(a)
                seconds.append(cand[best])
        return np.asarray(firsts, int), np.asarray(seconds, int)

    def propose(self, req: GraspRequest) -> GraspReply:
        cloud = np.asarray(req.cloud, np.float64)
        if len(cloud) < 30:
            raise InvalidArgument(f"cloud: {len(cloud)} points, at least 30 are needed to find grasps")
        if req.count < 1:
            raise InvalidArgument(f"count: must be at least 1, got {req.count}")
        obstacles = np.zeros((0, 3)) if req.obstacles is None else np.asarray(req.obstacles, np.float64)
        places = [p.matrix for p in req.places]
        grasps: list[tuple[float, Grasp]] = []
        blocked_at_place: list[tuple[float, Grasp]] = []
        for voxel in self.cfg.voxels_m:
            clear, blocked = self._grasps(cloud, voxel, obstacles, places, 20 * req.count)
            grasps, blocked_at_place = grasps + clear, blocked_at_place + blocked
            if len(grasps) >= req.count:
                break
        # the hand boxes are coarser than the planner's arm model: with no grasp clear at any
        # place, let the planner judge the others rather than propose nothing
        grasps = grasps or blocked_at_place
        if not grasps:
            raise NotFound("no collision-free, reachable antipodal grasp found on this object")
        grasps.sort(key=lambda g: -g[0])
        return GraspReply(_diverse([g for _, g in grasps], req.count))

    def _grasps(
        self, cloud: np.ndarray, voxel: float, obstacles: np.ndarray, places: list[np.ndarray], enough: int
    ) -> tuple[list[tuple[float, Grasp]], list[tuple[float, Grasp]]]:
        """Scored grasps on `cloud` thinned to one point per `voxel` cube, up to `enough`: those
        whose hand is clear at one of `places` (or all, with none given), and those it is not."""
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud)).voxel_down_sample(voxel)
        pts = np.asarray(pcd.points)
        normals = _normals(pts)
        rng = np.random.default_rng(self.cfg.seed)
        i, j = self._antipodal_pairs(pts, normals, rng)
        d = pts[j] - pts[i]
        width = np.linalg.norm(d, axis=1)
        u = d / width[:, None]
        a1, a2 = np.abs((normals[i] * u).sum(1)), np.abs((normals[j] * u).sum(1))
        centre = pts.mean(0)
        base = np.asarray(self.cfg.base)
        # at a place B has moved with the hand, and only A can be in the way: A seen from B's
        # start frame through each place, so that the hand is tested at the grasp itself
        place_obstacles = [transform_points(np.linalg.inv(P), obstacles) for P in places]
        grasps: list[tuple[float, Grasp]] = []
        blocked_at_place: list[tuple[float, Grasp]] = []
        for k in range(len(i)):
            if len(grasps) >= enough:
                break
            frames = np.stack([self._frame(pts[i[k]], pts[j[k]], tilt) for tilt in self.cfg.approach_tilts_deg])
            if np.linalg.norm(frames[0, :3, 3] - base) > self.cfg.reach_m:  # one origin for every approach
                continue
            frames = frames[self._wrist_reaches(frames)]
            others = np.delete(pts, [i[k], j[k]], axis=0)
            frames, opening = self._clear_way_in(frames, float(width[k]), others, obstacles)
            if not len(frames):
                continue
            boxes = self._hand_boxes(opening)
            # the first place (in the caller's order of preference) each approach clears there
            place_of = np.full(len(frames), -1)
            for n, (P, seen) in enumerate(zip(places, place_obstacles, strict=True)):
                open_ = place_of < 0
                if not open_.any():
                    break
                clear = ~(self._below_table(P @ frames[open_], opening) | _hand_hits(seen, frames[open_], *boxes))
                place_of[np.flatnonzero(open_)[clear]] = n
            for T, n in zip(frames, place_of, strict=True):
                lever = self._lever(centre, T, places[n] if n >= 0 else None)
                score = 0.5 * (a1[k] + a2[k]) - 5.0 * np.linalg.norm(T[:3, 3] - centre) + 0.3 * -T[2, 2] - self.cfg.lever_weight * lever
                grasp = (float(score), Grasp(Pose(T), opening, float(score)))
                (grasps if n >= 0 or not places else blocked_at_place).append(grasp)
        return grasps, blocked_at_place


def _diverse(ranked: list[Grasp], count: int, spacing_m: float = 0.015, spacing_deg: float = 25.0) -> list[Grasp]:
    """The best `count` grasps, skipping any within `spacing_m` and `spacing_deg` (of approach) of
    one already taken (non-maximum suppression), then the skipped ones in rank order. Without
    it the top grasps of a bottle were thirty copies of one mid-height ring, none of which can
    lower the bottle into a container (the fingers meet its walls)."""
    cos = np.cos(np.deg2rad(spacing_deg))
    taken: list[Grasp] = []
    skipped: list[Grasp] = []
    for g in ranked:
        T = g.pose.matrix
        near = any(np.linalg.norm(T[:3, 3] - k.pose.matrix[:3, 3]) < spacing_m and T[:3, 2] @ k.pose.matrix[:3, 2] > cos for k in taken)
        (skipped if near else taken).append(g)
        if len(taken) == count:
            break
    return (taken + skipped)[:count]

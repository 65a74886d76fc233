"""The Panda's kinematics with pinocchio: forward kinematics of the tool-centre frame, damped
least-squares IK from several seeds within joint limits, the links' convex collision hulls (and
two fingertip spheres) for collision checks against point clouds, and the one self-collision the arm can reach: the hand folded onto its
forearm.

The model is the URDF shipped beside this file (pybullet_data's Panda, Apache-2.0), fingers
locked open, with the collision meshes of the forearm, the hand and the fingers
(`robot/meshes`, the same licence). `T_world_base` places the robot in the world (on the table).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin
from scipy.spatial import ConvexHull

from rndf_protocol.messages import transform_points

URDF = Path(__file__).with_name("robot") / "panda.urdf"
TCP_FRAME = "panda_grasptarget"  # z: approach, y: finger closing axis, between the fingertips
HOME = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
# the links a point cloud or the table can touch, each by its collision mesh's convex hull (as
# the simulator collides it, in the link's frame): spheres fitted by hand left 26-69 % of these
# links' surfaces over a centimetre outside them (up to 10 cm on the forearm), and a demo's way
# in drove link 6 into the table, its carry the hand's corner into the rack
HULL_LINKS = ("panda_link2", "panda_link3", "panda_link4", "panda_link5", "panda_link6", "panda_link7", "panda_hand")
NEAR_BASE = 2  # the first links sit by the base, above the table whatever the joints do
# the fingertips, one sphere each, at the opening the gripper has on a motion (the TCP is at z
# 0.105 in the hand's frame): unmodelled, they brushed a rack on a carry, and open, the mug about
# to be grasped on the way to it; left out along a straight final approach, which ends beside
# the object (the grasp service checks the fingers at the grasp and the place)
FINGERTIP_Z_M = 0.093
FINGERTIP_RADIUS_M = 0.02
FINGER_THICKNESS_M = 0.008  # from the pad to the finger's middle
FINGER_PAD_HALF_M = (0.011, 0.02)  # a pad's half extents across the closing line and along the approach, about the TCP


MESHES = Path(__file__).with_name("robot") / "meshes"
# Bending the wrist (joint 6) below about 0.7 rad folds the hand onto the forearm (link 5) for
# most turns of joint 7: in a demo carry the hand met it and held the arm 0.3 rad off its path,
# with nothing else touched. The other links cannot meet inside the joint limits (none of 4000
# random configurations of the simulated arm did). Checked between the links' convex hulls, as
# the simulator collides them; closer than this counts as touching.
SELF_CLEARANCE_M = 0.005
FOLDED_BELOW_RAD = 1.0  # joint 6 above this keeps the hand off the forearm whatever joint 7 does (the last contact: 0.87 rad)
# (link, mesh, yaw of the mesh in the link's frame): the hand and its fingers as the URDF has them
HAND_PARTS = (("panda_hand", "hand.obj", 0.0), ("panda_leftfinger", "finger.obj", 0.0), ("panda_rightfinger", "finger.obj", np.pi))


@dataclass(frozen=True)
class Hull:
    """A link's convex collision shape in its frame: the points x inside have
    normals @ x <= offsets; a ball of `radius` about `centre` holds it."""

    frame: int
    vertices: np.ndarray  # (V, 3)
    normals: np.ndarray  # (F, 3) outward unit normals of its facets
    offsets: np.ndarray  # (F,)
    centre: np.ndarray  # (3,)
    radius: float


def _hull(frame: int, mesh: str) -> Hull:
    vertices = np.array([line.split()[1:4] for line in (MESHES / mesh).read_text().splitlines() if line.startswith("v ")], float)
    hull = ConvexHull(vertices)
    corners = vertices[hull.vertices]
    centre = (corners.min(0) + corners.max(0)) / 2
    return Hull(frame, corners, hull.equations[:, :3], -hull.equations[:, 3], centre, float(np.linalg.norm(corners - centre, axis=1).max()))


def _convex(mesh: str) -> coal.ConvexBase:
    bvh = coal.MeshLoader().load(str(MESHES / mesh))
    bvh.buildConvexHull(True, "Qt")
    return bvh.convex


class Panda:
    def __init__(self, T_world_base: np.ndarray | None = None) -> None:
        full = pin.buildModelFromUrdf(str(URDF))
        fingers = [full.getJointId(n) for n in ("panda_finger_joint1", "panda_finger_joint2")]
        q_lock = pin.neutral(full)
        q_lock[-2:] = 0.04
        self.model = pin.buildReducedModel(full, fingers, q_lock)
        self.data = self.model.createData()
        self.tcp = self.model.getFrameId(TCP_FRAME)
        self.lower = self.model.lowerPositionLimit.copy()
        self.upper = self.model.upperPositionLimit.copy()
        self.velocity_limit = self.model.velocityLimit.copy()
        self.T_world_base = np.eye(4) if T_world_base is None else np.asarray(T_world_base, float)
        self.hulls = [_hull(self.model.getFrameId(link), link.removeprefix("panda_") + ".obj") for link in HULL_LINKS]
        self.hull_centres = np.array([h.centre for h in self.hulls])
        self.hull_radii = np.array([h.radius for h in self.hulls])
        self._hand_frame = self.model.getFrameId("panda_hand")
        self._forearm = (self.model.getFrameId("panda_link5"), _convex("link5.obj"))
        self._hand = [
            (self.model.getFrameId(f), _convex(m), pin.SE3(pin.rpy.rpyToMatrix(0, 0, yaw), np.zeros(3))) for f, m, yaw in HAND_PARTS
        ]

    def fk(self, q: np.ndarray) -> np.ndarray:
        """World pose of the tool-centre frame."""
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, float))
        return self.T_world_base @ self.data.oMf[self.tcp].homogeneous

    def links(self, q: np.ndarray) -> np.ndarray:
        """(K, 4, 4) world poses of the `hulls`' links at q, in their order."""
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, float))
        return self.T_world_base @ np.stack([self.data.oMf[h.frame].homogeneous for h in self.hulls])

    def below(self, poses: np.ndarray, height: float) -> bool:
        """Whether a hull past the first NEAR_BASE reaches below `height` at `poses` (`links`);
        only those whose bounding ball reaches that low are looked at point by point."""
        centres_z = np.einsum("kj,kj->k", poses[NEAR_BASE:, 2, :3], self.hull_centres[NEAR_BASE:]) + poses[NEAR_BASE:, 2, 3]
        for k in np.flatnonzero(centres_z - self.hull_radii[NEAR_BASE:] < height):
            T, hull = poses[NEAR_BASE + k], self.hulls[NEAR_BASE + k]
            if (hull.vertices @ T[2, :3]).min() + T[2, 3] < height:
                return True
        return False

    def fingertips(self, q: np.ndarray, finger_width: float) -> np.ndarray:
        """(2, 3) world centres of the fingertip spheres (FINGERTIP_RADIUS_M) at the opening
        `finger_width` (m)."""
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, float))
        hand = self.data.oMf[self._hand_frame]
        y = finger_width / 2 + FINGER_THICKNESS_M
        return transform_points(self.T_world_base, np.array([hand.act(np.array([0.0, side * y, FINGERTIP_Z_M])) for side in (-1, 1)]))

    def self_collides(self, q: np.ndarray) -> bool:
        """Whether the hand or a finger comes within SELF_CLEARANCE_M of the forearm at q."""
        if q[5] > FOLDED_BELOW_RAD:
            return False
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, float))
        frame, forearm = self._forearm
        at = self.data.oMf[frame]
        request, result = coal.DistanceRequest(), coal.DistanceResult()
        for part_frame, part, offset in self._hand:
            relative = at.actInv(self.data.oMf[part_frame] * offset)  # the part in the forearm's frame
            result.clear()
            if (
                coal.distance(forearm, coal.Transform3s(), part, coal.Transform3s(relative.rotation, relative.translation), request, result)
                < SELF_CLEARANCE_M
            ):
                return True
        return False

    def ik(
        self,
        T_world_tcp: np.ndarray,
        seeds: list[np.ndarray],
        iters: int = 150,
        tol: float = 1e-4,
        rng: np.random.Generator | None = None,
        random_seeds: int = 6,
        accept: Callable[[np.ndarray], bool] | None = None,
    ) -> np.ndarray | None:
        """A joint configuration within limits reaching the pose (position and orientation), the
        one nearest the first seed among those found, or None. With `accept` (e.g. a scene's
        collision test) only configurations it accepts count: another arm branch may be free
        where the nearest one collides."""
        target = pin.SE3(np.linalg.inv(self.T_world_base) @ np.asarray(T_world_tcp, float))
        rng = rng or np.random.default_rng(0)
        starts = [np.asarray(s, float) for s in seeds] + [rng.uniform(self.lower, self.upper) for _ in range(random_seeds)]
        found = []
        for q in starts:
            q = np.clip(q.copy(), self.lower, self.upper)
            for _ in range(iters):
                pin.framesForwardKinematics(self.model, self.data, q)
                err = pin.log6(self.data.oMf[self.tcp].actInv(target)).vector
                if np.linalg.norm(err) < tol:
                    if accept is None or accept(q):
                        found.append(q)
                    break
                J = pin.computeFrameJacobian(self.model, self.data, q, self.tcp, pin.ReferenceFrame.LOCAL)
                dq = J.T @ np.linalg.solve(J @ J.T + 1e-4 * np.eye(6), err)
                q = np.clip(q + dq, self.lower, self.upper)
            if found and len(found) >= 2:
                break
        if not found:
            return None
        return min(found, key=lambda s: np.linalg.norm(s - starts[0]))

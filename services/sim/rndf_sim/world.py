"""The simulated world: a table, a Franka Panda with its gripper, objects and 4 RGB-D cameras.

PyBullet in DIRECT mode (no screen). Concave objects collide through convex pieces: a procedural
object's exact ones (`ObjectInstance.convex_parts`), a user's mesh's VHACD decomposition, each
made once per geometry and cached on disk (keyed by the mesh's digest). Poses
cross this module's boundary as 4x4 matrices; PyBullet's xyzw quaternions stay inside.
"""

from __future__ import annotations

import contextlib
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pybullet as pb
import pybullet_data
from scipy.spatial.transform import Rotation

from rndf_sim.cameras import CameraIntrinsics, backproject, look_at
from rndf_sim.objects import CONVEX_PARTS_VERSION, ObjectInstance

TABLE_HEIGHT = 0.625  # top of pybullet_data's table/table.urdf
ARM_JOINTS = list(range(7))
FINGER_JOINTS = [9, 10]
GRIP_FORCE_N = 70.0  # the Franka Hand's continuous grasping force (`World._command`)
HAND_LINKS = (8, 9, 10)  # panda_hand and its fingers: what a wrist force sensor carries
FOREARM_END = 6  # links below this (panda_link1-6) are the arm proper: the hand touching one is a self-collision
TCP_LINK = 11  # panda_grasptarget: between the fingertips, z approach, y closing
HOME = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
WORKSPACE_CENTRE = np.array([0.55, 0.0, TABLE_HEIGHT])
ROBOT_BASE = np.array([0.0, 0.0, TABLE_HEIGHT])
DENSITY_KG_M3 = 600.0
CACHE_DIR = Path(os.environ.get("RNDF_CACHE", Path.home() / ".cache" / "rndf"))


def pose_to_pb(T: np.ndarray) -> tuple[list[float], list[float]]:
    return list(T[:3, 3]), list(Rotation.from_matrix(T[:3, :3]).as_quat())  # xyzw


def pb_to_pose(position, quaternion) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(quaternion).as_matrix()
    T[:3, 3] = position
    return T


@dataclass(frozen=True)
class Camera:
    name: str
    T_world_cam: np.ndarray
    intrinsics: CameraIntrinsics = field(default_factory=CameraIntrinsics)


def default_cameras(distance: float = 0.9, height: float = 0.55) -> list[Camera]:
    """Four cameras around the workspace, as in the paper's setup (front, back, left, right)."""
    cams = []
    for i, azimuth in enumerate(np.deg2rad([0.0, 90.0, 180.0, 270.0]) + np.deg2rad(45)):
        eye = WORKSPACE_CENTRE + np.array([distance * np.cos(azimuth), distance * np.sin(azimuth), height])
        cams.append(Camera(f"cam{i}", look_at(eye, WORKSPACE_CENTRE + np.array([0, 0, 0.1]))))
    return cams


@contextlib.contextmanager
def _quiet_stdout():
    sys.stdout.flush()
    saved = os.dup(1)
    with open(os.devnull, "wb") as devnull:
        os.dup2(devnull.fileno(), 1)
        try:
            yield
        finally:
            os.dup2(saved, 1)
            os.close(saved)


def _cached(obj: ObjectInstance, kind: str, write) -> Path:
    """`CACHE_DIR/kind/<digest>.obj`, made once by `write(tmp_path)` and renamed into place."""
    folder = CACHE_DIR / kind
    folder.mkdir(parents=True, exist_ok=True)
    out = folder / f"{obj.digest}.obj"
    if not out.exists():
        tmp = folder / f"{obj.digest}_{os.getpid()}_tmp.obj"
        write(tmp)
        os.replace(tmp, out)
    return out


def visual_file(obj: ObjectInstance) -> Path:
    return _cached(obj, "visual", obj.mesh.export)


# Fine enough that a mug's handle keeps its hole: at 200 K voxels and concavity 0.0015 the hulls
# bridged into it and a peg through an exactly placed handle met them 3-5 mm deep, so the judge
# rejected 10 of 40 ideal hangs as interpenetrating (9 of 40 at 400 K; 1 of 40 with these,
# about 10 s per mesh once, cached). docs/DESIGN.md "Success check".
VHACD = {"resolution": 1_000_000, "concavity": 0.0005, "maxNumVerticesPerCH": 64}
EXACT_MARGIN_M = 0.0002  # Bullet's collision margin round an object's exact pieces (see `add_object`)


def collision_file(obj: ObjectInstance) -> Path:
    """`obj`'s convex parts as an OBJ, one object per part: its exact pieces where its category
    declares them (`ObjectInstance.convex_parts`), else a VHACD decomposition of its mesh (cached
    by geometry digest and the decomposition's settings)."""
    if obj.convex_parts is not None:
        return _cached(obj, f"collision_exact_v{CONVEX_PARTS_VERSION}", lambda tmp: _write_parts(obj.convex_parts, tmp))

    def decompose(tmp: Path) -> None:
        with _quiet_stdout():  # VHACD prints its progress bars to the C stdout
            pb.vhacd(str(visual_file(obj)), str(tmp), str(tmp.with_suffix(".log")), **VHACD)
        tmp.with_suffix(".log").unlink(missing_ok=True)

    settings = "_".join(f"{value:g}" for value in VHACD.values())
    return _cached(obj, f"collision_{settings}", decompose)


def _write_parts(parts: list, path: Path) -> None:
    lines, first = [], 1
    for k, part in enumerate(parts):
        lines.append(f"o part{k}")
        lines += [f"v {x:.7f} {y:.7f} {z:.7f}" for x, y, z in part.vertices]
        lines += [f"f {a + first} {b + first} {c + first}" for a, b, c in part.faces]
        first += len(part.vertices)
    path.write_text("\n".join(lines) + "\n")


def foot(obj: ObjectInstance, contact_m: float = 0.002) -> np.ndarray:
    """(K, 2): where the object, upright on a table, stands on it (the xy of its vertices within
    `contact_m` of its lowest)."""
    vertices = np.asarray(obj.mesh.vertices)
    return vertices[vertices[:, 2] < vertices[:, 2].min() + contact_m, :2]


def stands(obj: ObjectInstance, contact_m: float = 0.002) -> bool:
    """Whether the object, upright on a table, would stay up: its centre of mass over the hull of
    what it stands on (`foot`)."""
    from scipy.spatial import ConvexHull, QhullError

    com = obj.mesh.center_mass if obj.mesh.is_volume else obj.mesh.centroid
    try:
        hull = ConvexHull(foot(obj, contact_m))
    except QhullError:  # fewer than three points, or all on a line: it stands on an edge
        return False
    return bool(np.all(hull.equations[:, :2] @ com[:2] + hull.equations[:, 2] <= 0))


def _held(touching: list, movable) -> set[int]:
    """The bodies among a robot's contact points that both fingers touch and that can move
    (`movable(body)`): what the hand holds. A body one finger brushes (a rack on a carry) is
    something the hand ran into, and so is a fixed one both press on (the table), or the other
    finger."""
    left, right = ({c[2] for c in touching if c[3] == finger and c[2] != c[1]} for finger in FINGER_JOINTS)
    return {body for body in left & right if movable(body)}


class World:
    def __init__(self, with_robot: bool = True, cameras: list[Camera] | None = None) -> None:
        self.client = pb.connect(pb.DIRECT)
        pb.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=self.client)
        self.with_robot = with_robot
        self.cameras = cameras if cameras is not None else default_cameras()
        self._build()

    def _build(self) -> None:
        """The table, the ground and the robot at home, in an empty simulation."""
        pb.setGravity(0, 0, -9.81, physicsClientId=self.client)
        pb.setPhysicsEngineParameter(numSolverIterations=100, physicsClientId=self.client)
        self.plane = pb.loadURDF("plane.urdf", physicsClientId=self.client)
        self.table = pb.loadURDF("table/table.urdf", [0.55, 0, 0], useFixedBase=True, physicsClientId=self.client)
        self.robot = None
        if self.with_robot:
            self.robot = pb.loadURDF(
                "franka_panda/panda.urdf",
                list(ROBOT_BASE),
                useFixedBase=True,
                flags=pb.URDF_USE_SELF_COLLISION,
                physicsClientId=self.client,
            )
            # the real hand drives both fingers from one motor; two independent position-controlled
            # fingers squeezing an object can drift together sideways (a bottle moved 6-14 mm, up
            # to 40 mm, in the hand on the lift, and was then set down that far off), so gear them
            fingers = pb.createConstraint(
                self.robot,
                FINGER_JOINTS[0],
                self.robot,
                FINGER_JOINTS[1],
                pb.JOINT_GEAR,
                [1, 0, 0],
                [0, 0, 0],
                [0, 0, 0],
                physicsClientId=self.client,
            )
            pb.changeConstraint(fingers, gearRatio=-1, erp=0.1, maxForce=50, physicsClientId=self.client)
        self.objects: dict[str, int] = {}
        if self.robot is not None:
            self.reset_robot(HOME, 0.08)

    def rebuild(self) -> None:
        """A fresh simulation with nothing on the table: what happens next depends on nothing
        that happened before (removing bodies keeps the engine's caches and counters: the same
        scene reset twice on one world settled and rendered differently)."""
        pb.resetSimulation(physicsClientId=self.client)
        self._build()

    def close(self) -> None:
        pb.disconnect(self.client)

    # --- objects ------------------------------------------------------------------------------

    def add_object(self, role: str, obj: ObjectInstance, T_world_obj: np.ndarray, fixed: bool = False) -> int:
        if role in self.objects:
            self.remove(role)
        col = pb.createCollisionShape(pb.GEOM_MESH, fileName=str(collision_file(obj)), physicsClientId=self.client)
        vis = pb.createVisualShape(pb.GEOM_MESH, fileName=str(visual_file(obj)), rgbaColor=[0.6, 0.7, 0.9, 1], physicsClientId=self.client)
        mass = 0.0 if fixed else max(0.02, float(abs(obj.mesh.volume)) * DENSITY_KG_M3)
        com = obj.mesh.center_mass if obj.mesh.is_volume else obj.mesh.centroid
        pos, quat = pose_to_pb(T_world_obj)
        body = pb.createMultiBody(mass, col, vis, pos, quat, baseInertialFramePosition=list(com), physicsClientId=self.client)
        # no sleeping: a body at rest must still respond when we move it (judge, flip test)
        pb.changeDynamics(
            body,
            -1,
            lateralFriction=0.8,
            rollingFriction=0.001,
            spinningFriction=0.001,
            activationState=pb.ACTIVATION_STATE_DISABLE_SLEEPING,
            physicsClientId=self.client,
        )
        if obj.convex_parts is not None:
            # exact parts collide at their surface: Bullet's default 1 mm margin around each
            # hull thickened pegs and closed handles' holes by as much again
            pb.changeDynamics(body, -1, collisionMargin=EXACT_MARGIN_M, physicsClientId=self.client)
        self.objects[role] = body
        self.set_pose(role, T_world_obj)  # PyBullet's base pose is the inertial frame's: set it through ours
        return body

    def remove(self, role: str) -> None:
        pb.removeBody(self.objects.pop(role), physicsClientId=self.client)

    def clear(self) -> None:
        """Every object removed (the table and the robot stay)."""
        for role in list(self.objects):
            self.remove(role)

    def pose(self, role: str) -> np.ndarray:
        """T_world_obj of the object's canonical frame (not PyBullet's inertial frame)."""
        pos, quat = pb.getBasePositionAndOrientation(self.objects[role], physicsClientId=self.client)
        return pb_to_pose(pos, quat) @ self._com_offset_inv(role)

    def _com_offset_inv(self, role: str) -> np.ndarray:
        info = pb.getDynamicsInfo(self.objects[role], -1, physicsClientId=self.client)
        T = pb_to_pose(info[3], info[4])  # inertial frame in the body frame
        return np.linalg.inv(T)

    def set_pose(self, role: str, T_world_obj: np.ndarray) -> None:
        body = self.objects[role]
        info = pb.getDynamicsInfo(body, -1, physicsClientId=self.client)
        T_inertial = T_world_obj @ pb_to_pose(info[3], info[4])
        pos, quat = pose_to_pb(T_inertial)
        pb.resetBasePositionAndOrientation(body, pos, quat, physicsClientId=self.client)
        pb.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0], physicsClientId=self.client)

    def step(self, seconds: float) -> None:
        for _ in range(int(seconds * 240)):
            pb.stepSimulation(physicsClientId=self.client)

    # --- placements ---------------------------------------------------------------------------

    def place_upright(
        self,
        role: str,
        obj: ObjectInstance,
        rng: np.random.Generator,
        xy: np.ndarray | None = None,
        settle_s: float = 1.0,
        fixed: bool = False,
    ) -> np.ndarray:
        """Stable pose on the table: upright, random yaw, position near `xy` (or random); with
        `fixed`, held where it settled (as a real A on a table is, and as the judge holds A)."""
        T = np.eye(4)
        T[:3, :3] = Rotation.from_euler("z", rng.uniform(0, 2 * np.pi)).as_matrix()
        xy = WORKSPACE_CENTRE[:2] + rng.uniform(-0.12, 0.12, 2) if xy is None else xy
        T[:3, 3] = [xy[0], xy[1], TABLE_HEIGHT + 0.002]
        if fixed and not stands(obj):
            # a rack with no base (the paper's have none half the time) is held standing, as they are
            T[2, 3] = TABLE_HEIGHT
            self.add_object(role, obj, T, fixed=True)
            return T
        self.add_object(role, obj, T)
        self.step(settle_s)
        settled = self.pose(role)
        if fixed:
            self.remove(role)
            self.add_object(role, obj, settled, fixed=True)
        return settled

    def place_arbitrary(self, role: str, obj: ObjectInstance, rng: np.random.Generator, centre: np.ndarray | None = None) -> np.ndarray:
        """Uniform SO(3) orientation, held fixed in the air within the cameras' view."""
        R = Rotation.random(random_state=rng).as_matrix()
        centre = WORKSPACE_CENTRE + np.array([0, 0, 0.25]) + rng.uniform(-0.08, 0.08, 3) if centre is None else centre
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = centre - R @ obj.mesh.bounds.mean(axis=0)
        self.add_object(role, obj, T, fixed=True)
        return T

    # --- the robot --------------------------------------------------------------------------

    def reset_robot(self, q: list[float] | np.ndarray, width: float) -> None:
        for j, v in zip(ARM_JOINTS, q, strict=True):
            pb.resetJointState(self.robot, j, float(v), physicsClientId=self.client)
        for j in FINGER_JOINTS:
            pb.resetJointState(self.robot, j, width / 2, physicsClientId=self.client)
        self._command(np.asarray(q, float), width)

    def _command(self, q: np.ndarray, width: float) -> None:
        # the URDF's inertias are placeholders (0.1 kg m^2 per link), so the wrist needs more than
        # the real 12 N m to hold a pose under load; 50 N m tracks like the real arm does
        pb.setJointMotorControlArray(
            self.robot,
            ARM_JOINTS,
            pb.POSITION_CONTROL,
            targetPositions=list(q),
            forces=[87.0] * 4 + [50.0] * 3,
            physicsClientId=self.client,
        )
        # the fingers squeeze with the Franka Hand's continuous grasping force, 70 N: at 40 N, mugs
        # held by the rim pivoted 15-46 deg between the fingertips as the hand turned them to hang
        pb.setJointMotorControlArray(
            self.robot,
            FINGER_JOINTS,
            pb.POSITION_CONTROL,
            targetPositions=[width / 2] * 2,
            forces=[GRIP_FORCE_N] * 2,
            physicsClientId=self.client,
        )

    def joint_state(self) -> tuple[np.ndarray, float]:
        arm = [pb.getJointState(self.robot, j, physicsClientId=self.client)[0] for j in ARM_JOINTS]
        fingers = [pb.getJointState(self.robot, j, physicsClientId=self.client)[0] for j in FINGER_JOINTS]
        return np.asarray(arm), float(sum(fingers))

    def tcp_pose(self) -> np.ndarray:
        state = pb.getLinkState(self.robot, TCP_LINK, computeForwardKinematics=True, physicsClientId=self.client)
        return pb_to_pose(state[4], state[5])

    def follow(
        self, times: np.ndarray, positions: np.ndarray, gripper: np.ndarray, settle_s: float = 0.3, stop_force_n: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Track a timed joint trajectory with position control at the physics rate (240 Hz),
        the gripper commanded alongside; objects move only through contact and friction.
        -> (the final joint positions, None), or with `stop_force_n` > 0 a guarded motion: where
        `hand_force` first passes it the arm holds where it is -> (those positions, that force)."""
        dt = 1 / 240
        for t in np.arange(0.0, float(times[-1]) + settle_s, dt):
            q = np.array([np.interp(t, times, positions[:, j]) for j in range(7)])
            width = float(gripper[min(np.searchsorted(times, t, side="right") - 1, len(gripper) - 1)])
            self._command(q, width)
            pb.stepSimulation(physicsClientId=self.client)
            if stop_force_n > 0 and np.linalg.norm(force := self.hand_force()) > stop_force_n:
                here = self.joint_state()[0]
                self._command(here, width)
                self.step(settle_s)
                return self.joint_state()[0], force
        return self.joint_state()[0], None

    def hand_force(self) -> np.ndarray:
        """(3,) world-frame force from outside on the hand and on what its fingers hold: what a
        wrist force sensor reads, less the grip (the fingers' squeeze on the held object cancels)."""
        force = np.zeros(3)
        touching = pb.getContactPoints(bodyA=self.robot, physicsClientId=self.client)
        hand = [c for c in touching if c[3] in HAND_LINKS]
        held = _held(touching, self._movable)
        # c[7]: the contact normal on body B, pointing to body A; c[9]: the normal force
        for c in hand:
            if c[2] not in held and c[2] != self.robot:  # not the fingers pressed on each other
                force += c[9] * np.asarray(c[7])
        for body in held:
            for c in pb.getContactPoints(bodyA=body, physicsClientId=self.client):
                if c[2] != self.robot:
                    force += c[9] * np.asarray(c[7])
        return force

    def contacts(self) -> list[str]:
        """What the arm, and what its fingers hold, touch besides each other, as "part-body" pairs
        (e.g. "panda_link6-A", "B (held)-A", "panda_hand-table", "panda_hand-panda_link5",
        "B (held)-panda_link6"): why a motion was blocked."""
        names = {body: role for role, body in self.objects.items()} | {self.table: "table", self.plane: "ground"}
        touching = pb.getContactPoints(bodyA=self.robot, physicsClientId=self.client)
        held = _held(touching, self._movable)
        found = set()
        for c in touching:
            if c[2] == self.robot:
                hand, arm = sorted((c[3], c[4]), reverse=True)
                if hand in HAND_LINKS and arm < FOREARM_END:  # the hand folded onto the arm
                    found.add(f"{self._link_name(hand)}-{self._link_name(arm)}")
            if c[2] == self.robot or (c[2] in held and c[3] in HAND_LINKS):
                continue
            found.add(f"{self._link_name(c[3])}-{names.get(c[2], c[2])}")
        for body in held:
            for c in pb.getContactPoints(bodyA=body, physicsClientId=self.client):
                if c[2] != self.robot:
                    found.add(f"{names.get(body, body)} (held)-{names.get(c[2], c[2])}")
                elif c[4] not in HAND_LINKS:  # the held object pressed against the arm itself
                    found.add(f"{names.get(body, body)} (held)-{self._link_name(c[4])}")
        return sorted(found)

    def _movable(self, body: int) -> bool:
        return pb.getDynamicsInfo(body, -1, physicsClientId=self.client)[0] > 0

    def _link_name(self, link: int) -> str:
        return pb.getJointInfo(self.robot, link, physicsClientId=self.client)[12].decode() if link >= 0 else "panda_base"

    # --- cameras ------------------------------------------------------------------------------

    def render(self, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
        """-> (metric depth (H, W) float32, segmentation (H, W) int32 of body ids, -1 = none)."""
        K = camera.intrinsics
        T = camera.T_world_cam
        eye, forward, down = T[:3, 3], T[:3, 2], T[:3, 1]
        view = pb.computeViewMatrix(list(eye), list(eye + forward), list(-down))
        proj = pb.computeProjectionMatrixFOV(K.fov_y_deg, K.width / K.height, K.near, K.far)
        _, _, _, depth_buffer, seg = pb.getCameraImage(
            K.width, K.height, view, proj, renderer=pb.ER_TINY_RENDERER, physicsClientId=self.client
        )
        buf = np.asarray(depth_buffer, np.float64).reshape(K.height, K.width)
        depth = K.far * K.near / (K.far - (K.far - K.near) * buf)
        depth[buf >= 1.0] = np.inf
        return depth.astype(np.float32), np.asarray(seg, np.int32).reshape(K.height, K.width)

    def capture(
        self, n_cameras: int = 4, depth_noise_m: float = 0.0, rng: np.random.Generator | None = None
    ) -> list[tuple[Camera, np.ndarray, np.ndarray]]:
        """Render the first `n_cameras` cameras; optional Gaussian depth noise. The robot's own
        pixels carry no depth: a robot filters itself out of its cameras' images (rendering its
        model at its joint state, as a URDF self-filter does), and this is the same cut."""
        if not 1 <= n_cameras <= len(self.cameras):
            raise ValueError(f"cameras: must be between 1 and {len(self.cameras)}, got {n_cameras}")
        rng = rng or np.random.default_rng(0)
        frames = []
        for cam in self.cameras[:n_cameras]:
            depth, seg = self.render(cam)
            if self.robot is not None:
                depth[seg == self.robot] = np.inf
            if depth_noise_m > 0:
                depth = depth + rng.normal(0, depth_noise_m, depth.shape).astype(np.float32)
            frames.append((cam, depth, seg))
        return frames

    def object_cloud(self, role: str, frames: list[tuple[Camera, np.ndarray, np.ndarray]]) -> np.ndarray:
        """Ground-truth-segmented world-frame cloud of one object from captured frames."""
        body = self.objects[role]
        clouds = [backproject(depth, cam.intrinsics.matrix, cam.T_world_cam, seg == body) for cam, depth, seg in frames]
        return np.concatenate(clouds) if clouds else np.zeros((0, 3))

"""Typed request/reply messages for every verb, and the place-pose publication.

Conventions: lengths in metres, poses as `Pose` (4x4 homogeneous float64, row-major, in a named
frame; `world` is the robot base), clouds as (N, 3) float arrays. Array fields declare their
shape in metadata; the codec checks it. Each reply names the versions it was computed with.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rndf_protocol.errors import InvalidArgument


def array(*shape: int | None, dtype: str = "float") -> dict:
    """Field metadata: expected shape (None = any length) and dtype family."""
    return {"shape": shape, "dtype": dtype}


@dataclass
class Pose:
    """A rigid transform as a 4x4 homogeneous matrix, mapping `frame`-child points into `frame`."""

    matrix: np.ndarray = field(metadata=array(4, 4))
    frame: str = "world"

    def __post_init__(self) -> None:
        m = np.asarray(self.matrix, dtype=np.float64)
        if m.shape != (4, 4) or not np.isfinite(m).all():
            raise InvalidArgument(f"pose: expected a finite 4x4 matrix, got shape {m.shape}")
        R = m[:3, :3]
        with np.errstate(all="ignore"):
            rigid = np.allclose(m[3], [0, 0, 0, 1], atol=1e-6) and np.allclose(R @ R.T, np.eye(3), atol=1e-4) and np.linalg.det(R) > 0
        if not rigid:
            raise InvalidArgument("pose: not a rigid transform (rotation must be orthonormal with det +1, last row 0 0 0 1)")
        self.matrix = m

    @classmethod
    def identity(cls, frame: str = "world") -> Pose:
        return cls(np.eye(4), frame)


# --- health -------------------------------------------------------------------------------


@dataclass
class HealthRequest:
    pass


@dataclass
class HealthReply:
    service: str
    instance: str
    version: str
    uptime_s: float
    ok: bool = True
    details: dict[str, str] = field(default_factory=dict)


# --- perception ---------------------------------------------------------------------------


@dataclass
class CameraFrame:
    depth: np.ndarray = field(metadata=array(None, None))  # metres along the optical axis
    intrinsics: np.ndarray = field(metadata=array(3, 3))
    T_world_cam: Pose = field(default_factory=Pose.identity)  # OpenCV camera axes
    segmentation: np.ndarray | None = field(default=None, metadata=array(None, None, dtype="int"))


@dataclass
class SegmentRequest:
    frames: list[CameraFrame]
    categories: dict[str, str]  # role ("A"/"B") -> category
    request_id: str = ""


@dataclass
class SegmentReply:
    clouds: dict[str, np.ndarray] = field(metadata=array(None, 3))
    stats: dict[str, float] = field(default_factory=dict)


@dataclass
class LocateRequest:
    """Where an object seen before is now (one held in the hand, say): its earlier cloud and the
    motion it is expected to have made since; optionally the cloud of what has not moved (the
    other object, still where it was seen), whose points are left out of the new view, so an
    object brought up to it is not taken for part of it."""

    frames: list[CameraFrame]
    reference: np.ndarray = field(metadata=array(None, 3))  # the object's earlier cloud, world frame
    expected: Pose = field(default_factory=Pose.identity)  # its expected motion since (world frame)
    request_id: str = ""
    static: np.ndarray | None = field(default=None, metadata=array(None, 3))  # world frame


@dataclass
class LocateReply:
    motion: Pose  # the motion of `reference` to where the object is seen now (world frame)
    fitness: float  # fraction of the seen points within the registration's distance of `reference`
    rmse_m: float  # their RMS distance after registration
    cloud: np.ndarray = field(metadata=array(None, 3))  # the object's points as seen now


# --- descriptor ---------------------------------------------------------------------------


@dataclass
class EncodeRequest:
    category: str
    points: np.ndarray = field(metadata=array(None, 3))


@dataclass
class EncodeReply:
    latent: np.ndarray = field(metadata=array(None, 3))
    centre: np.ndarray = field(metadata=array(3))
    model_version: str = ""


@dataclass
class DescriptorsRequest:
    category: str
    points: np.ndarray = field(metadata=array(None, 3))
    queries: np.ndarray = field(metadata=array(None, 3))


@dataclass
class DescriptorsReply:
    descriptors: np.ndarray = field(metadata=array(None, None))
    model_version: str = ""


@dataclass
class LocalizeRequest:
    """Find poses T such that descriptors of the cloud at T @ query_points match the target."""

    category: str
    points: np.ndarray = field(metadata=array(None, 3))
    query_points: np.ndarray = field(metadata=array(None, 3))  # in the reference frame
    target_descriptors: np.ndarray = field(metadata=array(None, None))
    reference: Pose | None = None  # seeds the search near this pose when given
    starts: int = 0  # 0: the service's default
    seed: int = 0


@dataclass
class LocalizeReply:
    poses: np.ndarray = field(metadata=array(None, 4, 4))  # every start, best first
    losses: np.ndarray = field(metadata=array(None))
    model_version: str = ""
    timings: dict[str, float] = field(default_factory=dict)
    cloud_id: str = ""  # the searched cloud, held by this replica: a RefineRequest or EnergyTerm to it may name it ("": not held)


@dataclass
class Demo:
    """One demonstration: clouds in their final relation, and the transform that put B there."""

    cloud_A: np.ndarray = field(metadata=array(None, 3))
    cloud_B: np.ndarray = field(metadata=array(None, 3))  # B in its *start* pose
    T_B: Pose = field(default_factory=Pose.identity)  # start -> final pose of B
    keypoint: np.ndarray | None = field(default=None, metadata=array(3))  # x_AB, on one demo


@dataclass
class EnergyTrainRequest:
    """Fit a task's pair energy (EBM) from its demos: B's pose relative to A scored from both
    objects' descriptors, trained by unrolled descent from perturbed demo poses."""

    category_A: str
    category_B: str
    demos: list[Demo]
    steps: int = 0  # 0: the service's default
    seed: int = 0


@dataclass
class EnergyTrainReply:
    parameters: np.ndarray = field(metadata=array(None))  # the energy's weights, flattened
    hidden: int = 0
    figures: dict[str, float] = field(default_factory=dict)
    model_version: str = ""


@dataclass
class EnergyTerm:
    """One A that B's pose is judged against: a learned energy (parameters from an
    EnergyTrainReply), or, with no parameters, only the collision term against this A."""

    category: str
    points: np.ndarray = field(metadata=array(None, 3))  # A's cloud; (0, 3) with a cloud_id
    parameters: np.ndarray | None = field(default=None, metadata=array(None))
    hidden: int = 0
    weight: float = 1.0
    cloud_id: str = ""  # a LocalizeReply's, instead of the points; NOT_FOUND when the replica no longer holds it


@dataclass
class RefineRequest:
    """Refine candidate poses of B (start -> final, 4x4) by descent on the summed energy of the
    terms plus `collision_weight` x the depth of B's points inside each A. A cloud this replica
    localised on may be named by its `cloud_id` (points (0, 3)), so that a solve sends each cloud once."""

    category: str  # B's
    points: np.ndarray = field(metadata=array(None, 3))  # B's cloud in its start pose; (0, 3) with a cloud_id
    poses: np.ndarray = field(default_factory=lambda: np.eye(4)[None], metadata=array(None, 4, 4))
    terms: list[EnergyTerm] = field(default_factory=list)
    collision_weight: float = 0.0
    steps: int = 0  # 0: the service's default
    cloud_id: str = ""  # a LocalizeReply's, instead of the points; NOT_FOUND when the replica no longer holds it


@dataclass
class RefineReply:
    poses: np.ndarray = field(metadata=array(None, 4, 4))  # lowest energy first
    energies: np.ndarray = field(metadata=array(None))
    model_version: str = ""
    timings: dict[str, float] = field(default_factory=dict)
    order: np.ndarray = field(
        default_factory=lambda: np.zeros(0, np.int64), metadata=array(None, dtype="int")
    )  # index of each pose in the request
    # per pose: the fraction of B's points more than 2 mm inside an A (by A's SDF); empty from a
    # service older than it
    penetration: np.ndarray = field(default_factory=lambda: np.zeros(0), metadata=array(None))


# --- solver -------------------------------------------------------------------------------


@dataclass
class SolveRequest:
    task: str
    clouds: dict[str, np.ndarray] = field(metadata=array(None, 3))  # "A", "B" in `frame`
    frame: str = "world"
    request_id: str = ""
    grasp: Pose | None = None  # gripper pose on B; when given, the reply has the place pose
    solutions: int = 3
    place_frame: Pose | None = None  # for a task taught against a fixed frame (no A): where that frame goes


@dataclass
class Solution:
    T_B: Pose
    score: float
    # the task frame it was found for: where x_AB went on this A (or the given place frame)
    frame: Pose | None = None


@dataclass
class SolveReply:
    T_B: Pose
    solutions: list[Solution]
    scores: dict[str, float]
    timings: dict[str, float]
    task_version: str
    model_version: str
    request_id: str = ""
    place_pose: Pose | None = None


@dataclass
class TeachRequest:
    task: str
    categories: dict[str, str]  # "A"/"B" -> category
    demos: list[Demo]
    # training steps of the task's pair energy, 0: the descriptor service's default (a task's own
    # need: the rack's shipped task was fitted with 1000, docs/DESIGN.md "Pair energy")
    energy_steps: int = 0


@dataclass
class TeachReply:
    task: str
    version: str


@dataclass
class TasksRequest:
    pass


@dataclass
class SequenceStep:
    """One relation of a sequence: the named objects playing A and B (A empty for a task taught
    against a fixed frame, which then needs `place_frame`)."""

    task: str
    B: str
    A: str = ""
    place_frame: Pose | None = None


@dataclass
class SequenceRequest:
    """Relations solved in order from the initial clouds: each step sees the objects where the
    earlier steps put them."""

    steps: list[SequenceStep]
    clouds: dict[str, np.ndarray] = field(metadata=array(None, 3))  # object name -> initial cloud
    frame: str = "world"
    request_id: str = ""


@dataclass
class SequenceReply:
    transforms: dict[str, Pose]  # every moved object: initial -> final pose, composed over the steps
    steps: list[SolveReply]
    request_id: str = ""


@dataclass
class TaskInfo:
    name: str
    version: str
    categories: dict[str, str]


@dataclass
class TasksReply:
    tasks: list[TaskInfo]


@dataclass
class PlacePose:
    """Published on `rndf/place_pose` after every solve."""

    task: str
    T_B: Pose
    frame: str
    request_id: str
    stamp: float  # seconds since the Unix epoch, when the solve finished
    task_version: str
    model_version: str
    place_pose: Pose | None = None


# --- grasp --------------------------------------------------------------------------------


@dataclass
class GraspRequest:
    cloud: np.ndarray = field(metadata=array(None, 3))  # the object to grasp
    obstacles: np.ndarray | None = field(default=None, metadata=array(None, 3))
    count: int = 10
    # where B will be put (world transforms of B, e.g. the solved T_B and its turns): keep only
    # grasps whose hand also clears the obstacles with B moved by at least one of them
    places: list[Pose] = field(default_factory=list)


@dataclass
class Grasp:
    pose: Pose  # the tool-centre frame between the fingertips: z approach, y closing
    width: float  # the opening the hand comes in with (m): the contacts' span and a clearance each side, checked clear on the way in
    score: float  # higher is better


@dataclass
class GraspReply:
    grasps: list[Grasp]


# --- planner ------------------------------------------------------------------------------


@dataclass
class PlanRequest:
    start: np.ndarray = field(metadata=array(7))  # joint positions, rad
    waypoints: list[Pose]  # tool-centre poses to pass through, in order
    obstacles: np.ndarray | None = field(default=None, metadata=array(None, 3))
    linear: list[bool] = field(default_factory=list)  # per waypoint: reach it along a straight tool line
    gripper: list[float] = field(default_factory=list)  # per waypoint: opening width once there (m)
    carried: np.ndarray | None = field(default=None, metadata=array(None, 3))  # held object's points, tool frame
    gripper_start: float | None = None  # opening width held on the way to the first waypoint (m); None: open
    # the object the straight moves go to (to grasp it): free-space motions keep clear of it as
    # of the obstacles; the straight ones may reach it
    target: np.ndarray | None = field(default=None, metadata=array(None, 3))


@dataclass
class Trajectory:
    times: np.ndarray = field(metadata=array(None))
    positions: np.ndarray = field(metadata=array(None, 7))
    gripper: np.ndarray = field(metadata=array(None))  # opening width, m


@dataclass
class PlanReply:
    trajectory: Trajectory
    timings: dict[str, float] = field(default_factory=dict)


@dataclass
class ExecuteRequest:
    trajectory: Trajectory
    # a guarded motion: the arm stops and holds where the force from outside on the hand and
    # what it holds (a wrist force sensor's reading, less the grip) passes this; 0: never
    stop_force_n: float = 0.0


@dataclass
class ExecuteReply:
    ok: bool
    message: str = ""
    final_positions: np.ndarray | None = field(default=None, metadata=array(7))
    stopped: bool = False  # a guarded motion stopped by contact before its end
    force: np.ndarray | None = field(default=None, metadata=array(3))  # world frame, N: that contact's force
    tool_pose: Pose | None = None  # the hand where the motion ended


# --- sim (the stand-in for robot + cameras) -------------------------------------------------


@dataclass
class ObjectSpec:
    category: str
    instance: int = -1  # procedural id; -1 with `mesh_path` for a user's mesh
    mesh_path: str = ""
    pose: Pose = field(default_factory=Pose.identity)
    fixed: bool = False
    family: str = "ours"  # the procedural family `instance` is drawn from, e.g. a rack's "paper:hard"


@dataclass
class ResetRequest:
    objects: dict[str, ObjectSpec]  # role -> object
    seed: int = 0


@dataclass
class ResetReply:
    poses: dict[str, Pose]


@dataclass
class CaptureRequest:
    cameras: int = 4
    depth_noise_m: float = 0.0


@dataclass
class CaptureReply:
    frames: list[CameraFrame]
    roles: dict[str, int]  # role -> segmentation id


@dataclass
class RobotStateRequest:
    pass


@dataclass
class RobotStateReply:
    positions: np.ndarray = field(metadata=array(7))
    gripper_width: float = 0.0
    T_world_base: Pose = field(default_factory=Pose.identity)


@dataclass
class JudgeRequest:
    task: str


@dataclass
class JudgeReply:
    success: bool
    reason: str
    checks: dict[str, bool] = field(default_factory=dict)


# --- errors ---------------------------------------------------------------------------------


@dataclass
class ErrorReply:
    code: str
    message: str


REQUEST_TYPES: dict[str, type] = {
    "perception/segment": SegmentRequest,
    "perception/locate": LocateRequest,
    "descriptor/encode": EncodeRequest,
    "descriptor/descriptors": DescriptorsRequest,
    "descriptor/localize": LocalizeRequest,
    "descriptor/train_energy": EnergyTrainRequest,
    "descriptor/refine": RefineRequest,
    "solver/solve": SolveRequest,
    "solver/teach": TeachRequest,
    "solver/tasks": TasksRequest,
    "solver/sequence": SequenceRequest,
    "grasp/propose": GraspRequest,
    "planner/plan": PlanRequest,
    "planner/execute": ExecuteRequest,
    "sim/reset": ResetRequest,
    "sim/capture": CaptureRequest,
    "sim/robot_state": RobotStateRequest,
    "sim/follow": ExecuteRequest,
    "sim/judge": JudgeRequest,
}


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, 3) points moved by the 4x4 rigid transform T."""
    return points @ T[:3, :3].T + T[:3, 3]


def pair_version(version_A: str, version_B: str) -> str:
    """The model version a two-object result depends on (one name when A and B share a model)."""
    return version_A if version_A == version_B else f"{version_A}+{version_B}"

"""`rndf demo`: one pick-and-place episode through the services over Zenoh, stage by stage.

It starts the stack (or uses a running one), builds a scene of unseen instances in the sim
service, then runs capture -> perception -> solve -> grasp -> plan -> execute -> judge, timing
each stage. A stage whose service cannot do it yet stops the episode with that service's own
error, so the output always says exactly how far the real pipeline goes.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from rndf_harness.recording import EpisodeRecording
from rndf_protocol import Internal, NotFound, RndfError, Unavailable, keys
from rndf_protocol.messages import (
    CaptureReply,
    CaptureRequest,
    ExecuteReply,
    ExecuteRequest,
    Grasp,
    GraspReply,
    GraspRequest,
    JudgeReply,
    JudgeRequest,
    LocateReply,
    LocateRequest,
    ObjectSpec,
    PlanReply,
    PlanRequest,
    Pose,
    ResetReply,
    ResetRequest,
    RobotStateReply,
    RobotStateRequest,
    SegmentReply,
    SegmentRequest,
    Solution,
    SolveReply,
    SolveRequest,
    transform_points,
)
from rndf_protocol.transport import SessionConfig, call, live_services, open_session
from rndf_sim.objects import SPLITS, ObjectInstance, load_mesh_object, make_object
from rndf_sim.task_table import relation
from rndf_sim.world import ROBOT_BASE, TABLE_HEIGHT, WORKSPACE_CENTRE, foot
from rndf_solver.pegs import handle_hole, peg_line, squared_on_peg, threading_shift


class Blocked(Exception):
    """A motion the robot could not complete (held up by a contact): an outcome of the episode,
    with its stage, not an error of rndf's."""

    def __init__(self, message: str, reply: ExecuteReply | None = None) -> None:
        super().__init__(message)
        self.reply = reply  # the robot driver's word on the held-up motion: where the arm stopped


class Dropped(Exception):
    """B no longer in the hand: an outcome of the episode (the grasp slipped), not an error."""


# a hand closed this far or further holds nothing: the thinnest walls grasped (a bowl's rim,
# 3 mm) keep the fingers 3 mm or more apart; a dropped mug let them shut to 1 mm
EMPTY_HAND_M = 0.0015


@dataclass
class Episode:
    task: str
    seed: int
    recording: EpisodeRecording | None = None
    stages: list[dict] = field(default_factory=list)
    success: bool = False
    T_B: list | None = None
    reason: str = ""
    in_hand: dict = field(default_factory=dict)  # how far B had moved in the hand when looked at

    def run(self, name: str, fn: Callable[[], object]) -> object:
        start = time.perf_counter()
        try:
            result = fn()
        except (RndfError, Blocked) as exc:
            self._record({"stage": name, "ok": False, "seconds": round(time.perf_counter() - start, 3), "error": str(exc)})
            raise
        self._record({"stage": name, "ok": True, "seconds": round(time.perf_counter() - start, 3)})
        return result

    def _record(self, entry: dict) -> None:
        self.stages.append(entry)
        if self.recording is not None:
            self.recording.stage(entry["stage"], entry["ok"], entry["seconds"], entry.get("error", ""))

    def to_json(self) -> dict:
        return {
            "task": self.task,
            "seed": self.seed,
            "success": self.success,
            "reason": self.reason,
            "T_B": self.T_B,
            "in_hand": self.in_hand,
            "stages": self.stages,
        }


NARROW_FOOT_M = 0.06  # the paper's racks without a base stand on 2.3-5.1 cm; ours on 10.6 cm or more, real ones 8


def _narrow_foot(obj: ObjectInstance) -> bool:
    """Whether the object stands on a `foot` narrower than NARROW_FOOT_M across."""
    return bool(np.ptp(foot(obj), axis=0).min() < NARROW_FOOT_M)


def scene(task: str, seed: int, objects: dict[str, str | list[str]] | None = None) -> ResetRequest:
    """Unseen (test-split) instances of the task's two categories, A left and B right of the arm.
    `objects`: per category, a procedural family to draw from instead (e.g. "paper:hard"), or
    the user's mesh files to take one of. An A that B hangs on and that stands on a foot
    narrower than NARROW_FOOT_M (a rack on its post alone: half the paper's racks have no base)
    is held where it stands, as such a rack in use is mounted and as the evaluation holds every
    A: free, they fell with the mug on the peg. Every other A is free (held, our racks hung 31
    of 40 mugs against 35 free)."""
    rel = relation(task)
    rng = np.random.default_rng(seed)
    specs = {}
    for role, category, y in (("A", rel.category_A, 0.18), ("B", rel.category_B, -0.18)):
        T = np.eye(4)
        yaw = rng.uniform(0, 2 * np.pi)
        T[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
        T[:3, 3] = [WORKSPACE_CENTRE[0] + rng.uniform(-0.05, 0.05), y + rng.uniform(-0.03, 0.03), TABLE_HEIGHT + 0.002]
        instance = int(rng.choice(SPLITS["test"]))  # drawn whatever the source, so a seed places the same
        source = (objects or {}).get(category, "ours")
        if isinstance(source, str):
            held = role == "A" and rel.hangs_on_peg and _narrow_foot(make_object(category, instance, source))
            specs[role] = ObjectSpec(category, instance, pose=Pose(T), fixed=held, family=source)
        else:
            mesh = str(source[instance % len(source)])
            held = role == "A" and rel.hangs_on_peg and _narrow_foot(load_mesh_object(mesh, category))
            specs[role] = ObjectSpec(category, mesh_path=mesh, pose=Pose(T), fixed=held)
    return ResetRequest(specs, seed)


RESET_TIMEOUT_S = 300.0
APPROACH_M = 0.10  # pre-grasp / pre-place offset, then a straight final approach
LIFT_M = 0.15
GRASPS_TRIED = 30
CLOUD_SPACING_M = 0.003  # perception's default voxel: how far apart neighbouring cloud points lie


def _offset(T: np.ndarray, world: np.ndarray) -> Pose:
    out = T.copy()
    out[:3, 3] += world
    return Pose(out)


def clear_approach(A: np.ndarray, B_placed: np.ndarray, hangs: bool = False, clearance: float = 0.006) -> np.ndarray:
    """Unit direction to back B away from its place pose along which it stays clear of A: straight
    up for an object set down on A, outward along the peg for a mug hung on a rack (its handle
    is around the peg, so lifting it would catch; pegs rise 15-40 deg, so a horizontal path
    catches too). Candidates: up, along the peg B is on (first, for a relation that `hangs` B on
    a peg: the inside of a handle's hole, which meets the peg when the mug is lifted, faces the
    peg and is hardly seen, so the clouds said lifting was clear), outward from A's centre
    horizontally, tilted up a little; the first along whose straight path no point of B comes
    nearer A than `clearance` (or than it is at the place, less the clouds' 3 mm point spacing:
    a handle resting on its peg slides along it in contact) is used (up when none does)."""
    from scipy.spatial import cKDTree

    tree = cKDTree(A)
    outward = B_placed.mean(0) - A.mean(0)
    outward[2] = 0.0
    outward /= max(np.linalg.norm(outward), 1e-9)
    up = np.array([0.0, 0.0, 1.0])
    peg = peg_line(A, B_placed)
    along = [] if peg is None else [peg.axis]
    first = [*along, up] if hangs else [up, *along]
    allowed = np.minimum(clearance, tree.query(B_placed)[0] - CLOUD_SPACING_M)
    for d in (*first, outward, outward + 0.3 * up):
        d = d / np.linalg.norm(d)
        path = [B_placed + s * d for s in np.linspace(0.015, APPROACH_M, 7)]
        if all(np.all(tree.query(P)[0] >= allowed) for P in path):
            return d
    return up


def _levelled(T_B: np.ndarray, pivot: np.ndarray) -> np.ndarray:
    """T_B with its tilt taken out (the least rotation that brings its image of the vertical back
    to vertical), pivoting about `pivot`: B, standing upright now, ends upright, turned only
    about the vertical."""
    tilt, _ = Rotation.align_vectors([[0.0, 0.0, 1.0]], [T_B[:3, 2]])  # one pair: the least rotation
    tilt_out = np.eye(4)
    tilt_out[:3, :3] = tilt.as_matrix()
    tilt_out[:3, 3] = pivot - tilt_out[:3, :3] @ pivot
    return tilt_out @ T_B


def _mirrored_on_peg(T_B: np.ndarray, clouds: dict[str, np.ndarray]) -> np.ndarray | None:
    """T_B turned half round the axis across A's peg (perpendicular to it, in the vertical
    plane) through the point of the peg B hangs at: the handle stays on the peg and the body
    below it, the mug's opening faces the other way. The demos hang mugs one way round, so for
    half the racks' turns the hand holding the rim must reach in from the far side; the other
    way round it comes from the arm's side (ideal hangs judged: 20/20 either way). None when B
    is on no peg."""
    peg = peg_line(clouds["A"], transform_points(T_B, clouds["B"]))
    if peg is None:
        return None
    point, axis, _ = peg
    across = np.array([0.0, 0.0, 1.0]) - axis[2] * axis
    if np.linalg.norm(across) < 1e-6:  # a vertical peg: no "across" in the vertical plane
        return None
    turn = np.eye(4)
    turn[:3, :3] = Rotation.from_rotvec(np.pi * across / np.linalg.norm(across)).as_matrix()
    turn[:3, 3] = point - turn[:3, :3] @ point
    return turn @ T_B


@dataclass
class Place:
    T_B: np.ndarray  # where B goes
    approach: np.ndarray  # unit direction the straight last stretch comes in from
    squared: bool = False  # a hang with B's handle hole squared onto its peg (`pegs.squared_on_peg`)


def place_options(task: str, solution: Solution, clouds: dict[str, np.ndarray]) -> list[Place]:
    """The solution's T_B, then the same relation turned about the vertical through its task
    frame's origin (x_AB on this A) by the task's symmetric turns, or, for a hang, mirrored on
    its peg (`Relation.hangs_on_peg`). B stands upright on the table here, so for a task whose
    B must end upright the solution is levelled first, about that origin (or B's placed
    centre): its tilt is the solver's error (in 20 scenes of bottles it reached 27-61 deg in 3,
    which then failed; levelled, all 20 held when set in place). Each comes with the direction
    its straight last stretch comes in from (`clear_approach`); a hang is threaded onto its peg
    first and comes in along it (`_threaded`)."""
    T_B = solution.T_B.matrix
    rel = relation(task)
    centre = solution.frame.matrix[:3, 3] if solution.frame is not None else None
    if rel.needs_upright:
        T_B = _levelled(T_B, centre if centre is not None else transform_points(T_B, clouds["B"]).mean(0))
    options = [T_B]
    if centre is not None:
        for deg in rel.place_turns_deg:
            turn = np.eye(4)
            turn[:3, :3] = Rotation.from_euler("z", deg, degrees=True).as_matrix()
            turn[:3, 3] = centre - turn[:3, :3] @ centre
            options.append(turn @ T_B)
    if rel.hangs_on_peg and (mirrored := _mirrored_on_peg(T_B, clouds)) is not None:
        options.append(mirrored)
    hole = handle_hole(clouds["B"]) if rel.hangs_on_peg else None  # B's, once for every option
    return [
        _threaded(T, clouds, hole) if rel.hangs_on_peg else Place(T, clear_approach(clouds["A"], transform_points(T, clouds["B"])))
        for T in options
    ]


def _threaded(T_B: np.ndarray, clouds: dict[str, np.ndarray], hole: tuple[np.ndarray, np.ndarray] | None) -> Place:
    """T_B with B's handle hole squared onto the peg it is by (`pegs.squared_on_peg`), coming in
    along that peg; for a B with no handle found, T_B moved across the peg B is on so that the
    straight approach along it threads B on (`pegs.threading_shift`); where B is on no peg, T_B
    and `clear_approach`."""
    seat = squared_on_peg(T_B, clouds["A"], clouds["B"], hole)
    if seat is not None:
        return Place(seat.T_B, seat.axis, squared=True)
    B_placed = transform_points(T_B, clouds["B"])
    peg = peg_line(clouds["A"], B_placed)
    if peg is None:
        return Place(T_B, clear_approach(clouds["A"], B_placed, hangs=True))
    shift, _ = threading_shift(clouds["A"], B_placed, peg.axis, APPROACH_M)
    moved = T_B.copy()
    moved[:3, 3] += shift
    return Place(moved, peg.axis)


def _awkward(G_place: np.ndarray) -> bool:
    """A hand that, at the place, points back toward the arm's base or up from below: the arm
    cannot reach around to it (a top-down rim grasp of a mug hung facing the arm is one)."""
    outward = G_place[:3, 3] - ROBOT_BASE
    outward[2] = 0.0
    outward /= max(np.linalg.norm(outward), 1e-9)
    return bool(G_place[:3, 2] @ outward < -0.2 or G_place[2, 2] > 0.3)


def by_place_approach(grasps: list, places: list[np.ndarray]) -> list[tuple[int, object]]:
    """(index into places, grasp) pairs to try: the solution's own place with the grasp service's
    order first, turned places after, and any awkward pair after all the others."""
    pairs = [(k, g) for k in range(len(places)) for g in grasps]
    return sorted(pairs, key=lambda pair: _awkward(places[pair[0]] @ pair[1].pose.matrix))


def pick_request(start: np.ndarray, grasp: Grasp, obstacles: np.ndarray | None = None, target: np.ndarray | None = None) -> PlanRequest:
    """Above the grasp along its approach (clear of `target`, the object to grasp), straight in
    with the hand open to the grasp's width (what the grasp service checked clear on the way
    in), close, straight up by LIFT_M."""
    G = grasp.pose.matrix
    pre_grasp = _offset(G, -G[:3, 2] * APPROACH_M)
    lifted = _offset(G, np.array([0.0, 0.0, LIFT_M]))
    return PlanRequest(
        start,
        [pre_grasp, Pose(G), Pose(G), lifted],
        obstacles,
        [False, True, True, True],
        [grasp.width, grasp.width, 0.0, 0.0],
        target=target,
    )


def _pre_place(place: np.ndarray, approach: np.ndarray) -> Pose:
    """The hand at `place` backed off along `approach`: where the straight way in starts."""
    return _offset(place, approach * APPROACH_M)


def carry_request(start: np.ndarray, place: np.ndarray, approach: np.ndarray, carried: np.ndarray, obstacles: np.ndarray) -> PlanRequest:
    """Holding B, to the pre-place pose."""
    return PlanRequest(start, [_pre_place(place, approach)], obstacles, [False], [0.0], carried, gripper_start=0.0)


def _out_of_grasp(hand: np.ndarray) -> Pose:
    """The open hand backed out along its own axis, off the object it let go."""
    return _offset(hand, -hand[:3, 2] * APPROACH_M)


def place_request(
    start: np.ndarray, place: np.ndarray, approach: np.ndarray, carried: np.ndarray, obstacles: np.ndarray, hangs: bool
) -> PlanRequest:
    """From the pre-place (the hand there, or within a few mm of it), straight to it, straight
    in along `approach`, open, straight back out."""
    pre_place = _pre_place(place, approach)
    # after the release the open hand goes back to the pre-place, but from a hang it backs
    # out of the grasp along its own axis: back along the peg it dragged the rim along
    # with the fingers round it (for a bottle held from the side, backing out along the
    # hand knocked one of 20 over: in-process 16 against 17/20)
    backed_out = _out_of_grasp(place) if hangs else pre_place
    return PlanRequest(
        start,
        [pre_place, Pose(place), Pose(place), backed_out],
        obstacles,
        [True, True, True, True],
        [0.0, 0.0, 0.08, 0.08],
        carried,
        gripper_start=0.0,  # holding B all the way to the place
    )


@dataclass
class PickAndPlace:
    pick: PlanReply
    carry: PlanReply  # B held, to the pre-place
    place: PlanReply  # from there in, open, out: as planned before the pick, B where grasped
    T_B: np.ndarray  # where B goes
    G: np.ndarray  # the hand's pose at the grasp
    approach: np.ndarray  # unit direction B comes in from
    squared: bool = False  # the place's `Place.squared`
    others: list[Place] = field(default_factory=list)  # the other places, best first: a hang seen out of reach tries them


def plan_pick_and_place(
    session, start: np.ndarray, grasps: list, places: list[Place], clouds: dict, timeout: float, hangs: bool = False
) -> PickAndPlace:
    """Pick: above the grasp, straight down the approach, close, lift. Carry: to the pre-place
    (backed off along the place's approach). Place: `place_request`. The first (place, grasp)
    pair of `by_place_approach` whose whole motion plans is used."""
    errors = []
    for k, g in by_place_approach(grasps, [p.T_B for p in places]):
        T_B, approach = places[k].T_B, places[k].approach
        G = g.pose.matrix
        place = T_B @ G
        carried = transform_points(np.linalg.inv(G), clouds["B"])  # in the hand's frame
        stage = "pick"
        try:
            pick = call(session, keys.verb("planner", "plan"), pick_request(start, g, clouds["A"], clouds["B"]), PlanReply, timeout)
            stage = "place"
            carry_plan = carry_request(pick.trajectory.positions[-1], place, approach, carried, clouds["A"])
            carry = call(session, keys.verb("planner", "plan"), carry_plan, PlanReply, timeout)
            place_plan = place_request(carry.trajectory.positions[-1], place, approach, carried, clouds["A"], hangs)
            return PickAndPlace(
                pick,
                carry,
                call(session, keys.verb("planner", "plan"), place_plan, PlanReply, timeout),
                T_B,
                G,
                approach,
                places[k].squared,
                [p for n, p in enumerate(places) if n != k],
            )
        except RndfError as exc:
            errors.append(f"{stage}: {exc.message}")
    counts = Counter(errors)  # why, over all pairs
    raise NotFound(
        f"no grasp of {len(grasps)} at {len(places)} place poses led to a plannable pick and place: "
        + "; ".join(f"{n}x {why}" for why, n in counts.most_common())
    )


LOCATE_MIN_FITNESS = 0.6  # fewer of the seen points registered: the view is not trusted
# A mug held by its rim is located within 4.5-6 mm when tilted 85 deg in the hand (1-1.5 mm
# upright; in-process, against the simulator's pose), and slips 2-56 mm on the grasp and lift:
# a smaller shift seen than 8 mm is as likely the view's error as the mug's; one over 8 cm is
# not trusted either
LOCATE_SHIFT_M = (0.008, 0.08)


def seen_place(T_B: np.ndarray, motion: np.ndarray, hand: np.ndarray) -> np.ndarray:
    """The hand pose that puts B at T_B when B is seen to have made `motion` (from where it was
    perceived on the table) with the hand at `hand`: B sits in the hand as seen, not as
    grasped (T_B @ G when B moved with the hand from a grasp at G)."""
    return T_B @ np.linalg.inv(motion) @ hand


def _execute(session, plan: PlanReply, timeout: float, stop_force_n: float = 0.0) -> ExecuteReply:
    done = call(session, keys.verb("planner", "execute"), ExecuteRequest(plan.trajectory, stop_force_n), ExecuteReply, timeout * 3)
    if not done.ok:
        raise Blocked(done.message, done)
    return done


# A handle goes onto its peg with 1.5-8 mm to spare, and B is seen in the hand 2-2.6 mm off: the
# straight way in is a guarded motion. A contact of HANG_STOP_FORCE_N stops it (the rack, a free
# body, slid under 0.5-2 N; unguarded the hand pushed it 2-7 cm); stopped short of the place, B
# backs out and comes in again moved HANG_SEARCH_STEP_M across the peg the way the contact pushed
# it, up to HANG_TRIES times, and is let go where the last try stopped: held at a peg's end, a
# mug often still drops onto the peg and hangs (4 of the 7 hung in 20 in-process episodes)
HANG_STOP_FORCE_N = 1.5
HANG_SEARCH_STEP_M = 0.003
HANG_TRIES = 4
# stopped within this of the place, the handle is round the peg: B is let go there
HANG_ARRIVED_M = 0.015


# the fingers opened this far (of the 80 mm commanded) have let B go
RELEASED_M = 0.07


def _let_go(session, plan: PlanReply, obstacles: np.ndarray, timeout: float) -> None:
    """A motion that opens the hand on B and backs it out. Held up after the fingers opened (B,
    swinging into its hang, fell against the hand and wedged it), the open hand backs away again
    from where it stopped, straight up or back along its own axis: B is judged where it came to
    rest once the hand is clear of it. Still held up: `Blocked`."""
    try:
        _execute(session, plan, timeout)
        return
    except Blocked as exc:
        held_up = exc
    state = call(session, keys.verb("sim", "robot_state"), RobotStateRequest(), RobotStateReply, timeout)
    stopped = held_up.reply
    if state.gripper_width < RELEASED_M or stopped is None or stopped.tool_pose is None:
        raise held_up
    hand = stopped.tool_pose.matrix
    for away in (_offset(hand, np.array([0.0, 0.0, APPROACH_M])), _out_of_grasp(hand)):
        request = PlanRequest(stopped.final_positions, [away], obstacles, [True], [0.08], gripper_start=0.08)
        try:
            _execute(session, call(session, keys.verb("planner", "plan"), request, PlanReply, timeout), timeout)
            return
        except (NotFound, Blocked):
            continue
    raise held_up


def insert_request(start: np.ndarray, place: np.ndarray, approach: np.ndarray, carried: np.ndarray, obstacles: np.ndarray) -> PlanRequest:
    """Holding B, straight to the pre-place (from the pre-place, or from a stop near it), then
    straight in along `approach`."""
    return PlanRequest(start, [_pre_place(place, approach), Pose(place)], obstacles, [True, True], [0.0, 0.0], carried, gripper_start=0.0)


def release_request(start: np.ndarray, hand: np.ndarray, obstacles: np.ndarray) -> PlanRequest:
    """Open where the hand is, then back out along the hand's own axis (out of the grasp: back
    along the peg the fingers would drag the handle with them)."""
    return PlanRequest(start, [Pose(hand), _out_of_grasp(hand)], obstacles, [True, True], [0.08, 0.08], gripper_start=0.0)


def hang(
    ep: Episode,
    session,
    start: np.ndarray,
    options: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
    A: np.ndarray,
    timeout: float,
    look_again: Callable[[np.ndarray, int], tuple[np.ndarray, np.ndarray, np.ndarray] | None] | None = None,
) -> int:
    """B in the hand at the pre-place, hung on its peg by guarded straight moves in (see
    HANG_STOP_FORCE_N), then let go and the hand backed out. `options`: (the hand's pose at the
    place, B's points in the hand's frame, the unit direction the way in comes from), best
    first; the first whose way in the arm can reach is used and its index returned. None
    reachable: the planner's NotFound, before anything moved. Where the way in first stops
    short, `look_again(the hand's pose there, the option's index)` may give a new option to
    come in to; a later way in out of reach ends the search where it is."""

    def first_reachable(q: np.ndarray, candidates: list) -> tuple[int, PlanReply] | None:
        for k, (target, carried, approach) in enumerate(candidates):
            try:
                return k, call(session, keys.verb("planner", "plan"), insert_request(q, target, approach, carried, A), PlanReply, timeout)
            except NotFound:
                continue
        return None

    reached = first_reachable(start, options[:-1]) or (len(options) - 1, None)
    used, insert = reached
    target, carried, approach = options[used]
    if insert is None:  # the last one: out of reach too, the planner's NotFound says why
        insert = call(session, keys.verb("planner", "plan"), insert_request(start, target, approach, carried, A), PlanReply, timeout)
    q, stops, ahead = start, [], []
    for attempt in range(HANG_TRIES):
        if attempt:
            reached = first_reachable(q, ahead)
            if reached is None:
                break
            target, carried, approach = ahead[reached[0]]
            insert = reached[1]
        done = _execute(session, insert, timeout, HANG_STOP_FORCE_N)
        if done.tool_pose is None:
            raise Internal("the robot driver reports no tool pose: a guarded hang needs it")
        q, hand = done.final_positions, done.tool_pose.matrix
        if not done.stopped:
            break
        short = float((hand[:3, 3] - target[:3, 3]) @ approach)
        stops.append({"short_mm": round(short * 1e3, 1), "force_n": round(float(np.linalg.norm(done.force)), 1)})
        if short < HANG_ARRIVED_M:
            break
        across = done.force - (done.force @ approach) * approach
        stepped = target.copy()
        stepped[:3, 3] += HANG_SEARCH_STEP_M * across / max(float(np.linalg.norm(across)), 1e-9)
        ahead = [(stepped, carried, approach)]
        # stopped far short, B sits in the hand otherwise than it was seen: four blind steps
        # across stopped at the same 58 mm (and 85 mm) in two rack episodes. The place as seen
        # again first, the step across where that is out of reach
        if look_again is not None and len(stops) == 1 and (seen := look_again(hand, used)) is not None:
            ahead.insert(0, seen)
    ep.in_hand["stops"] = stops
    try:
        release = call(session, keys.verb("planner", "plan"), release_request(q, hand, A), PlanReply, timeout)
    except NotFound:  # stopped where the hand cannot back out straight: it only opens
        release = call(
            session, keys.verb("planner", "plan"), PlanRequest(q, [Pose(hand)], A, [True], [0.08], gripper_start=0.0), PlanReply, timeout
        )
    _let_go(session, release, A, timeout)
    return used


@dataclass
class Sighting:
    motion: np.ndarray  # B's motion from where it was perceived on the table, as best known
    cloud: np.ndarray | None  # B's points as seen now (world), when the view is trusted
    moved: bool  # B was seen to have moved in the hand (8 mm to 8 cm): `motion` is the seen one


def look(ep: Episode, session, clouds: dict, expected: np.ndarray, timeout: float, notes: dict) -> Sighting:
    """B looked at in the hand (`perception/locate`, starting from B's motion `expected`): its
    motion as seen for a shift of 8 mm to 8 cm, else the expected one. An untrusted view, or B
    not found near the hand, leaves the expected motion. What was seen goes into `notes`."""
    frames = call(session, keys.verb("sim", "capture"), CaptureRequest(cameras=4), CaptureReply, timeout)
    try:
        request = LocateRequest(frames.frames, clouds["B"], Pose(expected), static=clouds["A"])
        seen = ep.run("locate", lambda: call(session, keys.verb("perception", "locate"), request, LocateReply, timeout))
    except NotFound:
        return Sighting(expected, None, False)  # B not near the hand: the judge will tell where it is
    moved = transform_points(seen.motion.matrix, clouds["B"]) - transform_points(expected, clouds["B"])
    shift = float(np.linalg.norm(moved, axis=1).max())
    notes.update({"fitness": round(seen.fitness, 3), "rmse_mm": round(seen.rmse_m * 1e3, 2), "shift_mm": round(shift * 1e3, 1)})
    if ep.recording is not None:
        ep.recording.cloud("B_in_hand", seen.cloud)
    if seen.fitness < LOCATE_MIN_FITNESS or shift > LOCATE_SHIFT_M[1]:
        return Sighting(expected, None, False)
    corrected = shift >= LOCATE_SHIFT_M[0]
    return Sighting(seen.motion.matrix if corrected else expected, seen.cloud, corrected)


def placed_as_seen(sight: Sighting, place: Place, hand: np.ndarray, clouds: dict, hangs: bool) -> tuple[np.ndarray, np.ndarray, bool]:
    """(the hand pose that puts B at `place` as B sits in the hand, B's points in the hand's
    frame, whether that differs from the place as B was expected) with the hand at `hand`
    when B was seen; a hang threaded onto its peg with B's points as seen
    (`pegs.threading_shift`)."""
    target = seen_place(place.T_B, sight.motion, hand)
    held = transform_points(np.linalg.inv(hand) @ sight.motion, clouds["B"])
    if not (hangs and sight.cloud is not None and not place.squared):
        return target, held, sight.moved
    # B's points as seen now, brought in with the hand, threaded onto the peg directly: the
    # registration is 2-2.6 mm off for a mug tilted to hang, the peg leaves 1.5-8 mm (a squared
    # hang is not: the hand's view of the handle finds its hole worse than that)
    in_place = transform_points(target @ np.linalg.inv(hand), sight.cloud)
    across, _ = threading_shift(clouds["A"], in_place, place.approach, APPROACH_M)
    target = target.copy()
    target[:3, 3] += across
    return target, held, True


def carry_and_place(ep: Episode, session, plan: PickAndPlace, clouds: dict, timeout: float, hangs: bool) -> None:
    """B held: carried to the pre-place, looked at there (`look`: held by friction, it may have
    turned or slid in the fingers on the lift and the carry), then set in place from where it is
    seen, not where it was grasped (`placed_as_seen`). A hang is put on by guarded moves
    (`hang`) at its place as seen or, out of the arm's straight reach, at the other places as
    seen, then as planned; and looked at again where its way in first stops short. Any other
    place as seen but out of reach is put as planned."""
    G, T_B = plan.G, plan.T_B
    hand = _pre_place(T_B @ G, plan.approach).matrix  # where the carry left the hand
    at_pre_place = ep.run("carry", lambda: _execute(session, plan.carry, timeout))
    state = call(session, keys.verb("sim", "robot_state"), RobotStateRequest(), RobotStateReply, timeout)
    if state.gripper_width < EMPTY_HAND_M:
        raise Dropped(f"dropped on the lift or the carry (the fingers closed to {state.gripper_width * 1e3:.1f} mm)")
    sight = look(ep, session, clouds, hand @ np.linalg.inv(G), timeout, ep.in_hand)  # expected: B moved with the hand
    chosen = Place(T_B, plan.approach, plan.squared)
    q = at_pre_place.final_positions
    if hangs:
        # (target, B in the hand, approach, its place, whether as seen); B seen moved in the
        # hand, the other places as seen come before the chosen one as planned: 3 of 5 rack
        # misses had B 3.5-5 cm off in the hand and the place as seen out of reach
        options = []
        for place in [chosen, *plan.others] if sight.moved else [chosen]:
            target, held, replan = placed_as_seen(sight, place, hand, clouds, hangs)
            if replan:
                options.append((target, held, place.approach, place, True))
        options.append((T_B @ G, transform_points(np.linalg.inv(G), clouds["B"]), plan.approach, chosen, False))

        def again(stopped_at: np.ndarray, used: int) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
            expected = stopped_at @ np.linalg.inv(hand) @ sight.motion  # B moved with the hand since
            second = look(ep, session, clouds, expected, timeout, ep.in_hand.setdefault("again", {}))
            if second.cloud is None:
                return None
            place = options[used][3]
            target, held, _ = placed_as_seen(second, place, stopped_at, clouds, hangs)
            return target, held, place.approach

        used = ep.run("place", lambda: hang(ep, session, q, [o[:3] for o in options], clouds["A"], timeout, again))
        ep.in_hand["corrected"] = options[used][4]
        ep.in_hand["other_place"] = options[used][3] is not chosen
        return
    final = plan.place
    target, held, replan = placed_as_seen(sight, chosen, hand, clouds, hangs)
    if replan:
        try:
            final = call(
                session, keys.verb("planner", "plan"), place_request(q, target, plan.approach, held, clouds["A"], False), PlanReply, timeout
            )
        except NotFound:
            pass  # out of the arm's straight reach: the place as planned
        ep.in_hand["corrected"] = final is not plan.place
    ep.run("place", lambda: _let_go(session, final, clouds["A"], timeout))


def run_episode(
    session, task: str, seed: int, timeout: float = 60.0, recording: EpisodeRecording | None = None, objects: dict | None = None
) -> Episode:
    ep = Episode(task, seed, recording)
    rel = relation(task)
    cat_a, cat_b = rel.category_A, rel.category_B
    try:
        # a first reset of an instance decomposes its collision hulls (10-30 s, over 60 s on a
        # loaded machine: 7 of 20 bowl episodes timed out beside an eval), cached from then on
        ep.run("scene", lambda: call(session, keys.verb("sim", "reset"), scene(task, seed, objects), ResetReply, RESET_TIMEOUT_S))
        frames = ep.run("capture", lambda: call(session, keys.verb("sim", "capture"), CaptureRequest(cameras=4), CaptureReply, timeout))
        seg = ep.run(
            "perception",
            lambda: call(
                session, keys.verb("perception", "segment"), SegmentRequest(frames.frames, {"A": cat_a, "B": cat_b}), SegmentReply, timeout
            ),
        )
        # the relation first (it needs only the clouds), then how to carry it out
        solved = ep.run("solve", lambda: call(session, keys.verb("solver", "solve"), SolveRequest(task, seg.clouds), SolveReply, timeout))
        ep.T_B = solved.T_B.matrix.tolist()
        if recording is not None:
            for role, cloud in seg.clouds.items():
                recording.cloud(role, cloud)
            recording.cloud("B_solved", transform_points(solved.T_B.matrix, seg.clouds["B"]))
            recording.pose("T_B", solved.T_B.matrix)
        # every returned solution's places, the best one's first: where the arm cannot reach
        # the best hang, a runner-up (another peg, or the same one otherwise turned) may do
        places = [p for solution in solved.solutions for p in place_options(task, solution, seg.clouds)]
        grasps = ep.run(
            "grasp",
            lambda: call(
                session,
                keys.verb("grasp", "propose"),
                GraspRequest(seg.clouds["B"], seg.clouds["A"], GRASPS_TRIED, [Pose(p.T_B) for p in places]),
                GraspReply,
                timeout,
            ),
        )
        state = call(session, keys.verb("sim", "robot_state"), RobotStateRequest(), RobotStateReply, timeout)
        plan = ep.run(
            "plan", lambda: plan_pick_and_place(session, state.positions, grasps.grasps, places, seg.clouds, timeout, rel.hangs_on_peg)
        )
        ep.T_B = plan.T_B.tolist()
        if recording is not None:
            for k, g in enumerate(grasps.grasps[:5]):
                recording.pose(f"grasps/{k}", g.pose.matrix)
        ep.run("pick", lambda: _execute(session, plan.pick, timeout))
        carry_and_place(ep, session, plan, seg.clouds, timeout, rel.hangs_on_peg)
        verdict = ep.run("judge", lambda: call(session, keys.verb("sim", "judge"), JudgeRequest(task), JudgeReply, timeout))
        ep.success = verdict.success
        ep.reason = verdict.reason
    except Blocked as exc:
        ep.reason = f"{ep.stages[-1]['stage']} blocked: {exc}"
        ep.success = False
    except Dropped as exc:
        ep.reason = str(exc)
        ep.success = False
    except RndfError as exc:
        ep.reason = str(exc)
        ep.success = False
    return ep


def summarise(episodes: list[Episode]) -> dict:
    """Per stage: the fraction of episodes that got through it (of those that reached it); the
    failures' reasons, and each missed episode's seed."""
    out: dict = {"episodes": len(episodes), "success_rate": float(np.mean([e.success for e in episodes]))}
    for stage in ("perception", "solve", "grasp", "plan", "pick", "carry", "locate", "place"):
        reached = [st for e in episodes for st in e.stages if st["stage"] == stage]
        out[f"{stage}_ok"] = f"{sum(st['ok'] for st in reached)}/{len(reached)}"
    out["failures"] = sorted({e.reason for e in episodes if not e.success})
    # which scene failed how, to replay it (`--seed N`)
    out["misses"] = [{"seed": e.seed, "reason": e.reason[:160]} for e in episodes if not e.success]
    return out


def demo(
    task: str,
    seed: int,
    as_json: bool,
    endpoint: str | None = None,
    episodes: int = 1,
    record_dir: str | None = "runs/demo",
    save: str | None = None,
    objects: dict | None = None,
) -> int:
    from rndf_client.launcher import Launcher

    launcher, session = None, None
    try:
        session = open_session(SessionConfig.from_env(**({"connect": (endpoint,)} if endpoint else {})))
        if {s for s, _ in live_services(session)} != set(keys.SERVICES):
            session.close()
            session = None
    except Unavailable:
        session = None
    try:
        if session is None:  # no complete stack running: bring one up for this episode
            print("starting the stack (router + services)...", file=sys.stderr, flush=True)  # stdout: the --json outcome alone
            shared = {}
            if record_dir:  # the services join the episode's recording, one .rrd per process
                shared = {"RNDF_RERUN": f"save:{Path(record_dir) / 'services'}", "RNDF_RECORDING_ID": f"rndf-demo-{task}-{seed}"}
                os.environ["RNDF_RECORDING_ID"] = shared["RNDF_RECORDING_ID"]
            launcher = Launcher(log_dir=Path("logs/services"), extra_env=shared)
            launcher.start()
            session = open_session(SessionConfig(connect=(launcher.endpoint,)))
        eps = []
        # on stderr, and only for several episodes: stdout carries the --json outcome alone
        progress = tqdm(total=episodes, desc=f"demo {task}", unit="episode", file=sys.stderr, disable=episodes == 1)
        for k in range(episodes):
            rec = EpisodeRecording(Path(record_dir) / f"{task}_seed{seed + k}.rrd", task, seed + k) if record_dir else None
            eps.append(run_episode(session, task, seed + k, recording=rec, objects=objects))
            if rec is not None:
                rec.close()
            progress.update()
            progress.set_postfix(success=f"{sum(e.success for e in eps)}/{len(eps)}")
        progress.close()
    finally:
        if session is not None:
            session.close()
        if launcher is not None:
            launcher.stop()
    if episodes > 1:
        summary = {"task": task, **summarise(eps)}
        if save:
            from rndf_harness.results import save_record

            save_record(
                save,
                f"Pick and place through the services ({task})",
                summary,
                "Unseen instances upright on the table; every stage over Zenoh (perception, solve, grasp, plan, execute on the simulated Panda), judged by the paper's criteria. x/y: episodes that got through a stage of those that reached it.",
            )
        print(json.dumps(summary if not as_json else {**summary, "episodes_detail": [e.to_json() for e in eps]}))
    elif as_json:
        print(json.dumps(eps[0].to_json()))
    else:
        ep = eps[0]
        for st in ep.stages:
            mark = "ok " if st["ok"] else "FAILED"
            print(f"  {st['stage']:<11} {mark:<6} {st['seconds']:7.3f} s  {st.get('error', '')}")
        print(f"{task} seed {seed}: {'success' if ep.success else 'not a success'} ({ep.reason})")
        if record_dir:
            print(f"recording: {Path(record_dir) / f'{task}_seed{seed}.rrd'} (open with `rerun FILE`)")
    return 0 if all(e.success for e in eps) else 1

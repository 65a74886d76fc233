"""IK, collision-free planning and timing for the Panda, in-process."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rndf_planner.config import PlannerConfig
from rndf_planner.core import GRIPPER_PAUSE_S, PlannerCore
from rndf_planner.kinematics import HOME
from rndf_planner.planning import ACCELERATION_LIMIT, Scene
from rndf_protocol import InvalidArgument, NotFound
from rndf_protocol.messages import PlanRequest, Pose


@pytest.fixture(scope="module")
def core():
    return PlannerCore(PlannerConfig())


def _down(x: float, y: float, z: float) -> Pose:
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # tool z pointing down
    T[:3, 3] = [x, y, z]
    return Pose(T)


def test_ik_reaches_the_pose_within_limits(core):
    robot = core.robot
    for target in [_down(0.5, 0.1, 0.85), _down(0.4, -0.25, 0.75), _down(0.6, 0.0, 0.7)]:
        q = robot.ik(target.matrix, [HOME])
        assert q is not None
        assert np.all(q >= robot.lower - 1e-9) and np.all(q <= robot.upper + 1e-9)
        np.testing.assert_allclose(robot.fk(q), target.matrix, atol=1e-3)
    assert robot.ik(_down(2.0, 0.0, 0.8).matrix, [HOME]) is None


def test_ik_with_an_acceptance_test_finds_another_branch(core):
    """Where the nearest configuration is rejected (as one in collision would be), IK returns a
    different one that still reaches the pose, and None only when it finds none accepted."""
    robot = core.robot
    target = _down(0.5, 0.1, 0.85).matrix
    nearest = robot.ik(target, [HOME])
    q = robot.ik(target, [HOME], random_seeds=16, accept=lambda c: np.abs(c - nearest).max() > 0.3)
    assert q is not None and np.abs(q - nearest).max() > 0.3
    np.testing.assert_allclose(robot.fk(q), target, atol=1e-3)
    assert robot.ik(target, [HOME], accept=lambda c: False) is None


def test_plan_is_timed_within_limits_and_ends_at_the_goal(core):
    goal = _down(0.55, 0.15, 0.8)
    reply = core.plan(PlanRequest(HOME, [goal]))
    traj = reply.trajectory
    assert np.all(np.diff(traj.times) > 0)
    np.testing.assert_allclose(traj.positions[0], HOME)
    np.testing.assert_allclose(core.robot.fk(traj.positions[-1]), goal.matrix, atol=2e-3)
    dt = np.diff(traj.times)[:, None]
    vel = np.diff(traj.positions, axis=0) / dt
    assert np.all(np.abs(vel) <= core.robot.velocity_limit * core.cfg.speed * 1.1 + 1e-3)
    acc = np.diff(vel, axis=0) / dt[1:]
    assert np.percentile(np.abs(acc) / (ACCELERATION_LIMIT * core.cfg.speed), 99) < 1.5


def test_plan_avoids_obstacle_points(core):
    # a wall of points between the start pose and the goal
    ys = np.linspace(-0.05, 0.05, 15)
    zs = np.linspace(0.63, 1.05, 30)
    xs = np.linspace(0.35, 0.7, 30)
    wall = np.array([[x, y, z] for x in xs for y in ys[::7] for z in zs])
    start = core.robot.ik(_down(0.5, 0.25, 0.8).matrix, [HOME])
    goal = _down(0.5, -0.25, 0.8)
    reply = core.plan(PlanRequest(start, [goal], obstacles=wall))
    scene = Scene(core.robot, wall, core.cfg.table_height)
    assert all(scene.valid(q) for q in reply.trajectory.positions[::3])
    np.testing.assert_allclose(core.robot.fk(reply.trajectory.positions[-1])[:3, 3], goal.matrix[:3, 3], atol=2e-3)


def test_straight_final_approach_and_gripper_channel(core):
    pre, grasp = _down(0.55, 0.0, 0.85), _down(0.55, 0.0, 0.75)
    reply = core.plan(PlanRequest(HOME, [pre, grasp], linear=[False, True], gripper=[0.08, 0.02]))
    traj = reply.trajectory
    tcp = np.array([core.robot.fk(q)[:3, 3] for q in traj.positions])
    after = tcp[np.argmin(np.linalg.norm(tcp - pre.matrix[:3, 3], axis=1)) :]
    off_line = np.linalg.norm(after[:, :2] - [0.55, 0.0], axis=1)
    assert off_line.max() < 0.005, "the final approach must follow the straight tool line"
    assert traj.gripper[0] == pytest.approx(0.08) and traj.gripper[-1] == pytest.approx(0.02)


def test_a_plan_that_starts_holding_keeps_the_gripper_closed_until_told(core):
    """A place starts with the object in hand: the gripper stays at `gripper_start` on the way
    and opens only where the waypoints say (it used to open at once and drop the object)."""
    pre, place = _down(0.55, 0.1, 0.85), _down(0.55, 0.1, 0.78)
    reply = core.plan(PlanRequest(HOME, [pre, place, pre], linear=[False, True, True], gripper=[0.0, 0.08, 0.08], gripper_start=0.0))
    traj = reply.trajectory
    tcp = np.array([core.robot.fk(q)[:3, 3] for q in traj.positions])
    opened = int(np.argmax(traj.gripper > 0.0))
    assert opened > 0 and np.all(traj.gripper[:opened] == 0.0)
    assert np.linalg.norm(tcp[opened] - place.matrix[:3, 3]) < 0.005, "it opened before reaching the place pose"
    with pytest.raises(InvalidArgument, match="gripper_start"):
        core.plan(PlanRequest(HOME, [pre], gripper_start=0.5))


def test_the_arm_holds_still_while_the_gripper_moves(core):
    """A release opens where the hand stopped and only then backs out: the width is commanded
    as the arm stops and the arm stays for the whole pause (opening as it left, the fingers
    dragged a bowl off its mug)."""
    pre, place = _down(0.55, 0.1, 0.85), _down(0.55, 0.1, 0.78)
    traj = core.plan(
        PlanRequest(HOME, [pre, place, pre], linear=[False, True, True], gripper=[0.0, 0.08, 0.08], gripper_start=0.0)
    ).trajectory
    opened = int(np.argmax(traj.gripper > 0.0))
    held = traj.times <= traj.times[opened - 1] + GRIPPER_PAUSE_S + 1e-9
    moving = np.flatnonzero(~held)
    assert traj.times[opened] - traj.times[opened - 1] <= 2 / 240, "the width must change as the arm stops"
    np.testing.assert_allclose(traj.positions[held][opened - 1 :], traj.positions[opened - 1][None].repeat(held.sum() - opened + 1, 0))
    assert len(moving) and np.abs(traj.positions[moving[-1]] - traj.positions[opened]).max() > 0.01, "it must then back out"


def test_bad_requests(core):
    with pytest.raises(InvalidArgument, match="waypoints"):
        core.plan(PlanRequest(HOME, []))
    with pytest.raises(InvalidArgument, match="joint limits"):
        core.plan(PlanRequest(np.full(7, 4.0), [_down(0.5, 0.0, 0.8)]))
    with pytest.raises(InvalidArgument, match="linear"):
        core.plan(PlanRequest(HOME, [_down(0.5, 0.0, 0.8)], linear=[True, False]))
    with pytest.raises(NotFound, match="inverse-kinematics"):
        core.plan(PlanRequest(HOME, [_down(1.5, 0.0, 0.8)]))


def _tilts(core, positions: np.ndarray, start: np.ndarray) -> np.ndarray:
    up = core.robot.fk(start)[2, :3]  # world up in the tool frame at the start
    return np.degrees(np.arccos(np.clip([core.robot.fk(q)[2, :3] @ up for q in positions], -1, 1)))


def test_a_held_object_that_starts_and_ends_level_is_carried_level(core):
    """Around a wall the free path tilted the hand 25 deg; something held that is level at both
    ends (a bottle to set down upright) stays within `carry_tilt_deg` all the way."""
    ys, zs, xs = np.linspace(-0.05, 0.05, 15)[::7], np.linspace(0.63, 1.05, 30), np.linspace(0.35, 0.7, 30)
    wall = np.array([[x, y, z] for x in xs for y in ys for z in zs])
    stick = np.array([[0.0, 0.0, z] for z in np.linspace(0.0, 0.08, 5)])  # held along the tool axis
    start = core.robot.ik(_down(0.5, 0.25, 0.8).matrix, [HOME])
    traj = core.plan(PlanRequest(start, [_down(0.5, -0.25, 0.8)], obstacles=wall, carried=stick, gripper_start=0.0)).trajectory
    # checked at the planner's states; the timed spline between them may stray a little
    assert _tilts(core, traj.positions, start).max() < core.cfg.carry_tilt_deg + 2.0
    vel = np.diff(traj.positions, axis=0) / np.diff(traj.times)[:, None]
    assert np.all(np.abs(vel) <= core.robot.velocity_limit * core.cfg.carry_speed * 1.1 + 1e-3), "carried at the slower speed"
    # an object turned on its way (a mug to hang) is not held level
    turned = _down(0.5, -0.2, 0.85).matrix @ np.block(
        [[Rotation.from_euler("x", 60, degrees=True).as_matrix(), np.zeros((3, 1))], [0, 0, 0, 1]]
    )
    traj = core.plan(PlanRequest(start, [Pose(turned)], carried=stick, gripper_start=0.0)).trajectory
    assert _tilts(core, traj.positions[-1:], start)[0] == pytest.approx(60.0, abs=1.0)


def test_a_start_just_past_a_limit_is_planned_from_within_it(core):
    """A measured state can sit a hair past a limit (a joint pushed there under load); it is
    planned from the nearest configuration within the limits, and only well past them refused."""
    start = np.array(HOME, float)
    start[3] = core.robot.upper[3] + 0.01
    trajectory = core.plan(PlanRequest(start, [_down(0.5, 0.0, 0.8)])).trajectory
    assert np.all(trajectory.positions <= core.robot.upper + 1e-9) and np.all(trajectory.positions >= core.robot.lower - 1e-9)
    start[3] = core.robot.upper[3] + 0.05
    with pytest.raises(InvalidArgument, match="joint limits"):
        core.plan(PlanRequest(start, [_down(0.5, 0.0, 0.8)]))


def test_a_carried_object_is_checked_between_the_arms_checks(core):
    """The arm swings its base joint by 0.2 rad holding a point on a 30 cm lever from the hand; a peg-thin
    cluster of obstacle points lies on that point's arc half-way between two of the arm's
    checks FREE_CHECK_STEP_RAD apart: both of those configurations are clear, the motion is not. Moved
    off the arc by 2 cm, the same peg leaves the motion clear."""
    from rndf_planner.planning import FREE_CHECK_STEP_RAD
    from rndf_protocol.messages import transform_points

    start = np.asarray(HOME, float)
    goal = start.copy()
    goal[0] += 0.2
    held = np.array([[0.3, 0.0, 0.1]])  # in the tool frame: ahead of the fingers and 30 cm out (a long lever)
    between = start.copy()
    between[0] += 1.5 * FREE_CHECK_STEP_RAD  # half-way between two of the arm's checks
    at = transform_points(core.robot.fk(between), held)[0]
    peg = at + np.linspace(-0.005, 0.005, 5)[:, None] * [0.0, 0.0, 1.0]
    scene = Scene(core.robot, peg, core.cfg.table_height, carried=held)
    checks = [start + (goal - start) * s for s in np.linspace(0, 1, round(0.2 / FREE_CHECK_STEP_RAD) + 1)]
    assert all(scene.valid(q) for q in checks), "every one of the arm's checks is clear of the peg"
    assert not scene.segment_valid(start, goal)
    aside = Scene(core.robot, peg + [0.0, 0.0, 0.02], core.cfg.table_height, carried=held)
    assert aside.segment_valid(start, goal), "2 cm off the arc, the peg is passed"


def test_the_same_request_plans_the_same_path_whatever_was_planned_before(core):
    """OMPL's sampling is reseeded from each request: a plan around a wall repeats to the bit,
    after other plans in the same process too (a demo's episode must not depend on the ones
    before it), and its budget is counted in iterations, not seconds."""
    ys, zs, xs = np.linspace(-0.05, 0.05, 15)[::7], np.linspace(0.63, 1.05, 30), np.linspace(0.35, 0.7, 30)
    wall = np.array([[x, y, z] for x in xs for y in ys for z in zs])
    start = core.robot.ik(_down(0.5, 0.25, 0.8).matrix, [HOME])
    request = PlanRequest(start, [_down(0.5, -0.25, 0.8)], obstacles=wall)
    first = core.plan(request).trajectory
    core.plan(PlanRequest(start, [_down(0.45, -0.2, 0.85)], obstacles=wall))  # another plan in between
    again = core.plan(request).trajectory
    np.testing.assert_array_equal(first.positions, again.positions)
    assert len(first.times) > 2 and not Scene(core.robot, wall, core.cfg.table_height).segment_valid(start, first.positions[-1])


def test_a_wrist_folded_onto_the_forearm_is_not_a_valid_configuration(core):
    """Joint 6 near its lower limit brings the hand onto link 5 for most turns of joint 7 (the
    simulated arm stuck there on a carry, 0.3 rad off its path); home and the same arm with the
    wrist straightened are clear."""
    scene = Scene(core.robot, np.zeros((0, 3)), core.cfg.table_height)
    folded = HOME.copy()
    folded[5:] = [0.0, 2.356]
    assert core.robot.self_collides(folded) and not scene.valid(folded)
    assert not core.robot.self_collides(HOME) and scene.valid(HOME)


def test_the_fingertips_are_checked_on_free_motions_and_not_on_straight_ones(core):
    """A point between closed fingertips (at the tool centre), or at an open one, blocks a
    free-space goal there; open fingers pass either side of the first, and the arm alone (the
    check of a straight final approach, which ends beside its object) clears both."""
    robot = core.robot
    q = robot.ik(_down(0.5, 0.1, 0.85).matrix, [HOME])
    tcp = robot.fk(q)
    between, at_open_finger = tcp[:3, 3], tcp[:3, 3] + 0.045 * tcp[:3, 1]
    for point in (between, at_open_finger):
        assert Scene(robot, point[None], core.cfg.table_height).valid(q)
    assert not Scene(robot, between[None], core.cfg.table_height).with_fingers(0.0).valid(q)
    assert Scene(robot, between[None], core.cfg.table_height).with_fingers(0.08).valid(q)
    assert not Scene(robot, at_open_finger[None], core.cfg.table_height).with_fingers(0.08).valid(q)


def test_free_motions_keep_clear_of_the_target_and_straight_ones_reach_it(core):
    """`target` (the object to grasp, here just where the open fingertips would close on it):
    the hand may not arrive round it through free space, but the straight way in plans."""
    above = _down(0.5, 0.1, 0.85)
    grasp = _down(0.5, 0.1, 0.75)
    target = grasp.matrix[:3, 3] + np.outer([-1.0, 1.0], 0.045 * grasp.matrix[:3, 1])
    with pytest.raises(NotFound):
        core.plan(PlanRequest(HOME, [grasp], target=target))
    plan = core.plan(PlanRequest(HOME, [above, grasp], linear=[False, True], target=target))
    np.testing.assert_allclose(core.robot.fk(plan.trajectory.positions[-1]), grasp.matrix, atol=2e-3)


def test_a_hand_closed_on_a_held_object_is_modelled_open_by_it(core):
    """Commanded shut, the fingers stop on the held object's outermost points between the open
    pads (a mug held across its body), not on points outside them (the far wall of a mug
    held by its rim)."""
    across_body = np.array([[0.0, -0.03, 0.0], [0.0, 0.03, 0.005], [0.0, 0.07, 0.0], [0.05, 0.0, 0.0]])
    assert core._opening(0.0, across_body) == pytest.approx(0.06)
    assert core._opening(0.0, None) == 0.0
    assert core._opening(0.0, np.array([[0.05, 0.0, 0.0]])) == 0.0
    assert core._opening(0.08, across_body) == 0.08


def test_the_arm_is_checked_by_its_links_collision_hulls(core):
    """A point at the hand's end, 10 cm out along its closing axis (spheres fitted by hand
    reached 8.5 cm, and 9.5 with the margin), blocks the arm; 2 cm farther out it does not. A
    table raised to the lowest point of the links' hulls refuses the arm, one 1 cm below it not."""
    robot = core.robot
    q = robot.ik(_down(0.5, 0.1, 0.85).matrix, [HOME])
    hand = robot.links(q)[-1]  # the hand's frame: y across it, z towards the fingers
    by_the_end, beyond = ((hand @ [0.0, y, 0.03, 1.0])[:3] for y in (0.1, 0.12))
    assert not Scene(robot, by_the_end[None], core.cfg.table_height).valid(q)
    assert Scene(robot, beyond[None], core.cfg.table_height).valid(q)
    poses = robot.links(q)
    lowest = min((h.vertices @ T[2, :3]).min() + T[2, 3] for T, h in zip(poses, robot.hulls, strict=True))
    assert Scene(robot, np.zeros((0, 3)), lowest - 0.01).valid(q)
    assert not Scene(robot, np.zeros((0, 3)), lowest + 0.001).valid(q)

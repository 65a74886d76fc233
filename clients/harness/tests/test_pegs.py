"""The hang's geometry from clouds (`rndf_solver.pegs`, tested here on the procedural mugs): the
peg B is on, the hole in B's handle, the squaring and the shift that thread B onto the peg, and
the solver's last step that seats its hangs with them."""

import warnings

import numpy as np
import pytest

from rndf_protocol.messages import Pose, Solution, transform_points
from rndf_solver.pegs import THREAD_REACH_M, peg_line, threading_shift

RISE_DEG = 30.0
PEG_ROOT = np.array([0.0, 0.0, 0.25])
PEG_RADIUS = 0.005


def _rise() -> np.ndarray:
    return np.array([np.cos(np.radians(RISE_DEG)), 0.0, np.sin(np.radians(RISE_DEG))])


def _across(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    u = np.cross(axis, [0.0, 0.0, 1.0])
    u /= np.linalg.norm(u)
    return u, np.cross(axis, u)


def _rack(post_radius: float = 0.01, peg_radius: float = PEG_RADIUS) -> np.ndarray:
    """A rack's cloud at 3 mm spacing: a post (2 cm thick) up to 40 cm and a 12 cm peg (of 5 mm
    radius) rising from it at RISE_DEG."""
    z, turn = np.meshgrid(np.arange(0.0, 0.4, 0.003), np.linspace(0, 2 * np.pi, round(2 * np.pi * post_radius / 0.003) + 1)[:-1])
    post = np.stack([post_radius * np.cos(turn), post_radius * np.sin(turn), z], -1).reshape(-1, 3)
    axis = _rise()
    u, v = _across(axis)
    s, turn = np.meshgrid(np.arange(0.0, 0.12, 0.003), np.linspace(0, 2 * np.pi, max(11, round(2 * np.pi * peg_radius / 0.003) + 1))[:-1])
    peg = PEG_ROOT + s[..., None] * axis + peg_radius * (np.cos(turn)[..., None] * u + np.sin(turn)[..., None] * v)
    return np.concatenate([post, peg.reshape(-1, 3)])


def _ring(at: float, offset: np.ndarray, hole: float = 0.011) -> np.ndarray:
    """A handle's cloud: two rings of `hole` radius, 1 cm apart, around the peg `at` metres from
    its root, their centre `offset` off its axis."""
    axis = _rise()
    u, v = _across(axis)
    turn = np.linspace(0, 2 * np.pi, 41)[:-1, None]
    circle = hole * (np.cos(turn) * u + np.sin(turn) * v)
    centre = PEG_ROOT + at * axis + offset
    return np.concatenate([centre + circle + d * axis for d in (-0.005, 0.0, 0.005)])


def test_the_peg_line_is_refitted_past_the_post_at_its_root():
    """Beside the root, the first ball about B holds the post too and tilts the first fit."""
    A = _rack()
    for at in (0.03, 0.06):  # at 3 cm the plain fit of the ball is 4.6 deg off
        point, axis, _ = peg_line(A, _ring(at, np.zeros(3)))
        assert np.degrees(np.arccos(axis @ _rise())) < 2.0, at  # and pointing away from the rack
        v = point - PEG_ROOT
        assert np.linalg.norm(v - (v @ axis) * axis) < 2e-3, "on the axis, not on the surface"


def test_a_peg_as_thick_as_the_papers_on_a_thick_post_is_found_with_its_radius():
    """The paper's pegs are up to 12.5 mm in radius on posts up to 25 mm: the peg's axis and
    radius come from the points, not from rndf's own racks' 4-7 mm."""
    for post_radius, peg_radius in ((0.01, PEG_RADIUS), (0.025, 0.0125), (0.02, 0.009)):
        A = _rack(post_radius, peg_radius)
        found = peg_line(A, _ring(0.08, np.zeros(3), hole=peg_radius + 0.008))
        assert found is not None, (post_radius, peg_radius)
        assert np.degrees(np.arccos(found.axis @ _rise())) < 3.0, (post_radius, peg_radius)
        assert abs(found.radius - peg_radius) < 0.002, (found.radius, peg_radius)
        v = found.point - PEG_ROOT
        assert np.linalg.norm(v - (v @ found.axis) * found.axis) < 2e-3, "on the axis, not on the surface"


def test_no_peg_line_when_B_is_far_from_A():
    assert peg_line(_rack(), _ring(0.06, np.zeros(3)) + [0.0, 0.2, 0.0]) is None


def test_the_threading_shift_centres_an_off_centre_handle_on_the_peg():
    A = _rack()
    u, v = _across(_rise())
    for offset in (0.004 * u - 0.005 * v, 0.006 * v, np.zeros(3)):
        shift, gap = threading_shift(A, _ring(0.06, offset), _rise(), 0.1)
        assert np.linalg.norm(shift + offset) <= 1.5e-3, (offset, shift)
        assert abs(shift @ _rise()) < 1e-12, "only across the peg"
        assert gap > 0.011 - PEG_RADIUS - 1.5e-3


def test_the_threading_shift_stays_within_its_reach():
    A = _rack()
    u, _ = _across(_rise())
    shift, _ = threading_shift(A, _ring(0.06, 0.03 * u), _rise(), 0.1)  # the peg outside the ring
    assert np.all(np.abs(np.stack(_across(_rise())) @ shift) <= THREAD_REACH_M + 1e-3 + 1e-9)


def test_a_hang_is_threaded_and_comes_in_along_its_peg():
    from rndf_harness.demo import place_options

    u, v = _across(_rise())
    offset = 0.005 * u + 0.004 * v
    B = _ring(0.06, offset)
    frame = np.eye(4)
    frame[:3, 3] = PEG_ROOT + 0.06 * _rise()
    place = place_options("mug_on_rack", Solution(Pose(np.eye(4)), 0.0, Pose(frame)), {"A": _rack(), "B": B})[0]
    assert np.degrees(np.arccos(place.approach @ _rise())) < 2.0
    centre = transform_points(place.T_B, B).mean(0) - PEG_ROOT
    assert np.linalg.norm(centre - (centre @ _rise()) * _rise()) <= 1.5e-3, "the handle's centre on the peg's axis"
    np.testing.assert_allclose(place.T_B[:3, :3], np.eye(3))


def test_a_hang_is_threaded_again_with_the_mug_as_seen_in_the_hand(monkeypatch):
    """The mug slid across the peg in the fingers on the carry (the registration does not see a
    shift that small): the place moves the hand back across by what B's points, as seen at the
    pre-place, need to thread the peg."""
    import rndf_harness.demo as demo
    from rndf_protocol.messages import CaptureReply, ExecuteReply, LocateReply, PlanReply, RobotStateReply, Trajectory

    u, v = _across(_rise())
    slid = 0.004 * u - 0.005 * v
    hand = demo._pre_place(np.eye(4), _rise()).matrix  # grasped at B's frame, placed at T_B = I
    seen_cloud = transform_points(hand, _ring(0.06, slid))
    plans = []

    def scripted(session, key, request, reply_type, timeout):
        if key.endswith("robot_state"):
            return RobotStateReply(np.zeros(7), 0.006)  # closed on the rim
        if key.endswith("locate"):
            return LocateReply(Pose(hand), 0.95, 0.001, seen_cloud.astype(np.float32))  # where it should be
        if key.endswith("capture"):
            return CaptureReply([], {})
        if key.endswith("execute"):
            return ExecuteReply(True, "ok", np.zeros(7), tool_pose=plans[-1].waypoints[-1] if plans else Pose.identity())
        plans.append(request)
        return PlanReply(Trajectory(np.ones(1), np.zeros((1, 7)), np.zeros(1)), {})

    monkeypatch.setattr(demo, "call", scripted)
    planned = PlanReply(Trajectory(np.zeros(1), np.zeros((1, 7)), np.zeros(1)), {})
    plan = demo.PickAndPlace(planned, planned, planned, np.eye(4), np.eye(4), _rise())
    ep = demo.Episode("mug_on_rack", 0)
    demo.carry_and_place(ep, None, plan, {"A": _rack(), "B": _ring(0.06, np.zeros(3))}, 1.0, hangs=True)
    insert, release = plans
    np.testing.assert_allclose(insert.waypoints[1].matrix[:3, :3], np.eye(3))
    assert np.linalg.norm(insert.waypoints[1].matrix[:3, 3] + slid) <= 1.5e-3
    assert ep.in_hand["corrected"] and not ep.in_hand["shift_mm"] and ep.in_hand["stops"] == []
    assert release.gripper == [0.08, 0.08], "let go where the way in ended"


def test_b_seen_moved_far_in_the_hand_is_hung_at_another_place_before_the_planned_one(monkeypatch):
    """B is seen 3 cm off in the hand and its place as seen is out of the arm's straight reach:
    the way in goes to the solution's other place (here 5 cm along the rack) as B is seen, not
    to the chosen place as planned, which is 3 cm wrong."""
    import rndf_harness.demo as demo
    from rndf_protocol import NotFound
    from rndf_protocol.messages import CaptureReply, ExecuteReply, LocateReply, PlanReply, RobotStateReply, Trajectory

    hand = demo._pre_place(np.eye(4), _rise()).matrix  # grasped at B's frame, placed at T_B = I
    slid = np.eye(4)
    slid[:3, 3] = [0.0, 0.0, -0.03]
    other = np.eye(4)
    other[:3, 3] = [0.0, 0.05, 0.0]
    B = _ring(0.06, np.zeros(3))
    motion = hand @ slid  # B moved with the hand, then slid 3 cm down in it
    seen_as_is = demo.seen_place(np.eye(4), motion, hand)
    plans = []

    def scripted(session, key, request, reply_type, timeout):
        if key.endswith("robot_state"):
            return RobotStateReply(np.zeros(7), 0.006)
        if key.endswith("locate"):
            return LocateReply(Pose(motion), 0.95, 0.001, transform_points(motion, B).astype(np.float32))
        if key.endswith("capture"):
            return CaptureReply([], {})
        if key.endswith("execute"):
            return ExecuteReply(True, "ok", np.zeros(7), tool_pose=plans[-1].waypoints[-1] if plans else Pose.identity())
        if request.gripper == [0.0, 0.0] and np.linalg.norm(request.waypoints[1].matrix[:3, 3] - seen_as_is[:3, 3]) < 0.01:
            raise NotFound("waypoints[1]: the straight tool line to it leaves the arm's reach or collides")
        plans.append(request)
        return PlanReply(Trajectory(np.ones(1), np.zeros((1, 7)), np.zeros(1)), {})

    monkeypatch.setattr(demo, "call", scripted)
    planned = PlanReply(Trajectory(np.zeros(1), np.zeros((1, 7)), np.zeros(1)), {})
    plan = demo.PickAndPlace(planned, planned, planned, np.eye(4), np.eye(4), _rise(), True, [demo.Place(other, _rise(), True)])
    ep = demo.Episode("mug_on_rack", 0)
    demo.carry_and_place(ep, None, plan, {"A": _rack(), "B": B}, 1.0, hangs=True)
    insert = plans[0]
    np.testing.assert_allclose(insert.waypoints[1].matrix, demo.seen_place(other, motion, hand), atol=1e-12)
    assert ep.in_hand["corrected"] and ep.in_hand["other_place"] and ep.in_hand["shift_mm"] == pytest.approx(30.0, abs=0.5)


def test_a_hang_stopped_by_a_contact_comes_in_again_moved_the_way_it_was_pushed(monkeypatch):
    """The guarded way in stops 4 cm short, pushed across the peg (and back): B backs out and
    comes in again moved HANG_SEARCH_STEP_M across the way it was pushed; stopped again within
    HANG_ARRIVED_M of the place, it is let go there."""
    import rndf_harness.demo as demo
    from rndf_protocol.messages import ExecuteReply, PlanReply, Trajectory

    approach = _rise()
    u, _ = _across(approach)
    place = np.eye(4)
    pushes = iter([(0.04, 5.0 * u + 3.0 * approach), (0.01, 6.0 * approach)])  # (short of the place, force)
    plans, stops = [], []

    def scripted(session, key, request, reply_type, timeout):
        if key.endswith("execute"):
            target = plans[-1].waypoints[-1].matrix
            if request.stop_force_n == 0:
                return ExecuteReply(True, "ok", np.zeros(7), tool_pose=Pose(target))
            short, force = next(pushes)
            reached = target.copy()
            reached[:3, 3] += short * approach
            stops.append(request.stop_force_n)
            return ExecuteReply(True, "stopped", np.zeros(7), True, force, Pose(reached))
        plans.append(request)
        return PlanReply(Trajectory(np.ones(1), np.zeros((1, 7)), np.zeros(1)), {})

    monkeypatch.setattr(demo, "call", scripted)
    ep = demo.Episode("mug_on_rack", 0)
    assert demo.hang(ep, None, np.zeros(7), [(place, _ring(0.06, np.zeros(3)), approach)], _rack(), 1.0) == 0
    first, second, release = plans
    assert stops == [demo.HANG_STOP_FORCE_N] * 2, "both ways in are guarded"
    np.testing.assert_allclose(first.waypoints[1].matrix, place)
    np.testing.assert_allclose(second.waypoints[1].matrix[:3, 3], demo.HANG_SEARCH_STEP_M * u, atol=1e-12)
    np.testing.assert_allclose(second.waypoints[0].matrix[:3, 3], demo.HANG_SEARCH_STEP_M * u + demo.APPROACH_M * approach, atol=1e-12)
    assert [s["short_mm"] for s in ep.in_hand["stops"]] == [40.0, 10.0]
    np.testing.assert_allclose(release.waypoints[0].matrix[:3, 3], demo.HANG_SEARCH_STEP_M * u + 0.01 * approach, atol=1e-12)
    assert release.gripper == [0.08, 0.08] and release.linear == [True, True]


def test_a_hang_stopped_short_is_looked_at_again_and_comes_in_where_b_is_seen(monkeypatch):
    """The first guarded way in stops 6 cm short: B is looked at again with the hand where it
    stopped, and the next way in goes to the place as seen then (not 3 mm across the old one),
    with B's points as seen; a second stop is a blind step across, as before."""
    import rndf_harness.demo as demo
    from rndf_protocol.messages import ExecuteReply, PlanReply, Trajectory

    approach = _rise()
    u, _ = _across(approach)
    place, seen_place = np.eye(4), np.eye(4)
    seen_place[:3, 3] = [0.004, -0.003, 0.0]
    seen_B = _ring(0.06, np.array([0.0, 0.002, 0.0]))
    pushes = iter([(0.06, 6.0 * approach), (0.03, 5.0 * u + 3.0 * approach), (0.005, 6.0 * approach)])
    plans, looked = [], []

    def scripted(session, key, request, reply_type, timeout):
        if key.endswith("execute"):
            target = plans[-1].waypoints[-1].matrix
            if request.stop_force_n == 0:
                return ExecuteReply(True, "ok", np.zeros(7), tool_pose=Pose(target))
            short, force = next(pushes)
            reached = target.copy()
            reached[:3, 3] += short * approach
            return ExecuteReply(True, "stopped", np.zeros(7), True, force, Pose(reached))
        plans.append(request)
        return PlanReply(Trajectory(np.ones(1), np.zeros((1, 7)), np.zeros(1)), {})

    def look_again(hand, used):
        looked.append(hand)
        assert used == 0
        return seen_place, seen_B, approach

    monkeypatch.setattr(demo, "call", scripted)
    ep = demo.Episode("mug_on_rack", 0)
    demo.hang(ep, None, np.zeros(7), [(place, _ring(0.06, np.zeros(3)), approach)], _rack(), 1.0, look_again)
    first, second, third, _release = plans
    np.testing.assert_allclose(first.waypoints[1].matrix, place)
    assert len(looked) == 1, "looked at again only where the way in first stopped"
    np.testing.assert_allclose(looked[0][:3, 3], 0.06 * approach, atol=1e-12)
    np.testing.assert_allclose(second.waypoints[1].matrix, seen_place)
    np.testing.assert_allclose(second.carried, seen_B)
    np.testing.assert_allclose(third.waypoints[1].matrix[:3, 3], seen_place[:3, 3] + demo.HANG_SEARCH_STEP_M * u, atol=1e-12)
    assert [s["short_mm"] for s in ep.in_hand["stops"]] == [60.0, 30.0, 5.0]


def test_a_hang_looked_at_again_out_of_reach_steps_across_instead(monkeypatch):
    """Looked at again where the way in stopped, B's place as seen then is out of the arm's
    straight reach: the next way in is the blind step across the way it was pushed."""
    import rndf_harness.demo as demo
    from rndf_protocol import NotFound
    from rndf_protocol.messages import ExecuteReply, PlanReply, Trajectory

    approach = _rise()
    u, _ = _across(approach)
    seen_place = np.eye(4)
    seen_place[:3, 3] = [0.02, 0.0, 0.0]
    pushes = iter([(0.06, 5.0 * u + 3.0 * approach), (0.005, 6.0 * approach)])
    plans = []

    def scripted(session, key, request, reply_type, timeout):
        if key.endswith("execute"):
            target = plans[-1].waypoints[-1].matrix
            if request.stop_force_n == 0:
                return ExecuteReply(True, "ok", np.zeros(7), tool_pose=Pose(target))
            short, force = next(pushes)
            reached = target.copy()
            reached[:3, 3] += short * approach
            return ExecuteReply(True, "stopped", np.zeros(7), True, force, Pose(reached))
        if len(request.waypoints) == 2 and np.allclose(request.waypoints[1].matrix, seen_place):
            raise NotFound("waypoints[1]: the straight tool line to it leaves the arm's reach or collides")
        plans.append(request)
        return PlanReply(Trajectory(np.ones(1), np.zeros((1, 7)), np.zeros(1)), {})

    monkeypatch.setattr(demo, "call", scripted)
    ep = demo.Episode("mug_on_rack", 0)
    B = _ring(0.06, np.zeros(3))
    demo.hang(ep, None, np.zeros(7), [(np.eye(4), B, approach)], _rack(), 1.0, lambda hand, used: (seen_place, B, approach))
    _first, second, _release = plans
    np.testing.assert_allclose(second.waypoints[1].matrix[:3, 3], demo.HANG_SEARCH_STEP_M * u, atol=1e-12)
    assert [s["short_mm"] for s in ep.in_hand["stops"]] == [60.0, 5.0]


def test_a_hang_let_go_where_the_hand_cannot_back_out_only_opens(monkeypatch):
    """The way in ends where backing out along the hand's axis is out of reach: the hand opens
    where it is rather than the episode failing with B still held."""
    import rndf_harness.demo as demo
    from rndf_protocol import NotFound
    from rndf_protocol.messages import ExecuteReply, PlanReply, Trajectory

    executed, plans = [], []

    def scripted(session, key, request, reply_type, timeout):
        if key.endswith("execute"):
            executed.append(request)
            return ExecuteReply(True, "ok", np.zeros(7), tool_pose=plans[-1].waypoints[-1])
        if len(request.waypoints) == 2 and request.gripper == [0.08, 0.08]:
            raise NotFound("waypoints[1]: the straight tool line to it leaves the arm's reach or collides")
        plans.append(request)
        return PlanReply(Trajectory(np.ones(1), np.zeros((1, 7)), np.zeros(1)), {})

    monkeypatch.setattr(demo, "call", scripted)
    demo.hang(demo.Episode("mug_on_rack", 0), None, np.zeros(7), [(np.eye(4), _ring(0.06, np.zeros(3)), _rise())], _rack(), 1.0)
    insert, opening = plans
    assert insert.gripper == [0.0, 0.0] and opening.gripper == [0.08] and len(executed) == 2
    np.testing.assert_allclose(opening.waypoints[0].matrix, np.eye(4))


def test_a_hang_out_of_reach_as_seen_is_put_on_as_planned(monkeypatch):
    """The way in to the place as seen is out of the arm's straight reach: before anything
    moves, the way in to the place as planned is used instead; with neither reachable, the
    planner's NotFound, and nothing was executed."""
    import pytest

    import rndf_harness.demo as demo
    from rndf_protocol import NotFound
    from rndf_protocol.messages import ExecuteReply, PlanReply, Trajectory

    seen, planned = np.eye(4), np.eye(4)
    seen[:3, 3] = [0.0, 0.01, 0.0]
    reachable = [planned]
    executed, plans = [], []

    def scripted(session, key, request, reply_type, timeout):
        if key.endswith("execute"):
            executed.append(request)
            return ExecuteReply(True, "ok", np.zeros(7), tool_pose=plans[-1].waypoints[-1])
        if request.gripper == [0.0, 0.0] and not any(np.allclose(request.waypoints[1].matrix, T) for T in reachable):
            raise NotFound("waypoints[1]: the straight tool line to it leaves the arm's reach or collides")
        plans.append(request)
        return PlanReply(Trajectory(np.ones(1), np.zeros((1, 7)), np.zeros(1)), {})

    monkeypatch.setattr(demo, "call", scripted)
    B = _ring(0.06, np.zeros(3))
    options = [(seen, B, _rise()), (planned, B, _rise())]
    assert demo.hang(demo.Episode("mug_on_rack", 0), None, np.zeros(7), options, _rack(), 1.0) == 1
    np.testing.assert_allclose(plans[0].waypoints[1].matrix, planned)
    reachable.clear()
    executed.clear()
    with pytest.raises(NotFound, match="straight tool line"):
        demo.hang(demo.Episode("mug_on_rack", 0), None, np.zeros(7), options, _rack(), 1.0)
    assert executed == []


def _mug_cloud(instance: int, yaw_deg: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A procedural mug's surface points at 3 mm spacing, standing upright turned by yaw_deg and
    moved on the table; with its hole's centre and axis as the generator made them."""
    import trimesh
    from scipy.spatial.transform import Rotation

    from rndf_sim.objects import make_object

    mug = make_object("mug", instance)
    points, _ = trimesh.sample.sample_surface_even(mug.mesh, 6000, radius=0.003, seed=instance)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", yaw_deg, degrees=True).as_matrix()
    T[:3, 3] = [0.5, -0.2, 0.625]
    centre = transform_points(T, mug.keypoints["handle_centre"][None])[0]
    axis = T[:3, :3] @ np.cross(mug.axes["up"], mug.axes["handle"])
    return transform_points(T, np.asarray(points)), centre, axis / np.linalg.norm(axis), T


def test_a_mugs_handle_hole_is_found_from_its_cloud():
    from rndf_solver.pegs import handle_hole

    for instance, yaw in ((1000, 0.0), (1041, 130.0), (1107, -75.0)):
        cloud, centre, axis, _ = _mug_cloud(instance, yaw)
        found_centre, found_axis, *_ = handle_hole(cloud)
        assert np.degrees(np.arccos(abs(found_axis @ axis))) < 6.0
        error = found_centre - centre
        out = np.cross(axis, [0.0, 0.0, 1.0])  # the handle's direction, horizontal
        assert abs(error @ out) < 2e-3 and abs(error @ axis) < 3e-3, "in reach and across, as the generator put it"
        assert abs(error[2]) < 8e-3, "in height: the hole is 2.4 cm tall or more"


def test_a_mugs_handle_hole_span_is_what_a_peg_must_pass():
    """The hole's span as the cloud shows it: the generator keeps every hole's clear span above
    about 18 mm, and no mug's handle reaches 5 cm."""
    from rndf_solver.pegs import handle_hole

    for instance, yaw in ((1000, 0.0), (1041, 130.0), (1107, -75.0)):
        span = handle_hole(_mug_cloud(instance, yaw)[0]).span
        assert 0.015 < span < 0.05, (instance, span)


def test_a_hang_whose_hole_is_narrower_than_every_peg_is_infeasible_with_the_reason():
    """A small mug (a 60 % copy: its hole about 14 mm across) on a peg as thick as the paper's
    thickest (25 mm): no hang can work, and the solve says so with both sizes instead of
    returning a pose that fails in physics; on a 10 mm peg the same mug seats."""
    from rndf_protocol import Infeasible
    from rndf_solver.pegs import handle_hole
    from rndf_solver.relational import SolveConfig

    T_B, upright, centre_up, _ = _tilted_hang()
    small = centre_up + 0.6 * (upright - centre_up)  # scaled about the hole's centre: T_B still hangs it there
    assert handle_hole(small).span < 0.016
    with pytest.raises(Infeasible, match=r"no feasible placement: B's handle hole is at most \d+ mm across.* \d+ mm thick"):
        _solve_scripted_hang([T_B], small, SolveConfig(solutions=1), rack=_rack(post_radius=0.025, peg_radius=0.0125))
    assert _solve_scripted_hang([T_B], small, SolveConfig(solutions=1)).scores["squared_on_peg"] == 1.0


def _cup() -> np.ndarray:
    """A cup's wall with no handle: (N, 3) points."""
    turn, z = np.meshgrid(np.linspace(0, 2 * np.pi, 60), np.arange(0.0, 0.1, 0.003))
    return np.stack([0.04 * np.cos(turn), 0.04 * np.sin(turn), z], -1).reshape(-1, 3)


def test_no_handle_hole_in_a_cloud_without_a_handle():
    from rndf_solver.pegs import handle_hole

    cup = _cup()
    assert handle_hole(cup) is None
    flat = np.c_[np.random.default_rng(0).uniform(0, 0.1, (500, 2)), np.zeros(500)]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a degenerate cloud is answered, not warned about
        for cloud in (flat, np.ones((500, 3)), cup[:50]):
            assert handle_hole(cloud) is None


def _tilted_hang(at: float = 0.09) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A mug hung `at` metres along the peg (at 9 cm its body is clear of the post) with its
    hole tilted 30 deg to the peg and its centre 4 mm off the peg's axis: (T_B, B's upright
    cloud that T_B moves, the hole's centre and axis in that cloud)."""
    from scipy.spatial.transform import Rotation

    cloud, centre, axis, T = _mug_cloud(1041, 40.0)
    upright = transform_points(np.linalg.inv(T), cloud)  # B's cloud where T_B takes it from
    centre_up, axis_up = transform_points(np.linalg.inv(T), centre[None])[0], T[:3, :3].T @ axis
    u, v = _across(_rise())
    onto_peg, _ = Rotation.align_vectors([_rise()], [axis_up])
    T_B = np.eye(4)
    T_B[:3, :3] = (Rotation.from_rotvec(np.radians(30.0) * v) * onto_peg).as_matrix()
    T_B[:3, 3] = PEG_ROOT + at * _rise() + 0.004 * u - T_B[:3, :3] @ centre_up
    return T_B, upright, centre_up, axis_up


def _assert_squared(squared: np.ndarray, centre_up: np.ndarray, axis_up: np.ndarray, depth: float = 0.09) -> None:
    hole_axis = squared[:3, :3] @ axis_up
    assert np.degrees(np.arccos(abs(hole_axis @ _rise()))) < 7.0, "the hole faces along the peg"
    hole_centre = squared[:3, :3] @ centre_up + squared[:3, 3] - PEG_ROOT
    along = hole_centre @ _rise()
    assert np.linalg.norm(hole_centre - along * _rise()) < 3e-3, "the hole's centre on the peg's axis"
    assert abs(along - depth) < 6e-3, "as deep along the peg as the solution hung it"


def test_a_hang_is_squared_onto_its_peg_through_the_handles_hole():
    from rndf_solver.pegs import handle_hole, squared_on_peg

    T_B, upright, centre_up, axis_up = _tilted_hang()
    seat = squared_on_peg(T_B, _rack(), upright, handle_hole(upright))
    assert np.degrees(np.arccos(seat.axis @ _rise())) < 2.0
    _assert_squared(seat.T_B, centre_up, axis_up)
    assert seat.clear, "9 cm out along the peg the body is clear of the post"


def test_a_hang_squared_against_the_post_is_slid_out_along_its_peg_until_clear():
    """Squared at 5 cm, the mug's body would meet the post: it is slid out along the peg until
    its points are 4 mm from the post's, its hole still on the peg."""
    from scipy.spatial import cKDTree

    from rndf_solver.pegs import SEAT_CLEAR_M, SEAT_TIP_MARGIN_M, handle_hole, squared_on_peg

    T_B, upright, centre_up, _ = _tilted_hang(at=0.05)
    A = _rack()
    seat = squared_on_peg(T_B, A, upright, handle_hole(upright))
    post = A[np.linalg.norm(A[:, :2], axis=1) < 0.011]
    assert seat.clear and cKDTree(post).query(transform_points(seat.T_B, upright))[0].min() >= SEAT_CLEAR_M
    along = (seat.T_B[:3, :3] @ centre_up + seat.T_B[:3, 3] - PEG_ROOT) @ _rise()
    assert 0.05 < along <= 0.12 - SEAT_TIP_MARGIN_M + 1e-6, "slid out, not off the peg"
    at_root = squared_on_peg(_tilted_hang(at=0.03)[0], A, upright, handle_hole(upright))
    assert not at_root.clear, "a hang 3 cm from the root does not slide clear of the post in 4 cm"


def test_a_handle_hole_is_found_in_a_mug_in_any_pose():
    """The arbitrary setting: B's cloud tumbled, its body's axis found first."""
    from scipy.spatial.transform import Rotation

    from rndf_solver.pegs import handle_hole

    cloud, centre, axis, _ = _mug_cloud(1107, 0.0)
    for seed in range(3):
        turn = np.eye(4)
        turn[:3, :3] = Rotation.random(random_state=seed).as_matrix()
        found_centre, found_axis, *_ = handle_hole(transform_points(turn, cloud))
        assert np.linalg.norm(found_centre - transform_points(turn, centre[None])[0]) < 6e-3
        assert np.degrees(np.arccos(abs(found_axis @ (turn[:3, :3] @ axis)))) < 15.0


def _solve_scripted_hang(stage_B: list[np.ndarray], upright: np.ndarray, cfg, hangs: bool = True, rack: np.ndarray | None = None):
    """The solver on a hang task (rack A, mug B) whose stage A puts the task frame at the origin
    and whose stage B returns the poses Q = T_B^-1 for `stage_B`'s T_Bs, best first; B's cloud
    `upright`, A the test rack (or `rack`)."""
    from rndf_protocol.messages import LocalizeReply
    from rndf_solver.relational import solve
    from rndf_solver.taskfile import CompiledTask

    class Scripted:
        def localize(self, req):
            if req.category == "rack":
                return LocalizeReply(np.eye(4)[None], np.array([1.0]), "v")
            return LocalizeReply(np.linalg.inv(np.stack(stage_B)), 1.0 + 0.1 * np.arange(len(stage_B)), "v")

    X = np.zeros((8, 3))
    task = CompiledTask("hang", {"A": "rack", "B": "mug"}, X, X, np.zeros((8, 4)), np.zeros((8, 4)), "v", hangs=hangs)
    return solve(task, {"A": _rack() if rack is None else rack, "B": upright}, Scripted(), cfg)


def test_the_solver_squares_a_hang_it_solved_beside_a_peg():
    """The solver's last step: its localised hang, tilted and off the peg's axis, comes back
    squared onto the peg; with `seat_hangs` off, as localised; for a task that does not hang, as
    localised."""
    from rndf_solver.relational import SolveConfig

    T_B, upright, centre_up, axis_up = _tilted_hang()
    reply = _solve_scripted_hang([T_B], upright, SolveConfig(solutions=1))
    assert reply.scores["squared_on_peg"] == 1.0
    _assert_squared(reply.T_B.matrix, centre_up, axis_up)
    raw = _solve_scripted_hang([T_B], upright, SolveConfig(solutions=1, seat_hangs=False))
    np.testing.assert_allclose(raw.T_B.matrix, T_B, atol=1e-9)
    resting = _solve_scripted_hang([T_B], upright, SolveConfig(solutions=1), hangs=False)
    assert "squared_on_peg" not in resting.scores, "a task whose demos do not hang B is not seated"
    np.testing.assert_allclose(resting.T_B.matrix, T_B, atol=1e-9)


def test_a_task_hangs_when_most_of_its_demos_hang_B_by_its_handle_on_a_peg():
    from rndf_protocol.messages import Demo
    from rndf_solver.relational import hangs_in_demos

    T_B, upright, _, _ = _tilted_hang()
    hung = Demo(_rack(), upright, Pose(T_B))
    cup = _cup()
    on_post = np.eye(4)
    on_post[:3, 3] = [0.0, 0.0, 0.3]
    assert hangs_in_demos([hung, hung, Demo(_rack(), cup, Pose(on_post))])
    assert not hangs_in_demos([hung, Demo(_rack(), cup, Pose(on_post))])
    far = T_B.copy()
    far[2, 3] += 0.3  # the mug in the air, by no peg
    assert not hangs_in_demos([Demo(_rack(), upright, Pose(far))])


def test_the_solver_prefers_a_candidate_that_seats_clear_over_a_better_scored_one_that_does_not():
    """Stage B's best hangs the mug in the air, its next 3 cm from the peg's root (squared, but
    against the post), its third on the peg clear of the post: the third comes first, then the
    second, then the first."""
    from rndf_solver.relational import SolveConfig

    T_B, upright, centre_up, axis_up = _tilted_hang()
    in_air = T_B.copy()
    in_air[2, 3] += 0.3
    ranked = [in_air, _tilted_hang(at=0.03)[0], T_B]
    reply = _solve_scripted_hang(ranked, upright, SolveConfig(solutions=3))
    assert reply.scores["seat_clear"] == 1.0 and reply.scores["hung_anew"] == 0.0
    _assert_squared(reply.T_B.matrix, centre_up, axis_up)
    assert [s.score for s in reply.solutions] == [1.2, 1.0, 1.1], "the one in the air is hung anew, clear: before the one at the root"
    _assert_squared(reply.solutions[1].T_B.matrix, centre_up, axis_up, depth=_peg_middle())
    raw = _solve_scripted_hang(ranked, upright, SolveConfig(solutions=3, seat_hangs=False))
    np.testing.assert_allclose(raw.T_B.matrix, in_air, atol=1e-9)


def _peg_middle() -> float:
    """How far along the test rack's peg (from its root on the post's axis) `pegs_of` puts its
    middle: halfway along the part seen off the post (from 1 cm + 8 mm out to the tip)."""
    return 0.5 * ((0.01 + 0.008) / np.cos(np.radians(RISE_DEG)) + 0.12)


def _paper_rack_cloud(instance: int, turn: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A rack of the paper's medium range (two pegs, 11-25 mm thick) as surface points at 3 mm
    spacing, moved by `turn`: (cloud, its up, its pegs' tips (P, 3) and axes (P, 3))."""
    import trimesh

    from rndf_sim.objects import make_object

    rack = make_object("rack", instance, "paper:medium")
    points, _ = trimesh.sample.sample_surface_even(rack.mesh, 12000, radius=0.003, seed=instance)
    pegs = [k for k in range(4) if f"peg{k}" in rack.axes]
    tips = transform_points(turn, np.stack([rack.keypoints[f"peg{k}_tip"] for k in pegs]))
    axes = np.stack([turn[:3, :3] @ np.asarray(rack.axes[f"peg{k}"]) for k in pegs])
    return transform_points(turn, np.asarray(points)), turn[:3, 2], tips, axes / np.linalg.norm(axes, axis=1, keepdims=True)


def test_every_peg_of_a_rack_is_found_on_its_whole_cloud_in_any_pose():
    """Racks of the paper's medium range (posts 12.5-25 mm in radius, pegs as thick) standing and
    tumbled: each peg is found once, its line through the peg's tip and along it, pointing out,
    and the rack's up is the way its pegs rise. (Two pegs rooted side by side, as on instance
    1001, make one part too wide for a peg: neither is found, and the solve keeps its hangs as
    solved.)"""
    from scipy.spatial.transform import Rotation

    from rndf_solver.pegs import pegs_of

    for instance in (1000, 1002, 1003):
        for seed in (None, instance):
            turn = np.eye(4)
            if seed is not None:
                turn[:3, :3] = Rotation.random(random_state=seed).as_matrix()
            cloud, up, tips, axes = _paper_rack_cloud(instance, turn)
            found_up, pegs = pegs_of(cloud)
            assert found_up @ up > 0.99, (instance, seed)
            assert len(pegs) == len(tips), (instance, seed, len(pegs))
            for tip, axis in zip(tips, axes, strict=True):
                off = [np.linalg.norm((tip - p.middle) - ((tip - p.middle) @ p.axis) * p.axis) for p in pegs]
                peg = pegs[int(np.argmin(off))]
                assert min(off) < 6e-3 and peg.axis @ axis > np.cos(np.radians(8.0)), (instance, seed)


def test_no_peg_is_found_on_a_post_alone():
    from rndf_solver.pegs import pegs_of

    rack = _rack()
    post = rack[np.linalg.norm(rack[:, :2], axis=1) < 0.011]
    up, pegs = pegs_of(post)
    assert pegs == [] and up[2] > 0.99


def test_a_mug_hung_anew_hangs_by_its_hole_on_the_pegs_middle_with_its_handle_above_the_body():
    """`hung_on` from the mug's cloud and its hole alone: the hole's axis along the peg (either
    way, as asked), its centre on the peg's middle, the handle straight above the body."""
    from rndf_solver.pegs import RackPeg, handle_hole, hung_on

    cloud, *_ = _mug_cloud(1041, 40.0)
    hole = handle_hole(cloud)
    peg = RackPeg(np.array([0.1, 0.0, 0.3]), _rise())
    for way in (1.0, -1.0):
        T = hung_on(peg, np.array([0.0, 0.0, 1.0]), hole, way)
        np.testing.assert_allclose(transform_points(T, hole.centre[None])[0], peg.middle, atol=1e-9)
        np.testing.assert_allclose(T[:3, :3] @ hole.axis, way * _rise(), atol=1e-9)
        out = T[:3, :3] @ hole.out
        assert abs(out @ _rise()) < 1e-9 and out[2] > 0.85, "the handle above the body, square to the peg"
        body = transform_points(T, cloud).mean(0)
        assert body[2] < peg.middle[2] - 0.02, "the body hangs below the peg"


def test_a_hang_solved_far_from_every_peg_is_hung_anew_on_the_rack_s_peg():
    """Stage A on a rack unlike its training racks puts the task frame 7-20 cm off its pegs: the
    one solution, 30 cm above the peg, comes back hung on the peg found on A's whole cloud,
    squared through its hole; with `seat_hangs` off, as solved."""
    from rndf_solver.relational import SolveConfig

    T_B, upright, centre_up, axis_up = _tilted_hang()
    in_air = T_B.copy()
    in_air[2, 3] += 0.3
    reply = _solve_scripted_hang([in_air], upright, SolveConfig(solutions=1))
    assert reply.scores["squared_on_peg"] == 1.0 and reply.scores["hung_anew"] == 1.0 and reply.scores["seat_clear"] == 1.0
    _assert_squared(reply.T_B.matrix, centre_up, axis_up, depth=_peg_middle())
    raw = _solve_scripted_hang([in_air], upright, SolveConfig(solutions=1, seat_hangs=False))
    np.testing.assert_allclose(raw.T_B.matrix, in_air, atol=1e-9)

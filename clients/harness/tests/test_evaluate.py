"""The paper's success check and the evaluation loop: a relation built from the objects'
metadata passes, a B left where it started fails, and `rndf eval --json` output is JSON."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rndf_harness.demos import A_XY, B_XY
from rndf_harness.evaluate import run_trials, with_keypoint_noise
from rndf_protocol import InvalidArgument
from rndf_protocol.messages import Demo, Pose, SolveReply, SolveRequest, transform_points
from rndf_sim.objects import SPLITS, load_mesh_directory, make_object
from rndf_sim.relations import RELATIONS, final_pose_B, judge, relation
from rndf_sim.world import World

REAL_MESHES = Path(__file__).resolve().parents[3] / "assets" / "real-meshes"


@pytest.fixture(scope="module")
def world():
    w = World()
    yield w
    w.close()


def _fixed_A(world: World, A, rng: np.random.Generator) -> np.ndarray:
    """An empty world but for A, upright at A_XY and held fixed (as the eval holds it)."""
    world.clear()
    return world.place_upright("A", A, rng, xy=A_XY, fixed=True)


@pytest.mark.parametrize("task", sorted(RELATIONS))
def test_judge_accepts_the_relation_and_rejects_a_miss(world, task):
    rel = relation(task)
    rng = np.random.default_rng(0)
    A = make_object(rel.category_A, SPLITS["test"][0])
    B = make_object(rel.category_B, SPLITS["test"][1])
    T_A = _fixed_A(world, A, rng)
    world.add_object("B", B, final_pose_B(task, A, T_A, B, rng))
    ok, reason, checks = judge(world, task)
    assert ok, (reason, checks)
    assert all(type(v) is bool for v in checks.values())
    world.remove("B")
    world.place_upright("B", B, rng, xy=B_XY)
    ok, reason, checks = judge(world, task)
    assert not ok and not checks["contact"], reason


@pytest.mark.parametrize(("rack", "mug"), [(1136, 1026), (1139, 1076)])
def test_a_mug_hung_exactly_on_its_peg_is_not_taken_for_interpenetration(world, rack, mug):
    """Pairs whose exact hang the coarser collision hulls rejected (the handle's hole filled)."""
    rng = np.random.default_rng(0)
    A, B = make_object("rack", rack), make_object("mug", mug)
    T_A = _fixed_A(world, A, rng)
    world.add_object("B", B, final_pose_B("mug_on_rack", A, T_A, B, rng))
    ok, reason, checks = judge(world, "mug_on_rack")
    assert ok, (reason, checks)


def test_a_mug_fallen_onto_the_rack_base_is_not_hanging(world):
    """It touches A, which the contact check alone took for success."""
    rng = np.random.default_rng(0)
    A = make_object("rack", SPLITS["test"][0])
    B = make_object("mug", SPLITS["test"][1])
    _fixed_A(world, A, rng)
    T_B = world.place_upright("B", B, rng, xy=A_XY + np.array([0.06, 0.0]))
    T_B[2, 3] += 0.03  # dropped from above the base's rim, it lands half on the base
    world.set_pose("B", T_B)
    ok, reason, checks = judge(world, "mug_on_rack")
    assert checks["contact"] and not checks["hanging"] and not ok, reason


def _identity(req: SolveRequest) -> SolveReply:
    assert set(req.clouds) == {"A", "B"} and all(len(c) > 100 for c in req.clouds.values())
    return SolveReply(Pose.identity(), [], {}, {}, "t@0", "m@0")


def _refuse(req: SolveRequest) -> SolveReply:
    raise InvalidArgument("clouds: degenerate")


def test_trials_report_every_outcome_with_its_reason(tmp_path):
    result = run_trials("bowl_on_mug", "upright", 2, 0, _identity, record_dir=tmp_path, record_each=1)
    recordings = sorted(p.name for p in tmp_path.glob("*.rrd"))
    assert recordings == ["bowl_on_mug_upright_trial0_failed.rrd"], "the first failure recorded, no more than record_each"
    assert 1000 < (tmp_path / recordings[0]).stat().st_size < 500_000
    assert result["success_rate"] == 0.0 and len(result["outcomes"]) == 2
    assert all(o["reason"].startswith("failed:") and "contact" in o["reason"] for o in result["outcomes"])
    json.dumps(result)  # what `rndf eval --json` prints
    # identity leaves B on its side of the table, about 36 cm from A
    assert all(200 < o["placement_error_mm"] < 600 and o["tilt_deg"] < 5 for o in result["outcomes"])
    refused = run_trials("bowl_on_mug", "upright", 1, 0, _refuse)
    assert refused["outcomes"][0]["reason"].startswith("solve failed") and "degenerate" in refused["outcomes"][0]["reason"]
    assert run_trials("bowl_on_mug", "upright", 1, 0, _identity)["outcomes"][0]["B"] == result["outcomes"][0]["B"], "deterministic per seed"
    arbitrary = run_trials("bowl_on_mug", "arbitrary", 1, 0, _identity)["outcomes"][0]
    assert not arbitrary["success"] and arbitrary["placement_error_mm"] > 100, "judged with A set upright, B carried along"
    real = load_mesh_directory(REAL_MESHES / "bowl", "bowl")
    on_real = run_trials("bowl_on_mug", "upright", 2, 0, _identity, objects={"bowl": real})
    assert [o["B"] for o in on_real["outcomes"]] == [real[0].name, real[1 % len(real)].name]
    assert all(o["placement_error_mm"] is not None for o in on_real["outcomes"])
    with pytest.raises(ValueError, match="setting"):
        run_trials("bowl_on_mug", "sideways", 1, 0, _identity)


def _post_and_peg(rise_deg: float, root_z: float) -> tuple[np.ndarray, np.ndarray]:
    """A rack's cloud: a 30 cm post at the origin and a 12 cm peg from it along +x, rising by
    `rise_deg`, its root at `root_z`; and the peg's unit direction."""
    t = np.linspace(0, 1, 80)[:, None]
    rise = np.array([np.cos(np.deg2rad(rise_deg)), 0.0, np.sin(np.deg2rad(rise_deg))])
    return np.concatenate([t * [0.0, 0.0, 0.3], [0.0, 0.0, root_z] + 0.12 * t * rise]), rise


def test_place_approach_backs_off_along_the_peg_for_a_hung_ring():
    from rndf_harness.demo import clear_approach

    A, _ = _post_and_peg(0.0, 0.2)  # a level peg along +x from the post
    angle = np.linspace(0, 2 * np.pi, 40)
    ring = np.stack([np.full_like(angle, 0.08), 0.02 * np.cos(angle), 0.2 + 0.02 * np.sin(angle)], 1)  # around the peg
    direction = clear_approach(A, ring)
    assert direction[0] > 0.9, direction
    resting = ring + [0.0, 0.0, 0.2]  # well above everything: lifting is clear
    np.testing.assert_allclose(clear_approach(A, resting), [0, 0, 1])


def test_place_approach_follows_a_rising_peg():
    """A peg rising at 35 deg: backing off horizontally would catch the handle on it."""
    from rndf_harness.demo import clear_approach

    A, rise = _post_and_peg(35.0, 0.15)
    angle = np.linspace(0, 2 * np.pi, 40)[:, None]
    across = np.cross(rise, [0.0, 1.0, 0.0])
    ring = [0.0, 0.0, 0.15] + 0.08 * rise + 0.02 * (np.cos(angle) * [0.0, 1.0, 0.0] + np.sin(angle) * across)
    direction = clear_approach(A, ring)
    assert direction @ rise > 0.95, direction


def test_a_ring_resting_on_its_peg_backs_off_along_it_though_its_inside_is_unseen():
    """A handle hangs in contact with its peg, and the part of it that would catch the peg when
    lifted faces the peg, unseen: lifting looks clear in the clouds, so a hang backs off along
    the peg first, sliding along it in contact."""
    from rndf_harness.demo import clear_approach

    A, _ = _post_and_peg(0.0, 0.2)
    angle = np.linspace(0.1, np.pi - 0.1, 20)  # the upper half, its top on the peg
    seen = np.stack([np.full_like(angle, 0.08), 0.02 * np.cos(angle), 0.182 + 0.02 * np.sin(angle)], 1)
    np.testing.assert_allclose(clear_approach(A, seen), [0, 0, 1])
    assert clear_approach(A, seen, hangs=True)[0] > 0.9


def test_keypoint_noise_moves_only_the_labelled_point_by_its_fraction_of_A():
    rng = np.random.default_rng(0)
    cloud_A = rng.uniform(0, [0.1, 0.2, 0.3], (400, 3))  # largest extent ~0.3 m
    demos = [Demo(cloud_A, cloud_A, Pose.identity(), np.array([0.05, 0.1, 0.2])), Demo(cloud_A, cloud_A, Pose.identity())]
    noisy = with_keypoint_noise(demos, 0.1, seed=3)
    shift = np.linalg.norm(noisy[0].keypoint - demos[0].keypoint)
    assert shift == pytest.approx(0.1 * np.ptp(cloud_A, axis=0).max())
    assert noisy[1].keypoint is None and noisy[0].cloud_A is cloud_A
    again = with_keypoint_noise(demos, 0.1, seed=3)
    np.testing.assert_array_equal(again[0].keypoint, noisy[0].keypoint)


def test_place_options_turn_the_relation_about_the_vertical_through_its_frame():
    from rndf_harness.demo import place_options
    from rndf_protocol.messages import Solution

    T_B, frame = np.eye(4), np.eye(4)
    T_B[:3, 3] = [0.1, 0.0, 0.0]
    frame[:3, 3] = [0.5, 0.2, 0.8]
    clouds = {"A": np.full((20, 3), 5.0), "B": np.random.default_rng(0).normal(size=(50, 3))}  # A far from B: no peg
    placed = [p.T_B for p in place_options("bowl_on_mug", Solution(Pose(T_B), 0.0, Pose(frame)), clouds)]
    assert len(placed) == 4 and np.allclose(placed[0], T_B)
    turn = placed[2] @ np.linalg.inv(T_B)  # the half turn, applied after the solution, in the world
    point = np.array([0.5, 0.2, 0.9])  # on the vertical through the frame: stays put under the turn
    np.testing.assert_allclose(turn[:3, :3] @ point + turn[:3, 3], point)
    np.testing.assert_allclose(placed[2][:3, :3], np.diag([-1.0, -1.0, 1.0]), atol=1e-12)
    assert len(place_options("bowl_on_mug", Solution(Pose(T_B), 0.0), clouds)) == 1, "no frame, no turn"
    # a mug on a rising peg turned about the vertical meets the peg crosswise: no turn for
    # hanging, and no mirror on a peg where B is on none
    assert len(place_options("mug_on_rack", Solution(Pose(T_B), 0.0, Pose(frame)), clouds)) == 1


def test_a_hung_mug_is_also_offered_mirrored_on_its_peg():
    """The handle stays around the rising peg, the body below it, the opening to the other side."""
    from rndf_harness.demo import place_options
    from rndf_protocol.messages import Solution

    A, rise = _post_and_peg(30.0, 0.15)
    across = np.cross(rise, [0.0, 1.0, 0.0])  # perpendicular to the peg, in the vertical plane
    angle = np.linspace(0, 2 * np.pi, 40)[:, None]
    on_peg = np.array([0.0, 0.0, 0.15]) + 0.08 * rise
    handle = on_peg + 0.02 * (np.cos(angle) * [0.0, 1.0, 0.0] + np.sin(angle) * across)
    opening = on_peg - 0.06 * across + [0.0, 0.05, 0.0]  # below the peg, to its +y side
    cloud_B = np.concatenate([handle, opening + np.random.default_rng(0).normal(0, 0.01, (60, 3))])
    frame = np.eye(4)
    frame[:3, 3] = on_peg
    places = [p.T_B for p in place_options("mug_on_rack", Solution(Pose(np.eye(4)), 0.0, Pose(frame)), {"A": A, "B": cloud_B})]
    assert len(places) == 2
    np.testing.assert_allclose(places[0], np.eye(4), atol=1.5e-3)  # centred on the peg already: threading moves it by at most a step
    mirrored = transform_points(places[1], cloud_B)

    def from_peg_axis(points):
        v = points - [0.0, 0.0, 0.15]
        return np.linalg.norm(v - (v @ rise)[:, None] * rise, axis=1)

    np.testing.assert_allclose(from_peg_axis(mirrored[:40]), 0.02, atol=2e-3)  # still around the peg
    body = mirrored[40:].mean(0)
    assert (body - on_peg) @ across < -0.04, "the body still hangs below the peg"
    assert body[1] < -0.03, "the opening now faces the other side"


def test_a_tilted_solution_for_an_upright_task_is_levelled_about_its_frame():
    from rndf_harness.demo import place_options
    from rndf_protocol.messages import Solution

    frame = np.eye(4)
    frame[:3, 3] = [0.5, 0.2, 0.7]
    yaw, tilt = Rotation.from_euler("z", 40, degrees=True), Rotation.from_rotvec([0.3, -0.2, 0.0])
    T_B = np.eye(4)
    T_B[:3, :3] = (tilt * yaw).as_matrix()
    T_B[:3, 3] = frame[:3, 3] - T_B[:3, :3] @ np.array([0.52, 0.18, 0.66])  # (0.52, 0.18, 0.66) goes to the frame
    clouds = {"A": np.full((20, 3), 5.0), "B": np.random.default_rng(0).normal(size=(50, 3))}
    level = place_options("bottle_in_container", Solution(Pose(T_B), 0.0, Pose(frame)), clouds)[0].T_B
    np.testing.assert_allclose(level[:3, 2], [0.0, 0.0, 1.0], atol=1e-9)  # upright stays upright
    np.testing.assert_allclose(level[:3, :3] @ [0.52, 0.18, 0.66] + level[:3, 3], frame[:3, 3], atol=1e-9)
    # the least correction: the turn about the vertical is the solution's own
    assert abs(np.degrees(np.arctan2(level[1, 0], level[0, 0])) - 40.0) < 8.0
    hanging = place_options("mug_on_rack", Solution(Pose(T_B), 0.0, Pose(frame)), clouds)[0].T_B
    np.testing.assert_allclose(hanging, T_B)  # a hung mug is tilted on purpose


def test_awkward_hand_poses_are_tried_last():
    from rndf_harness.demo import by_place_approach
    from rndf_protocol.messages import Grasp

    def grasp(approach):  # a tool pose at the workspace with its z axis along `approach`
        z = np.asarray(approach, float) / np.linalg.norm(approach)
        x = np.cross([0.0, 1.0, 0.0], z) if abs(z[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
        T = np.eye(4)
        T[:3, :3] = np.column_stack([x / np.linalg.norm(x), np.cross(z, x / np.linalg.norm(x)), z])
        T[:3, 3] = [0.55, 0.0, 0.8]
        return Grasp(Pose(T), 0.04, 1.0)

    toward_base, down, outward = grasp([-1, 0, 0]), grasp([0, 0, -1]), grasp([1, 0, 0])
    order = by_place_approach([toward_base, down, outward], [np.eye(4)])
    assert [g for _, g in order] == [down, outward, toward_base]


def test_the_open_hand_backs_out_of_a_hang_along_its_own_axis(monkeypatch):
    """Not back along the place approach: that drags a hung mug's rim along with the fingers.
    Anything else goes back to its pre-place pose."""
    import rndf_harness.demo as demo
    from rndf_protocol.messages import Grasp, PlanReply, Trajectory

    requests = []

    def planned(session, key, request, reply_type, timeout):
        requests.append(request)
        return PlanReply(Trajectory(np.zeros(1), np.zeros((1, 7)), np.zeros(1)), {})

    monkeypatch.setattr(demo, "call", planned)
    G = np.eye(4)
    G[:3, :3] = Rotation.from_euler("x", -90, degrees=True).as_matrix()  # the hand's axis along +y
    G[:3, 3] = [0.5, 0.0, 0.8]
    clouds = {"A": np.full((20, 3), 5.0), "B": np.random.default_rng(0).normal(0.5, 0.02, (50, 3))}
    for hangs in (True, False):
        requests.clear()
        demo.plan_pick_and_place(
            None, np.zeros(7), [Grasp(Pose(G), 0.04, 1.0)], [demo.Place(np.eye(4), np.array([0.0, 0.0, 1.0]))], clouds, 1.0, hangs
        )
        _, carry, place = requests
        pre_place, at_place, _, after = (pose.matrix for pose in place.waypoints)
        np.testing.assert_allclose(pre_place[:3, 3] - at_place[:3, 3], [0.0, 0.0, demo.APPROACH_M], atol=1e-12)  # in from above
        np.testing.assert_allclose(carry.waypoints[0].matrix, pre_place, atol=1e-12)  # carried to where the place starts
        out = [0.0, -demo.APPROACH_M, 0.0] if hangs else [0.0, 0.0, demo.APPROACH_M]  # along the hand's -z, or back up
        np.testing.assert_allclose(after[:3, 3] - at_place[:3, 3], out, atol=1e-12)
        assert place.gripper[-2:] == [0.08, 0.08], "open before backing out"
        assert carry.gripper_start == place.gripper_start == 0.0, "held all the way"


def _held_bowl():
    """A top-down grasp of B and a place 35 cm over, from above: (G, T_B, the hand at the pre-place)."""
    import rndf_harness.demo as demo

    G = np.eye(4)
    G[:3, :3] = Rotation.from_euler("x", 180, degrees=True).as_matrix()
    G[:3, 3] = [0.5, -0.2, 0.75]
    T_B = np.eye(4)
    T_B[:3, 3] = [0.0, 0.35, 0.05]
    return G, T_B, demo._offset(T_B @ G, np.array([0.0, 0.0, demo.APPROACH_M])).matrix


def _final_place(monkeypatch, located, finger_width=0.02):
    """carry_and_place against scripted services, perception/locate answering `located` (B's
    motion, or None: not seen), the hand held `finger_width` open after the carry -> (the place
    trajectory executed last, the plan requests made after the pick, the episode)."""
    import rndf_harness.demo as demo
    from rndf_protocol import NotFound
    from rndf_protocol.messages import CaptureReply, ExecuteReply, LocateReply, PlanReply, RobotStateReply, Trajectory

    plans, executed = [], []

    def scripted(session, key, request, reply_type, timeout):
        if key.endswith("robot_state"):
            return RobotStateReply(np.zeros(7), finger_width)
        if key.endswith("locate"):
            if located is None:
                raise NotFound("no object near where it was expected")
            return LocateReply(Pose(located), 0.95, 0.001, np.zeros((1, 3), np.float32))
        if key.endswith("capture"):
            return CaptureReply([], {})
        if key.endswith("execute"):
            executed.append(request.trajectory)
            return ExecuteReply(True, "ok", np.zeros(7))
        plans.append(request)
        return PlanReply(Trajectory(np.ones(1), np.zeros((1, 7)), np.zeros(1)), {})

    def planned(t: float) -> PlanReply:
        return PlanReply(Trajectory(np.full(1, t), np.zeros((1, 7)), np.zeros(1)), {})

    monkeypatch.setattr(demo, "call", scripted)
    G, T_B, _ = _held_bowl()
    clouds = {"A": np.full((20, 3), 5.0), "B": np.random.default_rng(0).normal([0.5, -0.2, 0.7], 0.02, (80, 3))}
    ep = demo.Episode("bowl_on_mug", 0)
    plan = demo.PickAndPlace(planned(2.0), planned(3.0), planned(4.0), T_B, G, np.array([0.0, 0.0, 1.0]))
    demo.carry_and_place(ep, None, plan, clouds, 1.0, hangs=False)
    assert [t.times[0] for t in executed[:1]] == [3.0], "the carry is executed as planned"
    return executed[-1], plans, ep


def test_the_place_follows_where_the_held_object_is_seen(monkeypatch):
    """B slid 1 cm and turned 8 deg in the fingers on the way: the hand goes where B, as seen,
    ends at T_B, in straight lines from the pre-place. Seen where it was grasped, or not seen, the
    place planned before the pick is carried out."""
    G, T_B, hand = _held_bowl()
    with_hand = hand @ np.linalg.inv(G)  # B's motion had it not moved in the fingers
    centre = transform_points(with_hand, np.array([[0.5, -0.2, 0.7]]))[0]  # B's middle, carried
    slip = np.eye(4)
    slip[:3, :3] = Rotation.from_euler("z", 8, degrees=True).as_matrix()
    slip[:3, 3] = centre - slip[:3, :3] @ centre + [0.01, 0.0, -0.004]
    executed, (request,), ep = _final_place(monkeypatch, slip @ with_hand)
    place = request.waypoints[1].matrix
    np.testing.assert_allclose(place @ np.linalg.inv(hand) @ slip @ with_hand, T_B, atol=1e-9)  # B, as held, at T_B
    assert ep.in_hand["corrected"] and ep.in_hand["shift_mm"] > 10 and executed.times[0] == 1.0
    assert request.linear == [True, True, True, True], "from the pre-place, every segment is straight"
    for located in (with_hand, None):  # where it was grasped, or not seen
        executed, plans, ep = _final_place(monkeypatch, located)
        assert plans == [] and executed.times[0] == 4.0 and not ep.in_hand.get("corrected")


def test_a_hand_that_closed_on_nothing_ends_the_episode_as_a_drop(monkeypatch):
    """After the carry the fingers have shut (B slipped out on the way): the episode's outcome
    is the drop, and nothing is placed."""
    import rndf_harness.demo as demo

    with pytest.raises(demo.Dropped, match="dropped on the lift or the carry"):
        _final_place(monkeypatch, None, finger_width=0.001)


def test_a_demo_summary_counts_each_stage_and_names_the_missed_scenes():
    from rndf_harness.demo import Episode, summarise

    episodes = []
    for seed, (ok, reason, stages) in enumerate(
        [
            (True, "ok", [("plan", True), ("place", True)]),
            (False, "failed: hanging", [("plan", True), ("place", True)]),
            (False, "NOT_FOUND: no grasp", [("plan", False)]),
        ]
    ):
        ep = Episode("mug_on_rack", seed)
        ep.success, ep.reason, ep.stages = ok, reason, [{"stage": name, "ok": passed, "seconds": 0.1} for name, passed in stages]
        episodes.append(ep)
    out = summarise(episodes)
    assert out["success_rate"] == pytest.approx(1 / 3)
    assert out["plan_ok"] == "2/3" and out["place_ok"] == "2/2" and out["pick_ok"] == "0/0"
    assert out["misses"] == [{"seed": 1, "reason": "failed: hanging"}, {"seed": 2, "reason": "NOT_FOUND: no grasp"}]


def test_an_eval_record_names_the_weights_it_was_judged_with(tmp_path):
    import argparse

    from rndf_harness.cli_eval import _save_eval

    outcomes = [{"reason": "ok"}, {"reason": "failed: hanging"}]
    common = dict(task="mug_on_rack", setting="upright", method="rndf", ablation="", cameras=4, keypoint_noise=0.0, json=False)
    _save_eval(argparse.Namespace(**common, weights="", save=tmp_path / "shipped.json"), {"outcomes": outcomes})
    _save_eval(argparse.Namespace(**common, weights="runs/m", save=tmp_path / "other.json"), {"outcomes": outcomes})
    assert json.loads((tmp_path / "shipped.json").read_text())["title"] == "Success: mug_on_rack (upright, rndf, 4 cameras)"
    other = json.loads((tmp_path / "other.json").read_text())
    assert other["title"] == "Success: mug_on_rack (upright, rndf, 4 cameras, NDF weights runs/m)"
    assert other["figures"]["reasons"] == {"ok": 1, "failed: hanging": 1}


def test_eval_refuses_weights_that_the_method_would_not_use():
    import argparse

    from rndf_harness.cli_eval import _run_eval

    args = argparse.Namespace(method="patch_match", weights="runs/m", in_process=True, ablation="", keypoint_noise=0.0)
    with pytest.raises(SystemExit, match="patch_match uses no NDF"):
        _run_eval(args)


def test_a_demo_scene_holds_a_rack_on_its_post_alone_and_leaves_other_As_free():
    """A paper rack standing on its post alone fell over with the mug on its peg: such a rack is
    held, as the evaluation holds it; our racks (on a base), a mug a bowl goes on, and every B
    are free."""
    from rndf_harness.demo import scene

    baseless = scene("mug_on_rack", 0, {"rack": "paper:easy"}).objects
    assert baseless["A"].fixed and baseless["A"].family == "paper:easy" and not baseless["B"].fixed
    assert not any(spec.fixed for seed in range(3) for spec in scene("mug_on_rack", seed).objects.values())
    assert not any(spec.fixed for spec in scene("bowl_on_mug", 0).objects.values())

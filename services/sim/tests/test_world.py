"""The PyBullet world: stable upright placements, fixed arbitrary ones, and camera clouds that lie
on the objects' surfaces and match the raycaster that makes the training clouds."""

from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from rndf_protocol import InvalidArgument
from rndf_protocol.messages import CaptureRequest, ObjectSpec, Pose, ResetRequest
from rndf_sim.cameras import backproject, raycast_points
from rndf_sim.core import SimCore
from rndf_sim.objects import CATEGORIES, make_object
from rndf_sim.world import HOME, World


@pytest.fixture(scope="module")
def world():
    w = World()
    yield w
    w.close()


def _to_local(points: np.ndarray, T: np.ndarray) -> np.ndarray:
    return (points - T[:3, 3]) @ T[:3, :3]


@pytest.mark.parametrize("category", CATEGORIES)
def test_stands_stably_upright(world, category):
    obj = make_object(category, 1001)
    rng = np.random.default_rng(1)
    T0 = world.place_upright("A", obj, rng)
    world.step(2.0)
    T1 = world.pose("A")
    tilt = np.degrees(np.arccos(np.clip(T1[2, 2], -1, 1)))
    assert tilt < 3.0, f"{category} tipped over by {tilt:.1f} deg"
    assert np.linalg.norm(T1[:3, 3] - T0[:3, 3]) < 0.005


@pytest.mark.parametrize("noise", [0.0, 0.001])
def test_rendered_points_lie_on_the_surface(world, noise):
    obj = make_object("mug", 1002)
    T = world.place_upright("A", obj, np.random.default_rng(2))
    frames = world.capture(4, depth_noise_m=noise, rng=np.random.default_rng(3))
    pts = world.object_cloud("A", frames)
    assert len(pts) > 2000
    dist = np.abs(obj.sdf(_to_local(pts, T)))
    assert np.percentile(dist, 95) < 0.0025 + 2.5 * noise


def test_arbitrary_placement_is_held_in_the_air(world):
    obj = make_object("bowl", 1004)
    T = world.place_arbitrary("A", obj, np.random.default_rng(4))
    world.step(1.0)
    np.testing.assert_allclose(world.pose("A"), T, atol=1e-6)


def test_pybullet_render_matches_the_training_raycaster(world):
    """Training clouds are raycast, not rendered by PyBullet: both must see the same points."""
    obj = make_object("mug", 1005)
    T = world.place_upright("A", obj, np.random.default_rng(5))
    cam = world.cameras[0]
    depth, seg = world.render(cam)
    rendered = backproject(depth, cam.intrinsics.matrix, cam.T_world_cam, seg == world.objects["A"])
    verts = obj.mesh.vertices @ T[:3, :3].T + T[:3, 3]
    raycast = raycast_points([(verts, obj.mesh.faces)], cam.intrinsics, cam.T_world_cam)
    assert abs(len(rendered) - len(raycast)) < 0.05 * len(raycast)
    d, i = cKDTree(raycast).query(rendered)
    # same pixels, same surface: no systematic offset; spread only where rays graze the surface
    assert np.median(d) < 0.0015 and np.percentile(d, 95) < 0.004
    assert np.linalg.norm((rendered - raycast[i]).mean(0)) < 0.0005


def test_dropped_cameras_and_bad_requests(world):
    core = SimCore(world)
    spec = ObjectSpec("mug", 1006, pose=Pose(np.array([[1, 0, 0, 0.55], [0, 1, 0, 0], [0, 0, 1, 0.63], [0, 0, 0, 1.0]])))
    reply = core.reset(ResetRequest({"A": spec}))
    assert set(reply.poses) == {"A"}
    one = core.capture(CaptureRequest(cameras=1))
    assert len(one.frames) == 1 and one.roles == {"A": world.objects["A"]}
    assert (one.frames[0].segmentation == world.objects["A"]).sum() > 500
    with pytest.raises(InvalidArgument, match="cameras"):
        core.capture(CaptureRequest(cameras=5))
    with pytest.raises(InvalidArgument, match="category"):
        core.reset(ResetRequest({"A": ObjectSpec("teapot", 1)}))


def test_the_robot_is_filtered_out_of_its_own_cameras(world):
    """With the arm reaching over the table, its pixels carry no depth (as a URDF self-filter
    would leave them), so nothing of the arm is taken for an object."""
    world.clear()
    world.reset_robot([0.0, 0.4, 0.0, -1.6, 0.0, 2.0, 0.785], 0.08)  # the hand over the table's middle
    try:
        frames = world.capture(4)
        robot_pixels = sum(int((seg == world.robot).sum()) for _, _, seg in frames)
        assert robot_pixels > 1000, "the arm is not in view: the test shows nothing"
        assert all(np.all(np.isinf(depth[seg == world.robot])) for _, depth, seg in frames)
        assert np.isfinite(frames[0][1][frames[0][2] != world.robot]).any()
    finally:
        world.reset_robot(HOME, 0.08)


def test_a_mugs_handle_and_a_racks_peg_collide_as_their_meshes_are(world):
    """Mugs and racks collide through their exact convex pieces: a VHACD decomposition of the
    whole shrank a handle's hole by about 3 mm a side and, with Bullet's 1 mm margin, thickened a
    peg by 1.7 mm. Rays along the hole's axis pass where the mesh's do (all but its rim), and a
    probe's distance to a peg is the mesh's to within 0.3 mm."""
    import pybullet as pb

    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 1.5]  # above everything else in the world
    mug = make_object("mug", 1189)
    world.add_object("A", mug, T, fixed=True)
    centre = mug.keypoints["handle_centre"]
    axis = np.cross(mug.axes["up"], mug.axes["handle"])
    axis /= np.linalg.norm(axis)
    grid = np.stack(np.meshgrid(np.arange(-0.015, 0.0151, 0.0015), [0.0], np.arange(-0.018, 0.0181, 0.0015)), -1).reshape(-1, 3)
    starts = centre + grid - 0.06 * axis
    mesh_free = ~mug.mesh.ray.intersects_any(starts, np.tile(axis, (len(starts), 1)))
    hits = pb.rayTestBatch(list(starts + T[:3, 3]), list(starts + 0.12 * axis + T[:3, 3]), physicsClientId=world.client)
    hull_free = np.array([hit[0] == -1 for hit in hits])
    assert hull_free[mesh_free].mean() > 0.8 and not hull_free[~mesh_free].any()

    rack = make_object("rack", 1005)
    world.add_object("A", rack, T, fixed=True)
    probe = pb.createMultiBody(
        0, pb.createCollisionShape(pb.GEOM_SPHERE, radius=0.001, physicsClientId=world.client), physicsClientId=world.client
    )
    mid, peg = rack.keypoints["peg0_mid"], rack.axes["peg0"]
    out = np.cross(peg, [0.0, 0.0, 1.0])
    out /= np.linalg.norm(out)
    try:
        for gap in (0.006, 0.009):
            at = mid + gap * out
            pb.resetBasePositionAndOrientation(probe, list(at + T[:3, 3]), [0, 0, 0, 1], physicsClientId=world.client)
            closest = pb.getClosestPoints(world.objects["A"], probe, 0.05, physicsClientId=world.client)
            distance = min(c[8] for c in closest) + 0.001  # to the probe's centre
            assert abs(distance - rack.sdf(at[None])[0]) < 3e-4
    finally:
        pb.removeBody(probe, physicsClientId=world.client)
        world.remove("A")


def test_the_same_scene_reset_twice_settles_and_renders_the_same():
    """A reset rebuilds the simulation: right after the same scene, and after others (bodies
    added and removed, the arm moved), the same request gives the same poses and depth images,
    to the bit (on one world kept across resets they differed by about 0.1 mm)."""
    core = SimCore(World())
    T = np.eye(4)
    T[:3, 3] = [0.55, 0.15, 0.627]
    request = ResetRequest({"A": ObjectSpec("mug", 1003, pose=Pose(T)), "B": ObjectSpec("bowl", 1004, pose=Pose(T @ _shifted(-0.3)))})

    def scene() -> tuple[dict, list[np.ndarray]]:
        reply = core.reset(request)
        return {r: p.matrix for r, p in reply.poses.items()}, [f.depth for f in core.capture(CaptureRequest(cameras=2)).frames]

    first = scene()
    seen = [scene()]
    core.reset(ResetRequest({"A": ObjectSpec("bottle", 1005, pose=Pose(T))}))
    core.world.reset_robot([0.3, 0.2, 0.0, -2.0, 0.0, 2.0, 0.5], 0.04)
    core.world.step(0.5)
    seen.append(scene())
    for poses, depth in seen:
        for role in ("A", "B"):
            np.testing.assert_array_equal(first[0][role], poses[role])
        for a, b in zip(first[1], depth, strict=True):
            np.testing.assert_array_equal(a, b)
    core.world.close()


def _shifted(dy: float) -> np.ndarray:
    T = np.eye(4)
    T[1, 3] = dy
    return T


def test_a_blocked_motion_names_what_the_arm_ran_into():
    from rndf_protocol.messages import ExecuteRequest, Trajectory

    world = World()
    try:
        core = SimCore(world)
        swung = np.array(HOME)
        swung[0] = 0.6
        world.reset_robot(swung, 0.08)
        box = make_object("container", 1001)
        T = np.eye(4)
        T[:3, 3] = world.tcp_pose()[:3, 3] - [0.0, 0.0, box.mesh.extents[2] / 2]  # where the hand will be
        world.add_object("A", box, T, fixed=True)
        world.reset_robot(HOME, 0.08)
        positions = np.stack([HOME, swung])
        reply = core.follow(ExecuteRequest(Trajectory(np.array([0.0, 1.5]), positions, np.full(2, 0.08))))
        assert not reply.ok and "tracking error" in reply.message
        assert "in contact:" in reply.message and "-A" in reply.message, reply.message
        world.reset_robot(HOME, 0.08)
        world.step(0.05)
        assert world.contacts() == []
    finally:
        world.close()


def test_a_wrist_folded_onto_the_forearm_is_named_as_such():
    """The hand pressed on its own forearm (joint 6 at 0, joint 7 turned) is a contact the
    message names, as a planner that missed it would need to know."""
    world = World()
    try:
        folded = np.array(HOME)
        folded[5:] = [0.0, 2.356]
        world.reset_robot(folded, 0.08)
        world.step(0.05)
        assert "panda_hand-panda_link5" in world.contacts(), world.contacts()
    finally:
        world.close()


def test_only_what_both_fingers_touch_is_held():
    """A body one finger brushes (a rack on a carry) is something the hand ran into, not
    something it holds: its push counts on the wrist, and a blocked motion names that finger."""
    from rndf_sim.world import _held

    # pybullet contact points: [1] the robot, [2] the other body, [3] the robot's link (9, 10: the fingers)
    robot, mug, rack, table = 1, 5, 6, 7
    touching = [(0, robot, mug, 9), (0, robot, mug, 10), (0, robot, rack, 10), (0, robot, rack, 8)]
    touching += [(0, robot, robot, 9), (0, robot, robot, 10), (0, robot, table, 9), (0, robot, table, 10)]
    assert _held(touching, lambda body: body != table) == {mug}
    assert _held([(0, robot, rack, 10)], lambda body: True) == set()


def test_a_mug_held_by_its_rim_stays_put_in_the_fingers_as_the_hand_turns_it():
    """Five test mugs, each held across its wall at the side of its rim (the handle a quarter
    turn away) and turned 75 deg about the line through the fingers, as a hang turns them: on
    average they turn under 2.5 deg in the fingers (4.5 at 40 N of grip)."""
    world = World()
    try:
        q = np.array(HOME)
        q[6] -= np.pi  # the hand turned half round: its fingers close along joint 6's axis
        world.reset_robot(q, 0.08)
        T = world.tcp_pose()
        closing = T[:3, 1] / np.linalg.norm(T[:3, 1])
        turned = []
        for mug_id in range(1000, 1005):
            mug = make_object("mug", mug_id)
            height = mug.mesh.bounds[1, 2]
            rim = mug.mesh.vertices[(mug.mesh.vertices[:, 2] > height - 0.003) & (mug.mesh.vertices[:, 0] < 0)]
            radii = np.linalg.norm(rim[:, :2], axis=1)
            handle = np.cross([0.0, 0.0, 1.0], closing)  # the mug's +x, across the closing line
            T_mug = np.eye(4)
            T_mug[:3, :3] = np.column_stack([handle, np.cross([0.0, 0.0, 1.0], handle), [0.0, 0.0, 1.0]])
            T_mug[:3, 3] = T[:3, 3] + closing * 0.5 * (radii.min() + radii.max()) - [0.0, 0.0, height - 0.015]
            world.reset_robot(q, 0.08)
            world.add_object("B", mug, T_mug)
            pb.setGravity(0, 0, 0, physicsClientId=world.client)  # held where it is while the fingers close
            world.follow(np.array([0.0, 0.5]), np.stack([q, q]), np.zeros(2), settle_s=0.5)
            pb.setGravity(0, 0, -9.81, physicsClientId=world.client)
            held = np.linalg.inv(world.tcp_pose()) @ world.pose("B")
            tilted = q.copy()
            tilted[5] += np.radians(75)
            world.follow(np.array([0.0, 0.5, 2.5]), np.stack([q, q, tilted]), np.zeros(3), settle_s=0.5)
            now = np.linalg.inv(world.tcp_pose()) @ world.pose("B")
            turned.append(np.degrees(Rotation.from_matrix(now[:3, :3] @ held[:3, :3].T).magnitude()))
            world.remove("B")
        assert np.mean(turned) < 2.5, turned
    finally:
        world.close()

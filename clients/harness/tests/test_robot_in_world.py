"""The sim's robot driven by the grasp and planner cores in-process: a grasp holds what it
closed on, and a guarded motion stops at a contact."""

from __future__ import annotations

import numpy as np
import pytest

from rndf_protocol import InvalidArgument
from rndf_sim.core import SimCore
from rndf_sim.objects import make_object
from rndf_sim.world import HOME, World


@pytest.fixture(scope="module")
def world():
    w = World()
    yield w
    w.close()


def test_a_grasped_bottle_stays_where_the_hand_closed_on_it(world):
    """The fingers are geared as on the real hand: two independently driven fingers squeezing an
    object let the pair drift sideways (a bottle moved 1-4 cm along the closing axis), and the
    place computed from the grasp was then off by as much."""
    from rndf_grasp.core import GraspCore
    from rndf_harness.demo import pick_request
    from rndf_planner.core import PlannerCore
    from rndf_protocol.messages import GraspRequest

    world.clear()
    world.reset_robot(HOME, 0.08)
    T0 = world.place_upright("B", make_object("bottle", 1004), np.random.default_rng(0), xy=np.array([0.5, -0.15]))
    grasp = GraspCore().propose(GraspRequest(world.object_cloud("B", world.capture(4)), count=3)).grasps[0]
    pick = PlannerCore().plan(pick_request(world.joint_state()[0], grasp)).trajectory
    world.follow(pick.times, pick.positions, pick.gripper)
    assert world.pose("B")[2, 3] - T0[2, 3] > 0.1, "the bottle was not lifted"
    planned = np.linalg.inv(grasp.pose.matrix) @ T0  # the bottle in the hand, had it not moved on closing
    held = np.linalg.inv(world.tcp_pose()) @ world.pose("B")
    assert abs(held[1, 3] - planned[1, 3]) < 0.005, f"moved {1000 * (held[1, 3] - planned[1, 3]):.0f} mm along the closing axis"


def test_a_guarded_motion_stops_at_a_contact(world):
    """The hand driven 3 cm into the table: unguarded, the fingers press on against it; guarded
    at 10 N, the arm holds where the fingers met the table, and says with what force, pushing
    up."""
    from rndf_planner.kinematics import Panda
    from rndf_protocol.messages import ExecuteRequest, Trajectory
    from rndf_sim.world import ROBOT_BASE, TABLE_HEIGHT

    T_base = np.eye(4)
    T_base[:3, 3] = ROBOT_BASE
    robot = Panda(T_base)
    down = np.eye(4)
    down[:3, :3] = np.diag([1.0, -1.0, -1.0])
    line = []
    for z in np.linspace(0.08, -0.03, 12):  # the fingertips from 8 cm above the table to 3 cm into it
        down[:3, 3] = [0.5, 0.0, TABLE_HEIGHT + z]
        line.append(robot.ik(down, line[-1:] or [np.asarray(HOME, float)]))
    positions = np.asarray(line)
    trajectory = Trajectory(np.linspace(0.0, 2.0, len(line)), positions, np.zeros(len(line)))
    core = SimCore(world)
    world.clear()
    for guard in (0.0, 10.0):
        world.reset_robot(positions[0], 0.0)
        reply = core.follow(ExecuteRequest(trajectory, stop_force_n=guard))
        if not guard:
            assert not reply.stopped and reply.tool_pose.matrix[2, 3] < TABLE_HEIGHT + 0.01
            continue
        assert reply.ok and reply.stopped and np.linalg.norm(reply.force) > guard
        assert reply.force[2] > 0.8 * np.linalg.norm(reply.force), "the table pushes the hand up"
        assert reply.tool_pose.matrix[2, 3] > TABLE_HEIGHT, "it stopped where the fingers met the table"
    world.reset_robot(HOME, 0.08)
    with pytest.raises(InvalidArgument, match="stop_force_n"):
        core.follow(ExecuteRequest(trajectory, stop_force_n=-1.0))


def test_the_planner_refuses_every_point_the_simulated_arm_touches(world):
    """Random arm configurations clear of the table, and points scattered about the links: each
    one the simulator finds touching the arm (the fingers aside: they are modelled at their
    opening) the planner's arm model refuses at its margin, and it refuses some free ones near
    the arm too (spheres fitted by hand missed 402 of 1481 such points)."""
    import pybullet as pb

    from rndf_planner.core import PlannerCore
    from rndf_planner.planning import Scene
    from rndf_sim.world import TABLE_HEIGHT

    world.clear()
    planner = PlannerCore()
    robot = planner.robot
    client = world.client
    probe = pb.createMultiBody(
        0, pb.createCollisionShape(pb.GEOM_SPHERE, radius=0.001, physicsClientId=client), -1, [5, 5, 5], physicsClientId=client
    )
    rng = np.random.default_rng(0)
    touching = refused = missed = 0
    checked = 0
    while checked < 40:
        q = np.clip(np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785]) + rng.normal(0, 0.6, 7), robot.lower, robot.upper)
        if not Scene(robot, np.zeros((0, 3)), TABLE_HEIGHT).valid(q):
            continue
        checked += 1
        world.reset_robot(q, 0.08)
        poses = robot.links(q)
        for _ in range(20):
            point = poses[rng.integers(2, len(poses))][:3, 3] + rng.normal(0, 0.07, 3)
            pb.resetBasePositionAndOrientation(probe, point.tolist(), [0, 0, 0, 1], physicsClientId=client)
            touches = any(c[3] not in (9, 10) for c in pb.getClosestPoints(world.robot, probe, 0.0, physicsClientId=client))
            valid = Scene(robot, point[None], TABLE_HEIGHT).valid(q)  # at its default margin
            touching += touches
            refused += not valid
            missed += touches and valid
    pb.removeBody(probe, physicsClientId=client)
    world.reset_robot(HOME, 0.08)
    assert touching > 100 and missed == 0, (touching, missed)
    assert refused > touching, "no free point near the arm refused: the margin is not applied"

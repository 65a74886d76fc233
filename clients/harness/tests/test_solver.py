"""The solver core in-process, against the descriptor core with the shipped weights."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from rndf_descriptor.core import DescriptorCore
from rndf_protocol import InvalidArgument, NotFound
from rndf_protocol.demos import load_demos
from rndf_protocol.messages import Pose, SolveRequest, TasksRequest, TeachRequest
from rndf_solver.core import SHIPPED_DEMOS, SolverCore
from rndf_solver.relational import TeachConfig
from rndf_solver.taskfile import load_task, save_task

DEMOS = SHIPPED_DEMOS


@pytest.fixture(scope="module")
def descriptor():
    return DescriptorCore(device="cpu")


@pytest.fixture(scope="module")
def taught(descriptor, tmp_path_factory):
    task_dir = tmp_path_factory.mktemp("tasks")
    core = SolverCore(descriptor, task_dir)
    _, cats, demos = load_demos(DEMOS / "bowl_on_mug")
    core.teach(TeachRequest("bowl_small", cats, demos[:3], energy_steps=20), TeachConfig(query_points=128, rounds=1))
    return core, demos


def test_shipped_demos_load_for_every_task():
    for task in ("mug_on_rack", "bowl_on_mug", "bottle_in_container"):
        name, _, demos = load_demos(DEMOS / task)
        assert name == task and len(demos) == 10 and demos[0].keypoint is not None


def test_teach_writes_a_versioned_task(taught):
    core, _ = taught
    infos = {t.name: t for t in core.tasks(TasksRequest()).tasks}
    assert infos["bowl_small"].version.startswith("bowl_small@")
    task = core.registry.get("bowl_small")
    assert task.query_points.shape == (128, 3) and task.target_A.shape == (128, 640) and task.demos == 3
    assert task.energy_figures["train_steps"] == 20  # the request's, not the service's default
    _, cats, demos = load_demos(DEMOS / "bowl_on_mug")
    with pytest.raises(InvalidArgument, match="energy_steps"):
        core.teach(TeachRequest("bowl_small", cats, demos[:3], energy_steps=-1))


def test_solve_on_a_taught_demo_reproduces_its_motion(taught):
    """On the very clouds of the labelled demo, the solution must move B (close) to where the
    demo put it: the mechanics of both stages, independent of category-level generalisation."""
    core, demos = taught
    demo = demos[0]
    grasp = Pose(np.eye(4))
    reply = core.solve(SolveRequest("bowl_small", {"A": demo.cloud_A, "B": demo.cloud_B}, grasp=grasp, request_id="r1"))
    moved = demo.cloud_B @ reply.T_B.matrix[:3, :3].T + reply.T_B.matrix[:3, 3]
    final = demo.cloud_B @ demo.T_B.matrix[:3, :3].T + demo.T_B.matrix[:3, 3]
    gap = np.median(cKDTree(final).query(moved)[0])
    assert gap < 0.02, f"B lands {gap * 1000:.0f} mm from the demo's final pose"
    assert reply.request_id == "r1" and len(reply.solutions) == 3
    assert reply.solutions[0].score <= reply.solutions[-1].score
    np.testing.assert_allclose(reply.place_pose.matrix, reply.T_B.matrix)
    assert set(reply.timings) == {"stage_A_s", "stage_B_s", "refine_s"} and "energy" in reply.scores


def test_unknown_task_and_bad_clouds(taught):
    core, demos = taught
    with pytest.raises(NotFound, match="unknown task 'teapot_on_mug'"):
        core.solve(SolveRequest("teapot_on_mug", {"A": demos[0].cloud_A, "B": demos[0].cloud_B}))
    with pytest.raises(InvalidArgument, match="missing"):
        core.solve(SolveRequest("bowl_small", {"A": demos[0].cloud_A}))
    with pytest.raises(InvalidArgument, match="at least 32"):
        core.solve(SolveRequest("bowl_small", {"A": demos[0].cloud_A[:5], "B": demos[0].cloud_B}))


def test_corrupted_task_file_is_detected_and_never_used(taught, tmp_path):
    core, _ = taught
    task = core.registry.get("bowl_small")
    path = save_task(task, tmp_path)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(InvalidArgument, match=r"corrupted|checksum"):
        load_task(path)
    listed = {t.name: t.version for t in SolverCore(None, tmp_path).tasks(TasksRequest()).tasks}
    assert listed["bowl_small"].startswith("unusable")


def test_the_registry_keeps_a_task_until_its_file_is_replaced(taught, tmp_path):
    from dataclasses import replace

    from rndf_solver.taskfile import TaskRegistry

    core, _ = taught
    save_task(core.registry.get("bowl_small"), tmp_path)
    registry = TaskRegistry([tmp_path])
    first = registry.get("bowl_small")
    assert registry.get("bowl_small") is first
    save_task(replace(first, demos=7), tmp_path)  # a re-teach: a new file renamed over the old
    again = registry.get("bowl_small")
    assert again is not first and again.demos == 7


def test_a_task_says_whether_it_hangs_and_keeps_it_on_disk(taught, tmp_path):
    """Taught from bowl-on-mug demos, a task does not hang; the flag survives a save and a load;
    a task file from before the flag (the shipped bowl on mug) still passes its checksum, and
    does not hang; the shipped mug on rack does."""
    from dataclasses import replace

    from rndf_solver.core import SHIPPED_TASKS

    assert not load_task(SHIPPED_TASKS / "bowl_on_mug.npz").hangs
    assert load_task(SHIPPED_TASKS / "mug_on_rack.npz").hangs
    core, _ = taught
    resting = core.registry.get("bowl_small")
    assert not resting.hangs
    hanging = replace(resting, hangs=True)
    assert hanging.checksum != resting.checksum
    assert load_task(save_task(hanging, tmp_path)).hangs
    assert not load_task(save_task(resting, tmp_path)).hangs


def test_sequence_stands_the_mug_up_then_puts_the_bowl_on_it(taught):
    """A relation to a fixed frame (the mug upright on the table at a spot), then bowl on mug on
    the mug as the first step left it: transforms composed from the initial clouds."""
    from rndf_harness.cli_tasks import upright_demos
    from rndf_protocol.messages import SequenceRequest, SequenceStep

    core, demos = taught
    cats = {"A": "mug", "B": "bowl"}
    core.teach(TeachRequest("mug_upright", {"B": cats["A"]}, upright_demos(demos[:3], "A")), TeachConfig(query_points=128))
    demo = demos[0]
    mug, bowl = demo.cloud_A, demo.cloud_B
    spot = np.eye(4)
    spot[:3, 3] = [mug[:, 0].mean() + 0.05, mug[:, 1].mean(), mug[:, 2].min()]  # 5 cm along x from where it stands
    reply = core.sequence(
        SequenceRequest(
            [SequenceStep("mug_upright", B="mug", place_frame=Pose(spot)), SequenceStep("bowl_small", B="bowl", A="mug")],
            {"mug": mug, "bowl": bowl},
            request_id="seq",
        )
    )
    assert set(reply.transforms) == {"mug", "bowl"} and len(reply.steps) == 2 and reply.request_id == "seq"
    T_mug, T_bowl = reply.transforms["mug"].matrix, reply.transforms["bowl"].matrix
    moved_mug = mug @ T_mug[:3, :3].T + T_mug[:3, 3]
    assert abs(moved_mug[:, 0].mean() - spot[0, 3]) < 0.02 and abs(moved_mug[:, 2].min() - spot[2, 3]) < 0.015
    assert T_mug[2, 2] > np.cos(np.radians(15)), "the mug no longer stands upright"
    moved_bowl = bowl @ T_bowl[:3, :3].T + T_bowl[:3, 3]
    assert np.linalg.norm(moved_bowl[:, :2].mean(0) - moved_mug[:, :2].mean(0)) < 0.03, "the bowl is not over the moved mug"
    assert moved_bowl[:, 2].mean() > moved_mug[:, 2].mean()
    with pytest.raises(InvalidArgument, match="place_frame"):
        core.solve(SolveRequest("mug_upright", {"B": mug}))
    with pytest.raises(InvalidArgument, match="no cloud named 'cup'"):
        core.sequence(SequenceRequest([SequenceStep("bowl_small", B="bowl", A="cup")], {"bowl": bowl}))


def test_distinct_frames_skip_near_duplicates():
    from scipy.spatial.transform import Rotation

    from rndf_solver.relational import _distinct

    poses = np.tile(np.eye(4), (4, 1, 1))
    poses[1, :3, 3] = [0.005, 0, 0]  # the same frame, 5 mm off
    poses[2, :3, :3] = Rotation.from_euler("x", 180, degrees=True).as_matrix()  # upside down
    poses[3, :3, 3] = [0.1, 0, 0]
    kept = _distinct(poses, 2)
    assert len(kept) == 2 and np.allclose(kept[1], poses[2])
    assert len(_distinct(poses, 5)) == 3 and len(_distinct(poses, 1)) == 1


def test_query_points_spread_as_far_as_B_reaches_and_frame_points_stay_close(taught):
    """B's query cloud follows B's size (std = B's radius); A's frame points are a tighter
    Gaussian (std = frame_spread x that radius) about the same labelled point."""
    core, demos = taught
    task = core.registry.get("bowl_small")
    radius = np.mean([np.linalg.norm(d.cloud_B - d.cloud_B.mean(0), axis=1).max() for d in demos[:3]])
    spread = task.query_points.std(0).mean()
    assert 0.85 * radius < spread < 1.15 * radius, f"query std {spread * 1000:.0f} mm for B of radius {radius * 1000:.0f} mm"
    frame = task.frame_points.std(0).mean()
    tight = TeachConfig().frame_spread * radius
    assert 0.85 * tight < frame < 1.15 * tight, f"frame std {frame * 1000:.0f} mm, expected {tight * 1000:.0f} mm"
    assert task.target_A.shape[0] == len(task.frame_points) and task.target_B.shape[0] == len(task.query_points)
    for field in ("query_spread", "frame_spread"):
        with pytest.raises(ValueError, match=field):
            TeachConfig(**{field: 0.0})


class _ScriptedBackend:
    """Stage B finds two upright candidates and a far worse tilted one; the energy prefers the
    tilted one (as a task's energy did for bottles). `penetration`: per candidate, the fraction of
    B's points the refinement found inside A."""

    def __init__(self, penetration: tuple[float, ...] = ()) -> None:
        self.penetration = np.array(penetration)
        self.tilted = np.eye(4)
        self.tilted[:3, :3] = Rotation.from_euler("x", 35, degrees=True).as_matrix()

    def localize(self, req):
        from rndf_protocol.messages import LocalizeReply

        if req.category == "container":
            return LocalizeReply(np.eye(4)[None], np.array([1.0]), "v")
        return LocalizeReply(np.stack([np.eye(4), np.eye(4), self.tilted]), np.array([2.0, 2.05, 2.6]), "v")

    def refine(self, req):
        from rndf_protocol.messages import RefineReply

        energies = np.array([-1.0, -1.1, -2.0])  # lowest for the tilted one
        order = np.argsort(energies)
        through = self.penetration[order] if len(self.penetration) else np.zeros(0)
        return RefineReply(req.poses[order], energies[order], "v", {}, order, through)


def test_energy_ranks_only_among_candidates_close_to_the_best_descriptor_loss():
    from rndf_solver.relational import SolveConfig, solve
    from rndf_solver.taskfile import CompiledTask

    X = np.zeros((8, 3))
    task = CompiledTask("t", {"A": "container", "B": "bottle"}, X, X, np.zeros((8, 4)), np.zeros((8, 4)), "v", energy=np.ones(3))
    clouds = {"A": np.zeros((50, 3)), "B": np.zeros((50, 3))}
    reply = solve(task, clouds, _ScriptedBackend(), SolveConfig(refine_candidates=3, frame_hypotheses=1))
    assert np.allclose(reply.T_B.matrix, np.eye(4)), "the tilted candidate, 30 % above the best loss, was ranked first"
    assert [s.score for s in reply.solutions] == [-1.1, -1.0, -2.0]
    loose = solve(task, clouds, _ScriptedBackend(), SolveConfig(refine_candidates=3, frame_hypotheses=1, refine_within=1.0))
    assert loose.solutions[0].score == -2.0


def test_candidates_that_put_B_through_A_are_ranked_after_all_others():
    from rndf_solver.relational import SolveConfig, solve
    from rndf_solver.taskfile import CompiledTask

    X = np.zeros((8, 3))
    task = CompiledTask("t", {"A": "container", "B": "bottle"}, X, X, np.zeros((8, 4)), np.zeros((8, 4)), "v", energy=np.ones(3))
    clouds = {"A": np.zeros((50, 3)), "B": np.zeros((50, 3))}
    cfg = SolveConfig(refine_candidates=3, frame_hypotheses=1)
    # the best upright candidate by energy has 3 % of B inside A: it goes after the far tilted one
    reply = solve(task, clouds, _ScriptedBackend(penetration=(0.0, 0.03, 0.0)), cfg)
    assert [s.score for s in reply.solutions] == [-1.0, -2.0, -1.1]
    assert reply.scores["penetration"] == 0.0
    # within the tolerance it keeps its place
    grazing = solve(task, clouds, _ScriptedBackend(penetration=(0.0, 0.004, 0.0)), cfg)
    assert [s.score for s in grazing.solutions] == [-1.1, -1.0, -2.0]
    with pytest.raises(ValueError, match="max_penetration"):
        SolveConfig(max_penetration=1.5)


def test_each_solution_names_the_task_frame_it_was_found_for():
    from rndf_protocol.messages import LocalizeReply, RefineReply
    from rndf_solver.relational import SolveConfig, solve
    from rndf_solver.taskfile import CompiledTask

    shifted = np.eye(4)
    shifted[:3, 3] = [0.1, 0.0, 0.0]

    class TwoFrames:
        def localize(self, req):
            if req.category == "container":  # stage A: two distinct task frames
                return LocalizeReply(np.stack([np.eye(4), shifted]), np.array([1.0, 1.01]), "v")
            return LocalizeReply(np.eye(4)[None], np.array([2.0]), "v")

        def refine(self, req):  # the second frame's candidate has the lower energy
            energies = np.array([-1.0, -3.0])
            order = np.argsort(energies)
            return RefineReply(req.poses[order], energies[order], "v", {}, order)

    task = CompiledTask(
        "t",
        {"A": "container", "B": "bottle"},
        np.zeros((8, 3)),
        np.zeros((8, 3)),
        np.zeros((8, 4)),
        np.zeros((8, 4)),
        "v",
        energy=np.ones(3),
    )
    clouds = {"A": np.zeros((50, 3)), "B": np.zeros((50, 3))}
    reply = solve(task, clouds, TwoFrames(), SolveConfig(refine_candidates=1, frame_hypotheses=2, solutions=2))
    np.testing.assert_allclose(reply.solutions[0].frame.matrix, shifted)
    np.testing.assert_allclose(reply.solutions[1].frame.matrix, np.eye(4))


def test_stage_B_runs_once_in_the_task_frame_and_serves_every_frame():
    """Stage B localises the task's own query points once, giving Q; each stage-A frame F then
    places B by T_B = F Q^-1 (the loss over B's pose for the world points F X is the loss over
    Q = T_B^-1 F for X)."""
    from scipy.spatial.transform import Rotation

    from rndf_protocol.messages import LocalizeReply, RefineReply
    from rndf_solver.relational import SolveConfig, solve
    from rndf_solver.taskfile import CompiledTask

    frames = np.tile(np.eye(4), (2, 1, 1))
    frames[1, :3, :3] = Rotation.from_euler("x", 180, degrees=True).as_matrix()
    frames[1, :3, 3] = [0.0, 0.0, 0.2]
    Q = np.eye(4)
    Q[:3, :3] = Rotation.from_euler("z", 40, degrees=True).as_matrix()
    Q[:3, 3] = [0.05, -0.02, 0.01]
    X = np.random.default_rng(0).normal(0, 0.05, (8, 3))
    stage_B_queries, refined = [], {}

    class Scripted:
        def localize(self, req):
            if req.category == "mug":
                return LocalizeReply(frames, np.array([1.0, 1.01]), "v")
            stage_B_queries.append(req.query_points)
            return LocalizeReply(Q[None], np.array([2.0]), "v")

        def refine(self, req):
            refined["poses"] = req.poses
            return RefineReply(req.poses, np.array([-1.0, -0.5]), "v", {}, np.arange(2))

    task = CompiledTask("t", {"A": "mug", "B": "bowl"}, X, X, np.zeros((8, 4)), np.zeros((8, 4)), "v", energy=np.ones(3))
    reply = solve(task, {"A": np.zeros((50, 3)), "B": np.zeros((50, 3))}, Scripted(), SolveConfig(refine_candidates=1, frame_hypotheses=2))
    assert len(stage_B_queries) == 1
    np.testing.assert_allclose(stage_B_queries[0], X)
    for F, T in zip(frames, refined["poses"], strict=True):
        np.testing.assert_allclose(T, F @ np.linalg.inv(Q), atol=1e-12)
    np.testing.assert_allclose(reply.T_B.matrix, frames[0] @ np.linalg.inv(Q), atol=1e-12)


def _held_clouds_backend(holds: bool):
    """Localisations that name their clouds; a refinement that serves named clouds only if the
    descriptor `holds` them (NotFound otherwise, as an evicted or restarted one answers)."""
    from rndf_protocol.messages import LocalizeReply, RefineReply

    class HeldClouds:
        def __init__(self) -> None:
            self.refines = []

        def localize(self, req):
            return LocalizeReply(np.eye(4)[None], np.array([1.0]), "v", cloud_id=f"id-{req.category}")

        def refine(self, req):
            self.refines.append(req)
            if req.cloud_id and not holds:
                raise NotFound("points: cloud id-bottle is not held by this descriptor")
            return RefineReply(req.poses, np.array([-1.0]), "v", {}, np.arange(1))

    return HeldClouds()


@pytest.mark.parametrize("holds", [True, False])
def test_a_solve_sends_each_cloud_once_and_again_only_to_a_descriptor_that_lost_it(holds):
    from rndf_solver.relational import SolveConfig, solve
    from rndf_solver.taskfile import CompiledTask

    X = np.zeros((8, 3))
    task = CompiledTask("t", {"A": "container", "B": "bottle"}, X, X, np.zeros((8, 4)), np.zeros((8, 4)), "v", energy=np.ones(3))
    clouds = {"A": np.ones((50, 3)), "B": np.full((50, 3), 2.0)}
    backend = _held_clouds_backend(holds)
    reply = solve(task, clouds, backend, SolveConfig(refine_candidates=1, frame_hypotheses=1))
    first = backend.refines[0]
    assert (first.cloud_id, first.terms[0].cloud_id) == ("id-bottle", "id-container")
    assert first.points.shape == first.terms[0].points.shape == (0, 3)
    if holds:
        assert len(backend.refines) == 1
    else:  # sent once more, whole
        assert len(backend.refines) == 2 and not backend.refines[1].cloud_id
        np.testing.assert_array_equal(backend.refines[1].points, clouds["B"])
        np.testing.assert_array_equal(backend.refines[1].terms[0].points, clouds["A"])
    assert reply.scores["energy"] == -1.0

"""Where B stands in A (`rndf_solver.floors`), tested on clouds of boxes and bottles: which demos
rest B inside A, the container's up, B stood on the floor clear of walls and dividers, the
solver's last step that stands its solutions, and its verdict where B fits on no floor."""

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from rndf_protocol.errors import Infeasible
from rndf_protocol.messages import LocalizeReply, transform_points
from rndf_solver.floors import CLEARANCES_M, on_its_base, rests_in, stood_in, upright_frame
from rndf_solver.relational import SolveConfig, rests_in_demos, solve
from rndf_solver.taskfile import CompiledTask

SPACING = 0.003
WALL = 0.005
HEIGHT = 0.1


def _grid(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.stack(np.meshgrid(a, b, indexing="ij"), -1).reshape(-1, 2)


def _box(width: float = 0.24, depth: float = 0.16, divider_x: float | None = -0.04, floor_seen: bool = True) -> np.ndarray:
    """An open box's cloud on a table at z = 0 (its foot all round, its floor WALL up, walls
    HEIGHT tall), centred on the origin, with a divider across it at `divider_x` 80 % as tall;
    without its floor where the cameras did not see it."""
    x, y, z = np.arange(-width / 2, width / 2, SPACING), np.arange(-depth / 2, depth / 2, SPACING), np.arange(0, HEIGHT, SPACING)
    floor = np.c_[_grid(x, y), np.full(len(x) * len(y), WALL)]
    walls = [np.c_[np.full(len(y) * len(z), s * width / 2), _grid(y, z)] for s in (-1, 1)]
    walls += [np.c_[_grid(x, z)[:, :1], np.full(len(x) * len(z), s * depth / 2), _grid(x, z)[:, 1:]] for s in (-1, 1)]
    parts = [floor, *walls] if floor_seen else walls
    if divider_x is not None:
        yz = _grid(y, z[z < 0.8 * HEIGHT])
        parts.append(np.c_[np.full(len(yz), divider_x), yz])
    return np.concatenate(parts)


def _bottle(radius: float = 0.035, height: float = 0.2) -> np.ndarray:
    """A bottle's cloud standing on the table at the origin: its side and its top."""
    turn, z = np.meshgrid(np.linspace(0, 2 * np.pi, round(2 * np.pi * radius / SPACING), endpoint=False), np.arange(0.0, height, SPACING))
    side = np.stack([radius * np.cos(turn), radius * np.sin(turn), z], -1).reshape(-1, 3)
    r, turn = np.meshgrid(np.arange(0, radius, SPACING), np.linspace(0, 2 * np.pi, 30, endpoint=False))
    top = np.stack([r * np.cos(turn), r * np.sin(turn), np.full_like(r, height)], -1).reshape(-1, 3)
    return np.concatenate([side, top])


def _moved(x: float, y: float, z: float, tilt_deg: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("x", tilt_deg, degrees=True).as_matrix()
    T[:3, 3] = [x, y, z]
    return T


def _clearance(T: np.ndarray, A: np.ndarray, B: np.ndarray) -> float:
    """The least distance from B's points placed by T to A's, the floor left out."""
    above_floor = A[A[:, 2] > WALL + 1e-6]
    return float(cKDTree(above_floor).query(transform_points(T, B))[0].min())


def test_a_bottle_in_a_box_rests_in_it_a_bottle_on_top_of_it_or_beside_it_does_not():
    A, B = _box(), _bottle()
    assert rests_in(_moved(0.04, 0.0, WALL + 0.003), A, B)
    assert not rests_in(_moved(0.04, 0.0, HEIGHT + 0.001), A, B), "on the rim: not below A's top"
    assert not rests_in(_moved(0.3, 0.0, 0.0), A, B), "beside the box"
    wide = _bottle(radius=0.15, height=0.05)
    assert not rests_in(_moved(0.0, 0.0, WALL + 0.003), A, wide), "wider than the box: on it, as a bowl on a mug"


def test_only_the_bottle_demos_rest_b_inside_a_and_upright():
    from rndf_protocol.demos import load_demos
    from rndf_solver.core import SHIPPED_DEMOS

    found = {task: rests_in_demos(load_demos(SHIPPED_DEMOS / task)[2]) for task in ("bottle_in_container", "bowl_on_mug", "mug_on_rack")}
    assert found == {"bottle_in_container": (True, True), "bowl_on_mug": (False, False), "mug_on_rack": (False, False)}


def test_a_container_on_its_base_is_told_from_one_in_the_air():
    A = _box()
    assert on_its_base(A)
    for seed in range(4):
        assert not on_its_base(A @ Rotation.random(random_state=seed).as_matrix().T)


def test_a_frame_found_upside_down_on_a_container_on_its_base_is_turned_upright():
    A = _box()
    flipped = np.eye(4)
    flipped[:3, :3] = Rotation.from_euler("xz", [176.0, 30.0], degrees=True).as_matrix()
    flipped[:3, 3] = [0.04, 0.0, 0.02]
    turned = upright_frame(flipped, A)
    np.testing.assert_allclose(turned[:3, 2], [0.0, 0.0, 1.0], atol=1e-9)
    np.testing.assert_allclose(turned[:3, 3], flipped[:3, 3])
    in_air = A @ Rotation.random(random_state=0).as_matrix().T
    np.testing.assert_allclose(upright_frame(flipped, in_air), flipped)


def test_a_bottle_solved_across_a_divider_and_tilted_is_stood_upright_in_the_wide_compartment():
    """Solved 2 cm from the divider (its body through it), 8 deg tilted and 3 cm above the floor:
    stood on the floor of the wider compartment, upright, with the widest clearance there is."""
    A, B = _box(), _bottle()
    solved = _moved(-0.02, 0.01, 0.03, tilt_deg=8.0)
    stand = stood_in(solved, A, B, np.array([0.0, 0.0, 1.0]), upright=True)
    placed = transform_points(stand.T_B, B)
    np.testing.assert_allclose(stand.T_B[:3, 2], [0.0, 0.0, 1.0], atol=0.02)
    assert stand.clearance == CLEARANCES_M[0]
    assert placed[:, 0].min() > -0.04 + WALL, "in the compartment beyond the divider"
    assert _clearance(stand.T_B, A, B) >= CLEARANCES_M[0] - SPACING
    assert WALL < placed[:, 2].min() < WALL + 0.005, "on the floor"
    middle = placed[:, :2].mean(0)
    assert stand.shift == pytest.approx(np.linalg.norm(middle - transform_points(solved, B)[:, :2].mean(0)), abs=0.004)


def test_a_bottle_stood_where_it_is_already_clear_is_hardly_moved():
    A, B = _box(), _bottle()
    stand = stood_in(_moved(0.04, 0.0, WALL + 0.003), A, B, np.array([0.0, 0.0, 1.0]), upright=True)
    assert stand.shift < 0.004


def test_a_long_footprint_that_fits_only_turned_is_turned_about_up():
    """A flat bottle (14 x 4 cm from above) solved across a compartment 10 cm wide and 15 cm deep
    stands only turned 45 deg or more towards its depth (at 60 deg the ellipse is 8 cm across)."""
    A = _box(width=0.2, depth=0.15, divider_x=0.0)
    flat = _bottle(radius=0.07) * [1.0, 0.3, 1.0]
    across = np.eye(4)
    across[:3, 3] = [0.05, 0.0, WALL + 0.003]
    stand = stood_in(across, A, flat, np.array([0.0, 0.0, 1.0]), upright=True)
    assert stand is not None and _clearance(stand.T_B, A, flat) >= CLEARANCES_M[-1] - SPACING
    long_side = stand.T_B[:3, 0]
    assert abs(long_side[1]) > np.sin(np.radians(45)), "turned towards the compartment's depth"


def test_a_bottle_wider_than_every_compartment_stands_nowhere():
    A = _box(width=0.16, depth=0.16, divider_x=0.0)  # two compartments 8 cm wide
    assert stood_in(_moved(0.04, 0.0, 0.02), A, _bottle(radius=0.045), np.array([0.0, 0.0, 1.0]), upright=True) is None


def _solve_scripted_rest(stage_B: list[np.ndarray], A: np.ndarray, B: np.ndarray, cfg: SolveConfig, frame: np.ndarray | None = None):
    """The solver on a resting task (container A, bottle B) whose stage A puts the task frame at
    `frame` (identity) and whose stage B returns the poses Q = T_B^-1 for `stage_B`'s T_Bs."""
    F = np.eye(4) if frame is None else frame

    class Scripted:
        def localize(self, req):
            if req.category == "container":
                return LocalizeReply(F[None], np.array([1.0]), "v")
            return LocalizeReply(np.linalg.inv(np.stack(stage_B)) @ F, 1.0 + 0.1 * np.arange(len(stage_B)), "v")

    X = np.zeros((8, 3))
    task = CompiledTask(
        "rest", {"A": "container", "B": "bottle"}, X, X, np.zeros((8, 4)), np.zeros((8, 4)), "v", rests_in=True, upright=True
    )
    return solve(task, {"A": A, "B": B}, Scripted(), cfg)


def test_the_solver_stands_its_solutions_on_the_floor_and_can_be_told_not_to():
    A, B = _box(), _bottle()
    solved = _moved(-0.03, 0.0, 0.03, tilt_deg=6.0)
    reply = _solve_scripted_rest([solved], A, B, SolveConfig(solutions=1))
    assert reply.scores["stood_on_floor"] == 1.0
    assert _clearance(reply.T_B.matrix, A, B) >= CLEARANCES_M[-1] - SPACING
    raw = _solve_scripted_rest([solved], A, B, SolveConfig(solutions=1, stand_rests=False))
    np.testing.assert_allclose(raw.T_B.matrix, solved, atol=1e-9)


def test_a_bottle_that_fits_on_no_floor_is_infeasible_with_the_reason():
    A = _box(width=0.16, depth=0.16, divider_x=0.0)
    with pytest.raises(Infeasible, match=r"no feasible placement: B \(90 x 90 mm across as seen\) stands on no floor of A"):
        _solve_scripted_rest([_moved(0.04, 0.0, 0.02)], A, _bottle(radius=0.045), SolveConfig(solutions=1))


def test_a_task_taught_on_resting_demos_says_so_and_keeps_it_on_disk(tmp_path):
    from rndf_solver.taskfile import load_task, save_task

    X = np.zeros((8, 3))
    task = CompiledTask(
        "rest", {"A": "container", "B": "bottle"}, X, X, np.zeros((8, 4)), np.zeros((8, 4)), "v", rests_in=True, upright=True
    )
    loaded = load_task(save_task(task, tmp_path))
    assert (loaded.rests_in, loaded.upright, loaded.hangs) == (True, True, False)
    plain = CompiledTask("rest", {"A": "container", "B": "bottle"}, X, X, np.zeros((8, 4)), np.zeros((8, 4)), "v")
    assert plain.checksum != task.checksum, "the flags are part of what the checksum covers"


def test_a_bottle_is_not_stood_on_a_bump_seen_among_floor_that_is_not():
    """A box whose floor the cameras did not see but for the top of a 2.5 cm bump in its middle:
    a bottle beside the bump stands on the floor (taken 8 mm over the foot); one too wide to
    miss the bump stands nowhere, not balanced on it."""
    from rndf_solver.floors import UNSEEN_FLOOR_M

    r, turn = np.meshgrid(np.arange(0, 0.02, SPACING), np.linspace(0, 2 * np.pi, 30, endpoint=False))
    bump = np.stack([r * np.cos(turn), r * np.sin(turn), np.full_like(r, 0.025)], -1).reshape(-1, 3)
    A = np.concatenate([_box(width=0.16, depth=0.16, divider_x=None, floor_seen=False), bump])
    narrow = _bottle(radius=0.02)
    stand = stood_in(_moved(0.0, 0.0, 0.03), A, narrow, np.array([0.0, 0.0, 1.0]), upright=True)
    placed = transform_points(stand.T_B, narrow)
    assert placed[:, 2].min() < UNSEEN_FLOOR_M + 0.005, "on the floor, not on the bump"
    assert cKDTree(bump[:, :2]).query(placed[:, :2])[0].min() > 0.0, "clear of the bump"
    assert stood_in(_moved(0.0, 0.0, 0.03), A, _bottle(radius=0.05), np.array([0.0, 0.0, 1.0]), upright=True) is None

"""Procedural categories and users' meshes: valid solids, exact SDF, deterministic, disjoint splits."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from rndf_sim.objects import CATEGORIES, SPLITS, families, load_mesh_directory, load_mesh_object, make_object

REAL_MESHES = Path(__file__).resolve().parents[3] / "assets" / "real-meshes"
IDS = [0, 7, 1003]


@pytest.mark.parametrize("category", CATEGORIES)
def test_meshes_are_watertight_volumes(category):
    for i in IDS:
        mesh = make_object(category, i).mesh
        assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0, (category, i)
        assert abs(mesh.bounds[0, 2]) < 1e-9, "base must sit at z=0"


@pytest.mark.parametrize("category", CATEGORIES)
def test_sdf_sign_agrees_with_containment(category):
    rng = np.random.default_rng(0)
    for i in IDS:
        obj = make_object(category, i)
        pts = rng.uniform(obj.mesh.bounds[0] - 0.01, obj.mesh.bounds[1] + 0.01, (3000, 3))
        sdf = obj.sdf(pts)
        inside = obj.mesh.contains(pts)
        agree = np.mean((sdf < 0) == inside)
        assert agree > 0.998, (category, i, agree)
        # magnitude: distance to the surface, checked against trimesh's closest point
        sub = pts[:200]
        _, dist, _ = trimesh.proximity.closest_point(obj.mesh, sub)
        np.testing.assert_allclose(np.abs(obj.sdf(sub)), dist, atol=2e-4)


@pytest.mark.parametrize("category", CATEGORIES)
def test_every_category_collides_through_convex_pieces_that_hug_its_mesh(category):
    """The pieces cover the solid (points just under its surface lie in some piece) and add
    only what their hulls fill of a body's inside, a sector's sagitta: up to 7 mm of a thin
    bowl's 8 sectors, half again its volume; a few % elsewhere, handles' overlapping links
    aside."""
    from scipy.spatial import ConvexHull

    obj = make_object(category, 1003)
    parts = obj.convex_parts
    assert parts is not None and len(parts) <= 200, "every procedural object has its exact pieces"
    planes = [ConvexHull(part.vertices).equations for part in parts]
    points, faces = trimesh.sample.sample_surface(obj.mesh, 1500, seed=0)
    under = points - 3e-4 * obj.mesh.face_normals[faces]
    inside = np.zeros(len(under), bool)
    for eq in planes:
        inside |= (under @ eq[:, :3].T + eq[:, 3]).max(1) < 1e-6
    assert inside.mean() > 0.99, f"{(~inside).sum()} points of the solid in no piece"
    volume = sum(part.volume for part in parts)
    assert 0.97 * obj.mesh.volume < volume < 1.6 * obj.mesh.volume


@pytest.mark.parametrize("category", CATEGORIES)
def test_same_id_same_object_different_ids_differ(category):
    a, b, c = make_object(category, 11), make_object(category, 11), make_object(category, 12)
    np.testing.assert_array_equal(a.mesh.vertices, b.mesh.vertices)
    assert a.digest == b.digest != c.digest


def test_variety_reaches_beyond_a_few_radii():
    heights = [make_object("mug", i).mesh.extents[2] for i in range(30)]
    handles = [make_object("mug", i).keypoints["handle_centre"][0] for i in range(30)]
    pegs = [sum(k.endswith("_tip") for k in make_object("rack", i).keypoints) for i in range(30)]
    assert np.ptp(heights) > 0.03 and np.ptp(handles) > 0.015
    assert set(pegs) == {1, 2, 3}


def test_splits_are_disjoint():
    ranges = [set(r) for r in SPLITS.values()]
    assert all(not (a & b) for i, a in enumerate(ranges) for b in ranges[i + 1 :])


def test_mug_handle_hole_is_free_space_a_peg_fits_through():
    for i in range(20):
        obj = make_object("mug", i)
        clearance = obj.sdf(obj.keypoints["handle_centre"][None])[0]
        assert clearance > 0.007, (i, clearance)


def test_rack_peg_tip_is_on_the_peg():
    obj = make_object("rack", 3)
    assert abs(obj.sdf(obj.keypoints["peg0_tip"][None])[0]) < 0.008


@pytest.mark.parametrize("level", ["easy", "medium", "hard"])
def test_paper_racks_keep_within_the_papers_ranges(level):
    """Before the warp, every drawn rack of a paper set has the paper's post and pegs: pegs from
    the post's axis, tilted from vertical, rooted along the height, as many as the set says."""
    from rndf_sim.objects._procedural import PAPER_RACKS, paper_rack

    ranges = PAPER_RACKS[level]
    rng = np.random.default_rng(0)
    for _ in range(30):
        solid = paper_rack(rng, ranges)
        post_h = solid.keypoints["post_top"][2]
        assert ranges.post_h[0] <= post_h <= ranges.post_h[1]
        pegs = [name for name in solid.axes if name.startswith("peg")]
        assert ranges.pegs[0] <= len(pegs) <= ranges.pegs[1]
        for name in pegs:
            root, tip = solid.axes[name]
            assert np.allclose(root[:2], 0.0) and ranges.root[0] - 1e-9 <= root[2] / post_h <= ranges.root[1] + 1e-9
            length = np.linalg.norm(tip - root)
            tilt = np.degrees(np.arccos((tip - root)[2] / length))
            assert ranges.peg_len[0] - 1e-9 <= length <= ranges.peg_len[1] + 1e-9
            assert ranges.tilt[0] - 1e-6 <= tilt <= ranges.tilt[1] + 1e-6


def test_rack_families_are_distinct_seeded_and_named():
    """Each family is its own object for the same id, the same object every time; "wide" draws
    every member; rndf's own racks are those of the plain call; an unknown family names the known."""
    from rndf_sim.objects import families

    names = families("rack")
    assert names[0] == "ours" and names[-1] == "wide" and {"paper:easy", "paper:medium", "paper:hard", "real"} <= set(names)
    assert make_object("rack", 1000, "ours").digest == make_object("rack", 1000).digest
    digests = {family: make_object("rack", 1000, family).digest for family in names[:-1]}
    assert len(set(digests.values())) == len(digests)
    assert make_object("rack", 1000, "paper:hard").digest == make_object("rack", 1000, "paper:hard").digest
    assert make_object("rack", 1000, "paper:hard").name == "rack_paper-hard_1000"
    drawn = {make_object("rack", i, "wide").name.rsplit("_", 1)[0] for i in range(40)}
    assert drawn == {"rack", "rack_paper-easy", "rack_paper-medium", "rack_paper-hard", "rack_real"}
    assert families("mug") == ("ours",)
    with pytest.raises(ValueError, match="no family 'paper:easy'; known: ours"):
        make_object("mug", 0, "paper:easy")


FAMILY_MEMBERS = [(c, f) for c in CATEGORIES for f in families(c) if f not in ("ours", "wide")]


@pytest.mark.parametrize(("category", "family"), FAMILY_MEMBERS, ids=[f"{c}-{f}" for c, f in FAMILY_MEMBERS])
def test_every_family_makes_watertight_objects_with_their_keypoints(category, family):
    """Every family's instances are valid solids with the category's keypoints where a task
    needs them: a container's floor centre has free space above it (in a compartment too)."""
    for i in (1000, 1001):
        obj = make_object(category, i, family)
        assert obj.mesh.is_watertight and obj.mesh.is_volume, obj.name
        assert set(make_object(category, 1000).keypoints) - {
            k for k in make_object(category, 1000).keypoints if k.startswith("peg")
        } <= set(obj.keypoints)
        if category == "container":
            assert obj.sdf(obj.keypoints["floor_centre"][None] + [0.0, 0.0, 0.01])[0] > 0.005, obj.name
        assert len(obj.convex_parts) > 0


def test_container_and_bottle_families_cover_the_sizes_users_bring():
    """From an 8 cm pen holder to a 35 cm tote; flattened bottles and bottles with no neck."""
    widths = [make_object("container", i, f).mesh.extents[:2].max() for f in ("pen_holder", "tote") for i in range(1000, 1010)]
    assert min(widths) < 0.105 and max(widths) > 0.3
    flat = [np.divide(*sorted(make_object("bottle", i, "flat").mesh.extents[:2])) for i in range(1000, 1010)]
    assert max(flat) < 0.8, "flattened across"


def test_a_rack_without_a_base_is_known_not_to_stand():
    from rndf_sim.world import stands

    assert all(stands(make_object("rack", i)) for i in range(5))
    leaning = next(make_object("rack", i, "paper:easy") for i in range(1000, 1010) if not stands(make_object("rack", i, "paper:easy")))
    assert "peg0" in leaning.axes


def test_unknown_category_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown category 'teapot'"):
        make_object("teapot", 0)


def _messy_cup(path: Path) -> None:
    """A user's cup: open (not watertight), two parts, millimetres, +y up."""
    body = trimesh.creation.cylinder(radius=40, height=90, sections=48)
    keep = body.face_normals[:, 2] < 0.9  # drop the top cap: an open cup, not watertight
    body.update_faces(keep)
    body.remove_unreferenced_vertices()
    handle = trimesh.creation.torus(major_radius=22, minor_radius=5)
    handle.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    handle.apply_translation([45, 0, 0])
    mesh = trimesh.util.concatenate([body, handle])
    mesh.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))  # z-up -> y-up
    mesh.export(path)


def test_user_mesh_is_repaired_and_normalised(tmp_path):
    _messy_cup(tmp_path / "cup.obj")
    (tmp_path / "manifest.json").write_text(json.dumps({"cup.obj": {"up_axis": "y"}}))
    (obj,) = load_mesh_directory(tmp_path, "mug")
    assert obj.mesh.is_watertight
    ext = obj.mesh.extents
    assert ext[2] == pytest.approx(0.09, abs=0.006), "height must be along +z, in metres"
    # the yaw of a user's mesh is theirs: check the horizontal extents, body and handle included
    np.testing.assert_allclose(sorted(ext[:2]), [0.082, 0.114], atol=0.006)
    assert abs(obj.mesh.bounds[0, 2]) < 1e-9
    inside = obj.sdf(np.array([[0.0, 0.0, 0.002], [0.0, 0.0, 0.05]]))
    assert inside[1] > 0, "the open cup's cavity must stay free space"


def test_manifest_size_and_bad_files(tmp_path):
    _messy_cup(tmp_path / "cup.stl")
    obj = load_mesh_object(tmp_path / "cup.stl", "mug", up_axis="y", size_m=0.2)
    assert obj.mesh.extents.max() == pytest.approx(0.2, rel=0.05)
    with pytest.raises(ValueError, match="unsupported mesh format"):
        load_mesh_object(tmp_path / "cup.txt", "mug")
    with pytest.raises(ValueError, match="up_axis"):
        load_mesh_object(tmp_path / "cup.stl", "mug", up_axis="w")


def test_real_scanned_mug_loads_at_its_real_size():
    obj = load_mesh_object(REAL_MESHES / "mug" / "mug" / "textured.obj", "mug")
    assert obj.mesh.is_watertight
    np.testing.assert_allclose(sorted(obj.mesh.extents), sorted([0.117, 0.093, 0.081]), atol=0.006)

"""Object categories: procedural instances and users' own meshes, behind one type.

obj = make_object("mug", 1234)          # deterministic in (category, instance id)
obj.mesh                                # watertight trimesh, canonical frame (+z up, base at z=0)
obj.sdf(points)                         # signed distance in metres, negative inside
obj.keypoints["handle_centre"]          # semantic points used by tasks and checks
load_mesh_object(path, "mug")           # a user's mesh, repaired and normalised the same way
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import open3d as o3d
import trimesh

from rndf_sim.objects import _procedural

CATEGORIES: tuple[str, ...] = ("mug", "bowl", "bottle", "rack", "container")
# the exact pieces' cutting rule, part of their cache key (the mesh's digest does not change with it)
CONVEX_PARTS_VERSION = _procedural.PIECES_VERSION
# Disjoint instance-id ranges: models train on `train`, evaluation uses `test`, `heldout` is kept
# for a final check nobody tuned against.
SPLITS: dict[str, range] = {"train": range(0, 1000), "test": range(1000, 1200), "heldout": range(1200, 1400)}


@dataclass
class ObjectInstance:
    category: str
    name: str
    mesh: trimesh.Trimesh
    keypoints: dict[str, np.ndarray] = field(default_factory=dict)
    axes: dict[str, np.ndarray] = field(default_factory=dict)  # unit vectors, canonical frame
    # makes the exact convex pieces (in the canonical frame) of a category that declares them,
    # on first use; None: collisions come from a VHACD decomposition of the mesh
    make_convex_parts: Callable[[], list[trimesh.Trimesh]] | None = field(default=None, repr=False, compare=False)

    @cached_property
    def convex_parts(self) -> list[trimesh.Trimesh] | None:
        return None if self.make_convex_parts is None else self.make_convex_parts()

    @cached_property
    def _scene(self) -> o3d.t.geometry.RaycastingScene:
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(
            o3d.core.Tensor(np.asarray(self.mesh.vertices, np.float32)),
            o3d.core.Tensor(np.asarray(self.mesh.faces, np.uint32)),
        )
        return scene

    def sdf(self, points: np.ndarray) -> np.ndarray:
        """Exact signed distance to the (watertight) mesh; sign from ray parity, negative inside."""
        query = o3d.core.Tensor(np.asarray(points, np.float32).reshape(-1, 3))
        return self._scene.compute_signed_distance(query).numpy().reshape(np.shape(points)[:-1])

    @property
    def size(self) -> float:
        return float(np.linalg.norm(self.mesh.extents))

    @property
    def digest(self) -> str:
        """Identity of the geometry, used as a cache key for collision decompositions."""
        h = hashlib.sha1(np.ascontiguousarray(self.mesh.vertices, np.float32).tobytes())
        h.update(np.ascontiguousarray(self.mesh.faces, np.int64).tobytes())
        return h.hexdigest()[:16]


def _check_category(category: str) -> int:
    if category not in CATEGORIES:
        raise ValueError(f"unknown category {category!r}; known: {', '.join(CATEGORIES)}")
    return CATEGORIES.index(category)


def families(category: str) -> tuple[str, ...]:
    """The procedural families of `category`: "ours" (the default), its others, and "wide" (all mixed)."""
    others = tuple(_procedural.FAMILIES.get(category, {}))
    return ("ours", *others, "wide") if others else ("ours",)


def _family_of(index: int, instance_id: int, family: str) -> str:
    """`family`, or for "wide" the family instance `instance_id` is drawn from (all equally likely)."""
    if family != "wide":
        return family
    members = families(CATEGORIES[index])[:-1]
    return members[int(np.random.default_rng([index, int(instance_id), 20261214, 0]).integers(len(members)))]


def make_object(category: str, instance_id: int, family: str = "ours") -> ObjectInstance:
    """The procedural instance `instance_id` of `category` from `family` (same id, family: same
    object, every time; see `families`)."""
    index = _check_category(category)
    if family not in families(category):
        raise ValueError(f"family: {category} has no family {family!r}; known: {', '.join(families(category))}")
    family = _family_of(index, instance_id, family)
    if family == "ours":
        rng = np.random.default_rng([index, int(instance_id), 20261214])
        solid = _procedural.BUILDERS[category](rng)
    else:
        rng = np.random.default_rng([index, int(instance_id), 20261214, 1 + families(category).index(family)])
        solid = _procedural.FAMILIES[category][family](rng)
    bbox = np.asarray(solid.manifold.bounding_box()).reshape(2, 3)
    warp = _procedural.random_warp(rng, float(np.linalg.norm(bbox[1] - bbox[0])))
    # refine first so the warp bends flat faces instead of only moving their corners
    warped = solid.manifold.refine_to_length(0.01).warp_batch(warp)
    mesh_out = warped.to_mesh()
    mesh = trimesh.Trimesh(np.asarray(mesh_out.vert_properties)[:, :3], np.asarray(mesh_out.tri_verts), process=True)
    keypoints = {k: warp(v[None])[0] for k, v in solid.keypoints.items()}
    axes = {}
    for name, (base, tip) in solid.axes.items():
        d = warp(tip[None])[0] - warp(base[None])[0]
        axes[name] = d / np.linalg.norm(d)
    # the warp may lift the lowest vertex off z=0 by a hair: re-seat the base on the table plane
    shift = np.array([0.0, 0.0, -mesh.bounds[0, 2]])
    mesh.apply_translation(shift)
    keypoints = {k: v + shift for k, v in keypoints.items()}

    def convex_parts() -> list[trimesh.Trimesh]:
        # each piece warped as the solid was, then its hull (the warp bends it by a hair)
        warped = (np.asarray(part.refine_to_length(0.004).warp_batch(warp).to_mesh().vert_properties)[:, :3] for part in solid.convex_parts)
        return [trimesh.convex.convex_hull(points + shift) for points in warped]

    return ObjectInstance(
        category,
        f"{category}_{instance_id}" if family == "ours" else f"{category}_{family.replace(':', '-')}_{instance_id}",
        mesh,
        keypoints,
        axes,
        make_convex_parts=convex_parts if solid.convex_parts else None,
    )


from rndf_sim.objects._user_mesh import load_mesh_directory, load_mesh_object, mesh_files  # noqa: E402

__all__ = [
    "CATEGORIES",
    "CONVEX_PARTS_VERSION",
    "SPLITS",
    "ObjectInstance",
    "families",
    "load_mesh_directory",
    "load_mesh_object",
    "make_object",
    "mesh_files",
]

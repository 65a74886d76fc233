"""Users' own meshes (OBJ/STL/PLY/GLB), made into the same kind of object as procedural ones.

Real meshes are messy: open, several parts, millimetres, y-up. Each is merged into one mesh,
rotated to +z up, scaled to metres, and, when not watertight, remeshed watertight by voxelising
its surface, filling enclosed space and running marching cubes (a cup's open cavity stays open
because only fully enclosed voxels are filled). A `manifest.json` in the directory may give
per-file `up_axis` ("x"/"y"/"z", optionally with "-") and `size_m` (the real longest extent) or
`units` ("m"/"cm"/"mm").
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import trimesh
from scipy import ndimage
from skimage import measure

MESH_SUFFIXES = (".obj", ".stl", ".ply", ".glb", ".gltf", ".off")
UNIT_SCALE = {"m": 1.0, "cm": 0.01, "mm": 0.001}
REMESH_PITCH_M = 0.002


def _up_rotation(up_axis: str) -> np.ndarray:
    sign = -1.0 if up_axis.startswith("-") else 1.0
    axis = {"x": [1, 0, 0], "y": [0, 1, 0], "z": [0, 0, 1]}.get(up_axis.lstrip("+-"))
    if axis is None:
        raise ValueError(f"manifest up_axis must be x, y or z (optionally signed), got {up_axis!r}")
    up = sign * np.asarray(axis, float)
    rot = trimesh.geometry.align_vectors(up, [0, 0, 1])
    return rot


def _guess_unit_scale(extent: float) -> float:
    """Household objects are 3-50 cm: read the longest extent's magnitude as the unit."""
    if extent > 20.0:
        return 0.001
    if extent > 2.0:
        return 0.01
    return 1.0


def _watertight(mesh: trimesh.Trimesh, pitch: float) -> trimesh.Trimesh:
    mesh = mesh.copy()
    mesh.merge_vertices()
    if mesh.is_watertight and mesh.is_winding_consistent:
        trimesh.repair.fix_normals(mesh)
        return mesh
    grid = mesh.voxelized(pitch)
    shell = np.pad(grid.matrix, 2)
    filled = ndimage.binary_fill_holes(shell)
    verts, faces, _, _ = measure.marching_cubes(filled.astype(np.float32), level=0.5)
    verts = (verts - 2) * pitch
    origin = grid.transform[:3, 3]
    out = trimesh.Trimesh(verts + origin, faces[:, ::-1], process=True)
    trimesh.repair.fix_normals(out)
    # marching cubes can leave tiny disconnected specks from stray triangles: keep the main body
    parts = out.split(only_watertight=True)
    if len(parts):
        out = max(parts, key=lambda m: m.volume)
    return out


def load_mesh_object(path: str | Path, category: str, up_axis: str = "z", size_m: float | None = None, units: str | None = None):
    """Load, repair and normalise one user mesh into an ObjectInstance (base at z=0, centred in xy)."""
    from rndf_sim.objects import ObjectInstance, _check_category

    _check_category(category)
    path = Path(path)
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise ValueError(f"{path}: unsupported mesh format {path.suffix!r}; use one of {MESH_SUFFIXES}")
    loaded = trimesh.load(path, force="mesh", process=False)
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise ValueError(f"{path}: no triangles found")
    mesh = trimesh.Trimesh(loaded.vertices, loaded.faces, process=True)
    mesh.apply_transform(_up_rotation(up_axis))
    extent = float(mesh.extents.max())
    if size_m is not None:
        scale = size_m / extent
    elif units is not None:
        if units not in UNIT_SCALE:
            raise ValueError(f"manifest units must be one of {sorted(UNIT_SCALE)}, got {units!r}")
        scale = UNIT_SCALE[units]
    else:
        scale = _guess_unit_scale(extent)
    mesh.apply_scale(scale)
    mesh = _watertight(mesh, REMESH_PITCH_M)
    lo, hi = mesh.bounds
    mesh.apply_translation([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
    height = float(mesh.bounds[1, 2])
    top_ring = mesh.vertices[mesh.vertices[:, 2] > 0.97 * height]
    top_xy = top_ring[:, :2].min(0) / 2 + top_ring[:, :2].max(0) / 2
    keypoints = {"base_centre": np.zeros(3), "top_centre": np.array([top_xy[0], top_xy[1], height])}
    return ObjectInstance(
        category, path.parent.name if path.stem == "textured" else path.stem, mesh, keypoints, {"up": np.array([0.0, 0.0, 1.0])}
    )


def mesh_files(directory: str | Path) -> list[Path]:
    """Every mesh file under `directory` (recursively), in name order."""
    directory = Path(directory)
    if not directory.is_dir():
        raise ValueError(f"{directory}: not a directory")
    files = sorted(p for p in directory.rglob("*") if p.suffix.lower() in MESH_SUFFIXES)
    if not files:
        raise ValueError(f"{directory}: no meshes ({', '.join(MESH_SUFFIXES)})")
    return files


def load_mesh_directory(directory: str | Path, category: str) -> list:
    """Every mesh under `directory` (recursively), with `manifest.json` entries applied by file name."""
    files = mesh_files(directory)
    directory = Path(directory)
    manifest_path = directory / "manifest.json"
    manifest = json.loads(manifest_path.read_text()) if manifest_path.exists() else {}
    objects = []
    for f in files:
        entry = manifest.get(str(f.relative_to(directory)), manifest.get(f.name, {}))
        objects.append(load_mesh_object(f, category, entry.get("up_axis", "z"), entry.get("size_m"), entry.get("units")))
    return objects

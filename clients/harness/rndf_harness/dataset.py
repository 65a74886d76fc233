"""NDF training data: rendered partial clouds + SDF samples of posed, rescaled instances.

Each sample is one instance in a random pose (half upright with random yaw, half uniform SO(3)),
randomly scaled (isotropic and anisotropic), seen by 1-4 pinhole cameras with the world's
intrinsics from random directions around it, sometimes behind a random occluder. The cloud
keeps the pixel-density of a real render (density normalisation is the descriptor's job, the
same at training and at inference). SDF queries are half near the surface, half in the padded
box, all in the cloud's frame.

Shards are written atomically (temporary file, then rename), one job per shard, so a killed run
resumes by skipping finished shards. Workers are recycled to bound memory.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from rndf_sim.cameras import CameraIntrinsics, look_at, pixel_window, raycast_points
from rndf_sim.objects import CATEGORIES, SPLITS, ObjectInstance, families, load_mesh_directory, make_object

RAW_POINTS = 2048
SDF_QUERIES = 2048
SHARD_SIZE = 250


@dataclass(frozen=True)
class DatasetSpec:
    category: str
    samples: int
    out_dir: Path
    mesh_dir: Path | None = None
    procedural: bool = True
    split: str = "train"
    seed: int = 0
    family: str = "ours"  # the procedural family drawn from (`rndf_sim.objects.families`)

    def __post_init__(self) -> None:
        if self.category not in CATEGORIES:
            raise ValueError(f"category: unknown {self.category!r}; known: {', '.join(CATEGORIES)}")
        if self.samples <= 0:
            raise ValueError(f"samples: must be positive, got {self.samples}")
        if self.split not in SPLITS:
            raise ValueError(f"split: unknown {self.split!r}; known: {', '.join(SPLITS)}")
        if self.family not in families(self.category):
            raise ValueError(f"family: {self.category} has no family {self.family!r}; known: {', '.join(families(self.category))}")
        if not self.procedural and self.mesh_dir is None:
            raise ValueError("mesh_dir: required when procedural objects are switched off")


def _posed(obj: ObjectInstance, rng: np.random.Generator) -> tuple[trimesh.Trimesh, np.ndarray, np.ndarray]:
    """Copy of the mesh scaled and rotated about its bbox centre; returns (mesh, T, scale)."""
    scale = rng.uniform(0.85, 1.15) * rng.uniform(0.9, 1.1, 3)
    if rng.random() < 0.5:
        rot = Rotation.from_euler("z", rng.uniform(0, 2 * np.pi)).as_matrix()
    else:
        rot = Rotation.random(random_state=rng).as_matrix()
    centre = obj.mesh.bounds.mean(axis=0) * scale
    T = np.eye(4)
    T[:3, :3] = rot
    T[:3, 3] = -rot @ centre
    mesh = trimesh.Trimesh(obj.mesh.vertices * scale, obj.mesh.faces, process=False)
    mesh.apply_transform(T)
    return mesh, T, scale


def _occluder(rng: np.random.Generator, eye: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    box = trimesh.creation.box(extents=rng.uniform(0.03, 0.09, 3))
    along = rng.uniform(0.35, 0.7)
    box.apply_translation(eye * (1 - along) + rng.normal(0, radius * 0.6, 3) * along)
    return np.asarray(box.vertices), np.asarray(box.faces)


def render_cloud(
    mesh: trimesh.Trimesh, rng: np.random.Generator, n_cameras: int, occlude: bool, intrinsics=CameraIntrinsics()
) -> np.ndarray:
    radius = float(np.linalg.norm(mesh.extents) / 2)
    clouds = []
    for _ in range(n_cameras):
        azimuth, elevation = rng.uniform(0, 2 * np.pi), np.deg2rad(rng.uniform(10, 65))
        distance = rng.uniform(0.5, 1.0)
        eye = distance * np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)])
        T_world_cam = look_at(eye, rng.normal(0, 0.01, 3))
        meshes = [(np.asarray(mesh.vertices), np.asarray(mesh.faces))]
        if occlude and rng.random() < 0.5:
            meshes.append(_occluder(rng, eye, radius))
        window = pixel_window(np.zeros(3), radius, intrinsics, T_world_cam)
        clouds.append(raycast_points(meshes, intrinsics, T_world_cam, keep=0, window=window))
    return np.concatenate(clouds)


def make_sample(obj: ObjectInstance, rng: np.random.Generator) -> dict[str, np.ndarray]:
    while True:
        mesh, T, scale = _posed(obj, rng)
        cloud = render_cloud(mesh, rng, n_cameras=int(rng.integers(1, 5)), occlude=rng.random() < 0.3)
        if len(cloud) >= 64:
            break
    cloud = cloud[rng.choice(len(cloud), RAW_POINTS, replace=len(cloud) < RAW_POINTS)]
    near = mesh.sample(SDF_QUERIES // 2, seed=int(rng.integers(2**31)))
    sigma = np.where(rng.random(len(near)) < 0.5, 0.0025, 0.01)[:, None]
    near = near + rng.normal(size=near.shape) * sigma
    lo, hi = mesh.bounds[0] - 0.03, mesh.bounds[1] + 0.03
    uniform = rng.uniform(lo, hi, (SDF_QUERIES - len(near), 3))
    queries = np.concatenate([near, uniform])
    posed = ObjectInstance(obj.category, obj.name, mesh)
    keypoints = {k: (T[:3, :3] @ (v * scale) + T[:3, 3]).astype(np.float32) for k, v in obj.keypoints.items()}
    return {
        "points": cloud.astype(np.float32),
        "queries": queries.astype(np.float32),
        "sdf": posed.sdf(queries).astype(np.float32),
        "pose": T,
        "scale": scale,
        "keypoints": keypoints,
    }


def _sources(spec: DatasetSpec) -> list:
    """Instance makers to draw from: procedural train ids and/or the user's meshes."""
    sources: list = []
    if spec.procedural:
        sources += [("procedural", i) for i in SPLITS[spec.split]]
    if spec.mesh_dir is not None:
        sources += [("mesh", i) for i in range(len(_user_meshes(spec)))]
    return sources


_MESH_CACHE: dict[str, list] = {}


def _user_meshes(spec: DatasetSpec) -> list[ObjectInstance]:
    """The user's meshes, loaded and repaired once per worker process (repair is slow)."""
    key = str(spec.mesh_dir)
    if key not in _MESH_CACHE:
        _MESH_CACHE[key] = load_mesh_directory(spec.mesh_dir, spec.category)
    return _MESH_CACHE[key]


def _instance(spec: DatasetSpec, source: tuple[str, int]) -> ObjectInstance:
    kind, index = source
    if kind == "procedural":
        return make_object(spec.category, index, spec.family)
    return _user_meshes(spec)[index]


def _write_shard(args: tuple[DatasetSpec, int, int]) -> str:
    spec, shard, count = args
    path = spec.out_dir / spec.split / spec.category / f"shard_{shard:05d}.npz"
    if path.exists():
        return str(path)
    rng = np.random.default_rng([spec.seed, CATEGORIES.index(spec.category), shard, list(SPLITS).index(spec.split)])
    sources = _sources(spec)
    samples, instances = [], []
    for _ in range(count):
        source = sources[int(rng.integers(len(sources)))]
        samples.append(make_sample(_instance(spec, source), rng))
        instances.append(f"{source[0]}:{source[1]}")
    # instances differ in which keypoints they have (a rack's peg count): pad with NaN
    names = list(dict.fromkeys(k for sample in samples for k in sample["keypoints"]))
    nan = np.full(3, np.nan, np.float32)
    for sample in samples:
        sample["keypoints"] = np.stack([sample["keypoints"].get(k, nan) for k in names])
    stacked = {k: np.stack([sample[k] for sample in samples]) for k in samples[0]}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}.npz")
    np.savez(tmp, **stacked, instances=np.array(instances), keypoint_names=np.array(names))
    os.replace(tmp, path)
    return str(path)


def generate(spec: DatasetSpec, workers: int = 2) -> list[Path]:
    """Write (or finish writing) the shards of `spec`; returns their paths."""
    n_shards = -(-spec.samples // SHARD_SIZE)
    jobs = [(spec, k, min(SHARD_SIZE, spec.samples - k * SHARD_SIZE)) for k in range(n_shards)]
    folder = spec.out_dir / spec.split / spec.category
    folder.mkdir(parents=True, exist_ok=True)
    meta = {
        "samples": spec.samples,
        "seed": spec.seed,
        "mesh_dir": str(spec.mesh_dir) if spec.mesh_dir else None,
        "procedural": spec.procedural,
        "family": spec.family,
    }
    (folder / "spec.json").write_text(json.dumps(meta))
    ctx = mp.get_context("spawn")
    with ctx.Pool(workers, maxtasksperchild=2) as pool:
        paths = list(tqdm(pool.imap_unordered(_write_shard, jobs), total=len(jobs), desc=f"dataset {spec.category}", unit="shard"))
    return sorted(Path(p) for p in paths)

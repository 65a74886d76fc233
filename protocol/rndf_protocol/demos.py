"""Demonstration files: what a person (in simulation or with a real robot) records for a task.

A demo directory holds `task.json` ({"task": name, "categories": {"A": cat, "B": cat},
"frame": "world"}) and one `demo_NNN.npz` per demonstration with
  cloud_A  (N, 3) float  object A's points, metres, in `frame`
  cloud_B  (M, 3) float  object B's points in its *start* pose
  T_B      (4, 4) float  the rigid motion that took B from its start to its final pose
  keypoint (3,)   float  optional: the labelled point x_AB on A (needed on one demo)
Files are written to a temporary name and renamed, so a crash never leaves half a demo.
"""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path

import numpy as np

from rndf_protocol.errors import InvalidArgument
from rndf_protocol.messages import Demo, Pose


def save_demos(directory: str | Path, task: str, categories: dict[str, str], demos: list[Demo]) -> list[Path]:
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, demo in enumerate(demos):
        arrays = {"cloud_A": demo.cloud_A, "cloud_B": demo.cloud_B, "T_B": demo.T_B.matrix}
        if demo.keypoint is not None:
            arrays["keypoint"] = demo.keypoint
        path = directory / f"demo_{i:03d}.npz"
        tmp = directory / f".demo_{i:03d}.tmp{os.getpid()}.npz"
        np.savez(tmp, **arrays)
        os.replace(tmp, path)
        paths.append(path)
    meta = directory / "task.json"
    tmp = directory / f".task.json.tmp{os.getpid()}"
    tmp.write_text(json.dumps({"task": task, "categories": categories, "frame": "world"}, indent=1))
    os.replace(tmp, meta)
    return paths


def _cloud(name: str, arr: np.ndarray) -> np.ndarray:
    if arr.ndim != 2 or arr.shape[1] != 3 or len(arr) < 32:
        raise InvalidArgument(f"{name}: expected an (N >= 32, 3) cloud, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise InvalidArgument(f"{name}: contains NaN or infinite values")
    return arr.astype(np.float64)


def load_demos(directory: str | Path) -> tuple[str, dict[str, str], list[Demo]]:
    """-> (task name, categories, demos); InvalidArgument naming the file and field on any flaw."""
    directory = Path(directory)
    meta_path = directory / "task.json"
    if not meta_path.exists():
        raise InvalidArgument(f"{directory}: no task.json (see rndf_protocol.demos for the format)")
    try:
        meta = json.loads(meta_path.read_text())
        task, categories = meta["task"], meta["categories"]
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise InvalidArgument(f"{meta_path}: malformed ({exc})") from None
    if not isinstance(categories, dict) or sorted(categories) != ["A", "B"]:
        raise InvalidArgument(f"{meta_path}: categories must map A and B to categories")
    demos = []
    for path in sorted(directory.glob("demo_*.npz")):
        try:
            with np.load(path, allow_pickle=False) as d:
                keypoint = d["keypoint"].astype(np.float64) if "keypoint" in d else None
                demos.append(
                    Demo(
                        _cloud(f"{path.name}: cloud_A", d["cloud_A"]),
                        _cloud(f"{path.name}: cloud_B", d["cloud_B"]),
                        Pose(d["T_B"]),
                        keypoint,
                    )
                )
        except InvalidArgument as exc:
            raise InvalidArgument(f"{path.name}: {exc.message}") from None
        except (KeyError, ValueError, OSError, zipfile.BadZipFile) as exc:
            raise InvalidArgument(f"{path}: unreadable demo ({exc})") from None
    if not demos:
        raise InvalidArgument(f"{directory}: no demo_*.npz files")
    if all(d.keypoint is None for d in demos):
        raise InvalidArgument(f"{directory}: no demo has a keypoint (x_AB must be labelled on one demo)")
    return task, categories, demos

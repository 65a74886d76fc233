"""Compiled tasks: query points in the task frame and the target descriptors of A and B (A's
at the tight frame points that stage A localises, B's at the wider query points).

One `.npz` per task with a JSON header (name, categories, versions, created) and a SHA-256 of
the arrays; a file whose checksum does not match is reported and never used. Written to a
temporary file and renamed, so a crash never leaves half a task.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rndf_protocol.errors import InvalidArgument, NotFound

FORMAT = 3  # 2: the task carries its pair energy (EBM); 3: A has its own frame points


@dataclass
class CompiledTask:
    name: str
    categories: dict[str, str]
    query_points: np.ndarray  # (Q, 3) in the task frame (centred on the labelled point), for B
    frame_points: np.ndarray  # (F, 3) in the task frame, for A: stage A localises the frame with them
    target_A: np.ndarray  # (F, D)
    target_B: np.ndarray  # (Q, D)
    model_version: str
    created: float = 0.0
    demos: int = 0
    energy: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))  # flattened EBM; empty: none
    energy_hidden: int = 0
    energy_figures: dict[str, float] = field(default_factory=dict)
    # B hangs by its handle's hole on a peg of A in most demos: the solver seats its solutions
    # (`rndf_solver.pegs`), and only then looks for the hole (0.15 s of a bowl's solve otherwise)
    hangs: bool = False
    # B rests inside A in most demos (a bottle in a box), `upright`: with its main axis vertical;
    # the solver stands its solutions on A's floor (`rndf_solver.floors`)
    rests_in: bool = False
    upright: bool = False

    @property
    def version(self) -> str:
        return f"{self.name}@{self.checksum[:12]}"

    @property
    def checksum(self) -> str:
        h = hashlib.sha256()
        for arr in (self.query_points, self.frame_points, self.target_A, self.target_B, self.energy):
            h.update(np.ascontiguousarray(arr, np.float32).tobytes())
        meta = [self.name, self.categories, self.model_version, self.energy_hidden]
        # a task taught before a flag existed, or without it, keeps its sum
        flags = [name for name in ("hangs", "rests_in", "upright") if getattr(self, name)]
        h.update(json.dumps(meta + flags if flags else meta).encode())
        return h.hexdigest()


def save_task(task: CompiledTask, directory: Path) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    header = {
        "format": FORMAT,
        "name": task.name,
        "categories": task.categories,
        "model_version": task.model_version,
        "created": task.created or time.time(),
        "demos": task.demos,
        "energy_hidden": task.energy_hidden,
        "energy_figures": task.energy_figures,
        "hangs": task.hangs,
        "rests_in": task.rests_in,
        "upright": task.upright,
        "sha256": task.checksum,
    }
    buf = io.BytesIO()
    np.savez(
        buf,
        query_points=task.query_points.astype(np.float32),
        frame_points=task.frame_points.astype(np.float32),
        target_A=task.target_A.astype(np.float32),
        target_B=task.target_B.astype(np.float32),
        energy=task.energy.astype(np.float32),
        header=np.array(json.dumps(header)),
    )
    path = directory / f"{task.name}.npz"
    tmp = directory / f".{task.name}.tmp{os.getpid()}"
    tmp.write_bytes(buf.getvalue())
    os.replace(tmp, path)
    return path


def load_task(path: Path) -> CompiledTask:
    try:
        with np.load(path, allow_pickle=False) as d:
            header = json.loads(str(d["header"]))
            task = CompiledTask(
                header["name"],
                header["categories"],
                d["query_points"],
                d["frame_points"],
                d["target_A"],
                d["target_B"],
                header["model_version"],
                header["created"],
                header.get("demos", 0),
                d["energy"],
                header["energy_hidden"],
                header["energy_figures"],
                bool(header.get("hangs", False)),
                bool(header.get("rests_in", False)),
                bool(header.get("upright", False)),
            )
    except (OSError, KeyError, ValueError, zipfile.BadZipFile, json.JSONDecodeError) as exc:
        raise InvalidArgument(f"task file {path} is corrupted or not a task ({type(exc).__name__}); re-teach it") from None
    if header.get("format") != FORMAT:
        raise InvalidArgument(f"task file {path}: format {header.get('format')} is not {FORMAT}; re-teach it")
    if task.checksum != header["sha256"]:
        raise InvalidArgument(f"task file {path}: checksum mismatch (corrupted on disk); re-teach it")
    return task


class TaskRegistry:
    """Tasks found in an ordered list of directories (the user's first, then the shipped ones).
    A loaded task is kept until its file changes (reading and checking one takes 15-25 ms, a
    few per cent of a solve); a re-taught task replaces its file, so it is read again."""

    def __init__(self, directories: list[Path]) -> None:
        self.directories = directories
        self._loaded: dict[Path, tuple[tuple[int, int, int], CompiledTask]] = {}

    def paths(self) -> dict[str, Path]:
        found: dict[str, Path] = {}
        for d in reversed(self.directories):
            for p in sorted(Path(d).glob("*.npz")):
                found[p.stem] = p
        return found

    def get(self, name: str) -> CompiledTask:
        paths = self.paths()
        if name not in paths:
            raise NotFound(f"unknown task {name!r}; installed: {', '.join(sorted(paths)) or 'none'} (teach one with `rndf teach`)")
        path = paths[name]
        stat = path.stat()
        file_id = (stat.st_ino, stat.st_mtime_ns, stat.st_size)
        kept = self._loaded.get(path)
        if kept is None or kept[0] != file_id:
            kept = (file_id, load_task(path))
            self._loaded[path] = kept
        return kept[1]

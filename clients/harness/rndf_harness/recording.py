"""The episode's Rerun recording: clouds, the solved relation, grasps, poses and stage timings,
saved as an .rrd a person opens with `rerun FILE.rrd`. It joins the services' shared recording
(rndf_protocol.viz) when RNDF_RECORDING_ID names one."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import rerun as rr

from rndf_protocol.viz import APP_ID, blueprint

COLOURS = {"A": (80, 160, 255), "B": (255, 150, 60), "B_solved": (90, 220, 120)}


class EpisodeRecording:
    def __init__(self, path: Path, task: str, seed: int) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self.rec = rr.RecordingStream(APP_ID, recording_id=os.environ.get("RNDF_RECORDING_ID", f"{task}-{seed}"))
        self.rec.save(str(path), default_blueprint=blueprint())
        self.step = 0
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    def note(self, text: str) -> None:
        self.rec.log("episode/log", rr.TextLog(text))

    def stage(self, name: str, ok: bool, seconds: float, error: str = "") -> None:
        self.step += 1
        self.rec.set_time("stage", sequence=self.step)
        self.rec.log("episode/log", rr.TextLog(f"{name}: {'ok' if ok else 'FAILED'} in {seconds:.3f} s {error}"))
        self.rec.log(f"episode/seconds/{name}", rr.Scalars(seconds))

    def cloud(self, name: str, points: np.ndarray) -> None:
        self.rec.log(f"world/clouds/{name}", rr.Points3D(points, colors=COLOURS.get(name, (200, 200, 200)), radii=0.002))

    def pose(self, name: str, T: np.ndarray) -> None:
        self.rec.log(f"world/poses/{name}", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]), rr.TransformAxes3D(0.05))

    def close(self) -> None:
        self.rec.flush()

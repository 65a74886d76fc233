"""One Rerun recording shared by every service: the same application id ("rndf") and recording
id, so a viewer shows the whole system's traffic as one recording.

Switched on per process by the environment (the launcher sets it for all of them):
    RNDF_RERUN=save:DIR     each process writes DIR/<service>.rrd (open them together:
                            `rerun DIR/*.rrd` merges them, same recording id)
    RNDF_RERUN=grpc:URL     each process streams to a viewer or a gRPC server at URL
                            (`rndf up --viz` serves one and prints its URL)
    RNDF_RECORDING_ID=ID    the shared recording id (the launcher draws one per `rndf up`)

What is logged is what crosses the wire, found by walking each request and reply: every (N, 3)
array is a point cloud, every pose (4x4, or a stack of them) a frame, every dict of floats
(timings, scores) a set of scalars, under `<service>/<verb>/<request|reply>/<field>`, on a
shared wall-clock timeline. Logging never fails a request: errors are counted and dropped.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from rndf_protocol.messages import Pose

log = logging.getLogger("rndf.viz")
APP_ID = "rndf"
MAX_FRAMES = 8  # of a pose stack (localisation starts, grasps): the best few


def blueprint():
    """The layout: the 3D scene beside timings over time and the services' text log."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="/", name="scene"),
            rrb.Vertical(rrb.TimeSeriesView(origin="/", name="timings and scores"), rrb.TextLogView(origin="/", name="log")),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def recording_from_env(service: str):
    """The process's RecordingStream per RNDF_RERUN, or None when it is unset."""
    mode = os.environ.get("RNDF_RERUN", "")
    if not mode:
        return None
    try:
        import rerun as rr
    except ImportError:
        raise RuntimeError("RNDF_RERUN is set but rerun-sdk is not installed: pip install 'rndf-protocol[viz]'") from None

    kind, _, where = mode.partition(":")
    if kind not in ("save", "grpc") or (kind == "save" and not where):
        raise ValueError(f"RNDF_RERUN: expected save:DIR or grpc:URL, got {mode!r}")
    rec = rr.RecordingStream(APP_ID, recording_id=os.environ.get("RNDF_RECORDING_ID", APP_ID))
    if kind == "save":
        Path(where).mkdir(parents=True, exist_ok=True)
        rec.save(str(Path(where) / f"{service}.rrd"), default_blueprint=blueprint())
    else:
        rec.connect_grpc(where or None, default_blueprint=blueprint())
    rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    return rec


class TrafficLogger:
    """Logs each handled request and its reply into the shared recording."""

    def __init__(self, service: str, recording) -> None:
        self.service = service
        self.rec = recording
        self.lock = threading.Lock()  # the server's workers share one stream and its time cursor
        self.errors = 0

    def __call__(self, verb: str, request: Any, reply: Any, seconds: float) -> None:
        import rerun as rr

        try:
            with self.lock:
                self.rec.set_time("wall", timestamp=time.time())
                base = f"{self.service}/{verb}"
                self._walk(f"{base}/request", request)
                self._walk(f"{base}/reply", reply)
                self.rec.log(f"{base}/seconds", rr.Scalars(seconds))
                self.rec.log("log", rr.TextLog(f"{self.service}/{verb}: {type(reply).__name__} in {seconds * 1000:.0f} ms"))
        except Exception as exc:  # a picture must never cost a reply
            self.errors += 1
            log.warning("rerun logging failed", extra={"error": repr(exc)})

    def _walk(self, path: str, value: Any) -> None:
        import rerun as rr

        if isinstance(value, Pose):
            self._frame(path, value.matrix)
        elif dataclasses.is_dataclass(value):
            for f in dataclasses.fields(value):
                self._walk(f"{path}/{f.name}", getattr(value, f.name))
        elif isinstance(value, np.ndarray):
            if value.ndim == 2 and value.shape[1] == 3 and len(value) and value.dtype.kind == "f":
                self.rec.log(path, rr.Points3D(value, radii=0.002))
            elif value.shape == (4, 4):
                self._frame(path, value)
            elif value.ndim == 3 and value.shape[1:] == (4, 4):
                for k, T in enumerate(value[:MAX_FRAMES]):
                    self._frame(f"{path}/{k}", T)
        elif isinstance(value, dict):
            for key, item in value.items():
                if isinstance(item, (int, float)) and not isinstance(item, bool):
                    self.rec.log(f"{path}/{key}", rr.Scalars(float(item)))
                else:
                    self._walk(f"{path}/{key}", item)
        elif isinstance(value, list):
            for k, item in enumerate(value[:MAX_FRAMES]):
                self._walk(f"{path}/{k}", item)

    def _frame(self, path: str, T: np.ndarray) -> None:
        import rerun as rr

        self.rec.log(path, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]), rr.TransformAxes3D(0.05))

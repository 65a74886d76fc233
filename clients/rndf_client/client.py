"""RelationClient: the Python way to use rndf.

    from rndf_client import RelationClient
    with RelationClient() as client:                 # joins the Zenoh network (RNDF_ZENOH_CONNECT)
        result = client.solve("mug_on_rack", {"A": rack_points, "B": mug_points})
        result.T_B.matrix                            # 4x4: move B by this into the relation

Errors arrive typed (InvalidArgument, NotFound, Unavailable, DeadlineExceeded, ...), each after
at most the call's timeout. `AsyncRelationClient` offers the same calls as coroutines.
"""

from __future__ import annotations

import asyncio
import uuid
from collections.abc import Callable
from typing import Any

import numpy as np

from rndf_protocol import InvalidArgument, decode, keys
from rndf_protocol.messages import (
    Demo,
    PlacePose,
    Pose,
    SegmentReply,
    SequenceReply,
    SequenceRequest,
    SequenceStep,
    SolveReply,
    SolveRequest,
    TaskInfo,
    TasksReply,
    TasksRequest,
    TeachReply,
    TeachRequest,
)
from rndf_protocol.transport import SessionConfig, call, open_session


def _clouds(pcs: dict[str, np.ndarray] | SegmentReply) -> dict[str, np.ndarray]:
    clouds = pcs.clouds if isinstance(pcs, SegmentReply) else pcs
    if not isinstance(clouds, dict) or sorted(clouds) != ["A", "B"]:
        raise InvalidArgument('pcs: expected {"A": (N, 3) array, "B": (M, 3) array} or a perception reply')
    out = {}
    for role, arr in clouds.items():
        arr = np.asarray(arr, dtype=np.float64)
        if arr.ndim != 2 or arr.shape[1] != 3 or len(arr) == 0:
            raise InvalidArgument(f"pcs[{role!r}]: expected a non-empty (N, 3) array, got shape {arr.shape}")
        if not np.isfinite(arr).all():
            raise InvalidArgument(f"pcs[{role!r}]: contains NaN or infinite values")
        out[role] = arr
    return out


class PlacePoseSubscription:
    def __init__(self, subscriber: Any) -> None:
        self._subscriber = subscriber

    def close(self) -> None:
        self._subscriber.undeclare()


class RelationClient:
    def __init__(self, config: SessionConfig | None = None, timeout: float = 30.0) -> None:
        self.timeout = timeout
        self.session = open_session(config or SessionConfig.from_env())

    def __enter__(self) -> RelationClient:
        return self

    def __exit__(self, *_: Any) -> None:
        self.close()

    def close(self) -> None:
        self.session.close()

    def solve(
        self,
        task: str,
        pcs: dict[str, np.ndarray] | SegmentReply,
        grasp: np.ndarray | Pose | None = None,
        solutions: int = 3,
        timeout: float | None = None,
        place_frame: np.ndarray | Pose | None = None,
        request_id: str | None = None,
    ) -> SolveReply:
        """T_B that puts B into the task's relation with A, ranked alternatives, scores, versions.
        A task related to a fixed frame (e.g. `mug_upright`) takes `place_frame` instead of A."""
        if grasp is not None and not isinstance(grasp, Pose):
            grasp = Pose(np.asarray(grasp, dtype=np.float64))
        if place_frame is not None and not isinstance(place_frame, Pose):
            place_frame = Pose(np.asarray(place_frame, dtype=np.float64))
        req = SolveRequest(
            task, _clouds(pcs), request_id=request_id or uuid.uuid4().hex, grasp=grasp, solutions=solutions, place_frame=place_frame
        )
        return call(self.session, keys.verb("solver", "solve"), req, SolveReply, timeout or self.timeout)

    def sequence(self, steps: list[SequenceStep], clouds: dict[str, np.ndarray], timeout: float | None = None) -> SequenceReply:
        """Relations in order from the initial clouds (named objects); each object's composed transform."""
        req = SequenceRequest(steps, {k: np.asarray(v) for k, v in clouds.items()}, request_id=uuid.uuid4().hex)
        return call(self.session, keys.verb("solver", "sequence"), req, SequenceReply, timeout or 4 * self.timeout)

    def teach(self, task: str, categories: dict[str, str], demos: list[Demo], timeout: float = 900.0, energy_steps: int = 0) -> TeachReply:
        """`energy_steps`: training steps of the task's pair energy (0: the service's default)."""
        request = TeachRequest(task, categories, demos, energy_steps)
        return call(self.session, keys.verb("solver", "teach"), request, TeachReply, timeout)

    def tasks(self, timeout: float | None = None) -> list[TaskInfo]:
        return call(self.session, keys.verb("solver", "tasks"), TasksRequest(), TasksReply, timeout or self.timeout).tasks

    def subscribe_place_pose(self, callback: Callable[[PlacePose], None]) -> PlacePoseSubscription:
        """Every place pose the solver publishes; the last one is delivered at once if there is one."""

        def on_sample(sample: Any) -> None:
            try:
                callback(decode(sample.payload.to_bytes(), PlacePose))
            except InvalidArgument:
                pass  # not a place pose: ignore rather than break the subscriber

        subscription = PlacePoseSubscription(self.session.declare_subscriber(keys.PLACE_POSE, on_sample))
        for reply in self.session.get(keys.PLACE_POSE, timeout=2.0):
            if reply.ok is not None:
                on_sample(reply.ok)
        return subscription


class AsyncRelationClient:
    """The same calls as coroutines (each runs the blocking call in a worker thread)."""

    def __init__(self, config: SessionConfig | None = None, timeout: float = 30.0) -> None:
        self._client = RelationClient(config, timeout)

    async def __aenter__(self) -> AsyncRelationClient:
        return self

    async def __aexit__(self, *_: Any) -> None:
        self._client.close()

    async def solve(self, task: str, pcs: dict[str, np.ndarray] | SegmentReply, **kwargs: Any) -> SolveReply:
        return await asyncio.to_thread(self._client.solve, task, pcs, **kwargs)

    async def sequence(self, steps: list[SequenceStep], clouds: dict[str, np.ndarray], **kwargs: Any) -> SequenceReply:
        return await asyncio.to_thread(self._client.sequence, steps, clouds, **kwargs)

    async def tasks(self) -> list[TaskInfo]:
        return await asyncio.to_thread(self._client.tasks)

    async def teach(self, task: str, categories: dict[str, str], demos: list[Demo], energy_steps: int = 0) -> TeachReply:
        return await asyncio.to_thread(self._client.teach, task, categories, demos, energy_steps=energy_steps)

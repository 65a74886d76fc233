"""The solver service's compute: solve / teach / tasks over protocol messages (no Zenoh)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from rndf_protocol.errors import InvalidArgument
from rndf_protocol.messages import (
    PlacePose,
    Pose,
    SequenceReply,
    SequenceRequest,
    SolveReply,
    SolveRequest,
    TaskInfo,
    TasksReply,
    TasksRequest,
    TeachReply,
    TeachRequest,
    transform_points,
)
from rndf_solver.backend import DescriptorBackend
from rndf_solver.relational import SolveConfig, TeachConfig, solve, teach
from rndf_solver.taskfile import TaskRegistry, load_task, save_task

SHIPPED_TASKS = Path(__file__).with_name("tasks")
SHIPPED_DEMOS = Path(__file__).with_name("demos")


class SolverCore:
    def __init__(
        self,
        backend: DescriptorBackend,
        task_dir: Path,
        publish: Callable[[PlacePose], None] | None = None,
        solve_cfg: SolveConfig = SolveConfig(),
    ) -> None:
        self.backend = backend
        self.solve_cfg = solve_cfg
        self.task_dir = Path(task_dir).expanduser()
        self.registry = TaskRegistry([self.task_dir, SHIPPED_TASKS])
        self.publish = publish

    def solve(self, req: SolveRequest) -> SolveReply:
        task = self.registry.get(req.task)
        if req.solutions < 1:
            raise InvalidArgument(f"solutions: must be at least 1, got {req.solutions}")
        frame = req.place_frame.matrix if req.place_frame is not None else None
        reply = solve(task, req.clouds, self.backend.pinned(), replace(self.solve_cfg, solutions=req.solutions), frame)
        if reply.model_version != task.model_version:
            raise InvalidArgument(
                f"task {req.task!r} was taught with {task.model_version}, the descriptor service runs {reply.model_version}: re-teach it"
            )
        reply.request_id = req.request_id
        if req.grasp is not None:
            reply.place_pose = Pose(reply.T_B.matrix @ req.grasp.matrix, req.frame)
        if self.publish is not None:
            self.publish(
                PlacePose(
                    req.task, reply.T_B, req.frame, req.request_id, time.time(), reply.task_version, reply.model_version, reply.place_pose
                )
            )
        return reply

    def sequence(self, req: SequenceRequest) -> SequenceReply:
        """Each step solved on the clouds as the earlier steps left them; transforms composed."""
        if not req.steps:
            raise InvalidArgument("steps: at least one relation is needed")
        clouds = dict(req.clouds)
        moved: dict[str, np.ndarray] = {}
        replies = []
        for i, step in enumerate(req.steps):
            roles = {"B": step.B, **({"A": step.A} if step.A else {})}
            unknown = [name for name in roles.values() if name not in clouds]
            if unknown:
                raise InvalidArgument(f"steps[{i}]: no cloud named {unknown[0]!r}; clouds: {', '.join(sorted(clouds))}")
            if step.A == step.B:
                raise InvalidArgument(f"steps[{i}]: A and B must be different objects")
            sub = SolveRequest(
                step.task,
                {role: clouds[name] for role, name in roles.items()},
                req.frame,
                f"{req.request_id}/{i}",
                place_frame=step.place_frame,
            )
            reply = self.solve(sub)
            T = reply.T_B.matrix
            clouds[step.B] = transform_points(T, clouds[step.B])
            moved[step.B] = T @ moved.get(step.B, np.eye(4))
            replies.append(reply)
        return SequenceReply({name: Pose(T, req.frame) for name, T in moved.items()}, replies, req.request_id)

    def teach(self, req: TeachRequest, cfg: TeachConfig = TeachConfig()) -> TeachReply:
        if not req.task.replace("_", "").isalnum():
            raise InvalidArgument(f"task: {req.task!r} must be letters, digits and underscores")
        if req.energy_steps < 0:
            raise InvalidArgument(f"energy_steps: must be >= 0, got {req.energy_steps}")
        task = teach(req.task, req.categories, req.demos, self.backend, replace(cfg, energy_steps=req.energy_steps or cfg.energy_steps))
        save_task(task, self.task_dir)
        return TeachReply(task.name, task.version)

    def tasks(self, _: TasksRequest) -> TasksReply:
        infos = []
        for name, path in sorted(self.registry.paths().items()):
            try:
                task = load_task(path)
                infos.append(TaskInfo(name, task.version, task.categories))
            except InvalidArgument as exc:
                infos.append(TaskInfo(name, f"unusable: {exc.message}", {}))
        return TasksReply(infos)

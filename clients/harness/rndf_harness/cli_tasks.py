"""`rndf teach` (compile demos into a task) and `rndf tasks` (list installed tasks)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from rndf_harness.cli_common import add_weights_argument


def _local_core(task_dir: str, weights: str = ""):
    from rndf_descriptor.core import DescriptorCore  # a development install has it
    from rndf_solver.core import SolverCore

    return SolverCore(DescriptorCore(weights, device="cpu"), Path(task_dir))


def upright_demos(demos: list, role: str) -> list:
    """Frame-task demos from a relation's demos: the object playing `role`, in its final pose
    standing on the table, related to the frame at its footprint (cloud centre over its lowest
    point, world axes): "upright on the table" as a relation of its own."""
    import numpy as np

    from rndf_protocol.messages import Demo, Pose, transform_points

    out = []
    for d in demos:
        cloud = d.cloud_A if role == "A" else transform_points(d.T_B.matrix, d.cloud_B)
        centre = cloud.mean(0)
        out.append(Demo(np.zeros((0, 3)), cloud, Pose.identity(), np.array([centre[0], centre[1], cloud[:, 2].min()])))
    return out


def _teach(args: argparse.Namespace) -> int:
    from rndf_protocol.demos import load_demos
    from rndf_protocol.messages import TeachRequest

    name, categories, demos = load_demos(args.demos)
    if args.upright_role:  # "upright on the table", learnt from where this role stood in the demos
        categories, demos = {"B": categories[args.upright_role]}, upright_demos(demos, args.upright_role)
        name = f"{categories['B']}_upright"
    reply = _local_core(args.out, args.weights).teach(TeachRequest(args.task or name, categories, demos, args.energy_steps))
    print(json.dumps({"task": reply.task, "version": reply.version, "demos": len(demos), "out": args.out}))
    return 0


def _tasks(args: argparse.Namespace) -> int:
    from rndf_protocol.messages import TasksRequest
    from rndf_solver.core import SolverCore

    reply = SolverCore(backend=None, task_dir=Path(args.task_dir)).tasks(TasksRequest())
    rows = [{"name": t.name, "version": t.version, "categories": t.categories} for t in reply.tasks]
    print(json.dumps(rows) if args.json else "\n".join(f"{r['name']:<22} {r['version']}  {r['categories']}" for r in rows))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    from rndf_solver.core import SHIPPED_TASKS

    te = sub.add_parser("teach", help="turn a directory of demonstrations into a task")
    te.add_argument("--demos", required=True, help="a demo directory (task.json + demo_*.npz)")
    te.add_argument("--task", default=None, help="task name (default: the one in task.json)")
    te.add_argument(
        "--upright-role",
        choices=["A", "B"],
        default=None,
        help="instead, teach '<category>_upright' (on the table, at a given spot) from where this role stood in the demos",
    )
    te.add_argument("--energy-steps", type=int, default=0, help="training steps of the pair energy (0: the descriptor service's default)")
    add_weights_argument(te)
    te.add_argument("--out", default="~/.local/share/rndf/tasks", help=f"where to write it (shipped tasks: {SHIPPED_TASKS})")
    te.set_defaults(func=_teach)
    ta = sub.add_parser("tasks", help="list the installed tasks with their versions")
    ta.add_argument("--task-dir", default="~/.local/share/rndf/tasks")
    ta.add_argument("--json", action="store_true")
    ta.set_defaults(func=_tasks)

"""rndf-solver: the transport shell (its compute lands with the issue named in each verb)."""

from __future__ import annotations

from pathlib import Path

from rndf_protocol.config import load_service_config
from rndf_protocol.messages import SolveRequest, TasksRequest, TeachRequest
from rndf_protocol.transport import run_service, unimplemented
from rndf_solver import __version__
from rndf_solver.config import SolverConfig


def main(argv: list[str] | None = None) -> None:
    cfg = load_service_config(SolverConfig, "solver", Path(__file__).with_name("config.toml"), argv)
    verbs = {
        "solve": (SolveRequest, unimplemented("solver/solve", issue=5)),
        "teach": (TeachRequest, unimplemented("solver/teach", issue=5)),
        "tasks": (TasksRequest, unimplemented("solver/tasks", issue=5)),
    }
    run_service("solver", __version__, verbs, workers=cfg.workers)


if __name__ == "__main__":
    main()

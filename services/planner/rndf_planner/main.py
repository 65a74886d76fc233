"""rndf-planner: IK, collision-free planning and timing; execution lands with issue #7."""

from __future__ import annotations

from pathlib import Path

from rndf_planner import __version__
from rndf_planner.config import PlannerConfig
from rndf_planner.core import PlannerCore
from rndf_protocol.config import load_service_config
from rndf_protocol.messages import ExecuteRequest, PlanRequest
from rndf_protocol.transport import run_service, unimplemented


def main(argv: list[str] | None = None) -> None:
    cfg = load_service_config(PlannerConfig, "planner", Path(__file__).with_name("config.toml"), argv)
    verbs = {
        "plan": (PlanRequest, PlannerCore(cfg).plan),
        "execute": (ExecuteRequest, unimplemented("planner/execute", issue=7)),
    }
    run_service("planner", __version__, verbs, workers=cfg.workers)


if __name__ == "__main__":
    main()

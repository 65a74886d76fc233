"""rndf-planner: IK, collision-free planning and timing, and execution through the robot driver."""

from __future__ import annotations

from pathlib import Path

from rndf_planner import __version__
from rndf_planner.config import PlannerConfig
from rndf_planner.core import PlannerCore
from rndf_protocol import keys
from rndf_protocol.config import load_service_config
from rndf_protocol.messages import ExecuteReply, ExecuteRequest, PlanRequest
from rndf_protocol.transport import ServiceRuntime, call


def main(argv: list[str] | None = None) -> None:
    cfg = load_service_config(PlannerConfig, "planner", Path(__file__).with_name("config.toml"), argv)
    runtime = ServiceRuntime("planner", __version__, workers=cfg.workers)

    def drive(req: ExecuteRequest) -> ExecuteReply:  # the robot driver (the sim, or a real arm's bridge)
        return call(runtime.session, keys.verb("sim", "follow"), req, ExecuteReply, timeout=float(req.trajectory.times[-1]) * 4 + 30)

    core = PlannerCore(cfg, drive)
    runtime.serve("plan", PlanRequest, core.plan)
    runtime.serve("execute", ExecuteRequest, core.execute)
    runtime.run_forever()


if __name__ == "__main__":
    main()

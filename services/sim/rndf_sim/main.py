"""rndf-sim: the simulated robot + cameras, speaking the keys a real driver would."""

from __future__ import annotations

from pathlib import Path

from rndf_protocol.config import load_service_config
from rndf_protocol.messages import CaptureRequest, ExecuteRequest, JudgeRequest, ResetRequest, RobotStateRequest
from rndf_protocol.transport import run_service
from rndf_sim import __version__
from rndf_sim.config import SimConfig
from rndf_sim.core import SimCore


def main(argv: list[str] | None = None) -> None:
    cfg = load_service_config(SimConfig, "sim", Path(__file__).with_name("config.toml"), argv)
    core = SimCore()
    verbs = {
        "reset": (ResetRequest, core.reset),
        "capture": (CaptureRequest, core.capture),
        "robot_state": (RobotStateRequest, core.robot_state),
        "follow": (ExecuteRequest, core.follow),
        "judge": (JudgeRequest, core.judge),
    }
    run_service("sim", __version__, verbs, workers=cfg.workers)


if __name__ == "__main__":
    main()

"""rndf-grasp: ranked antipodal grasp proposals for object B."""

from __future__ import annotations

from pathlib import Path

from rndf_grasp import __version__
from rndf_grasp.config import GraspConfig
from rndf_grasp.core import GraspCore
from rndf_protocol.config import load_service_config
from rndf_protocol.messages import GraspRequest
from rndf_protocol.transport import run_service


def main(argv: list[str] | None = None) -> None:
    cfg = load_service_config(GraspConfig, "grasp", Path(__file__).with_name("config.toml"), argv)
    verbs = {
        "propose": (GraspRequest, GraspCore(cfg).propose),
    }
    run_service("grasp", __version__, verbs, workers=cfg.workers)


if __name__ == "__main__":
    main()

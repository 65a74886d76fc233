"""rndf-perception: fused, segmented, labelled object clouds from camera frames."""

from __future__ import annotations

from pathlib import Path

from rndf_perception import __version__
from rndf_perception.config import PerceptionConfig
from rndf_perception.core import PerceptionCore
from rndf_protocol.config import load_service_config
from rndf_protocol.messages import LocateRequest, SegmentRequest
from rndf_protocol.transport import run_service


def main(argv: list[str] | None = None) -> None:
    cfg = load_service_config(PerceptionConfig, "perception", Path(__file__).with_name("config.toml"), argv)
    core = PerceptionCore(cfg)
    verbs = {
        "segment": (SegmentRequest, core.segment),
        "locate": (LocateRequest, core.locate),
    }
    run_service("perception", __version__, verbs, workers=cfg.workers)


if __name__ == "__main__":
    main()

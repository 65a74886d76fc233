"""rndf-descriptor: NDF encode / descriptors / localize over Zenoh."""

from __future__ import annotations

from pathlib import Path

import torch

from rndf_descriptor import __version__
from rndf_descriptor.config import DescriptorConfig
from rndf_descriptor.core import DescriptorCore
from rndf_protocol.config import load_service_config
from rndf_protocol.messages import DescriptorsRequest, EncodeRequest, EnergyTrainRequest, LocalizeRequest, RefineRequest
from rndf_protocol.transport import run_service


def main(argv: list[str] | None = None) -> None:
    cfg = load_service_config(DescriptorConfig, "descriptor", Path(__file__).with_name("config.toml"), argv)
    torch.set_num_threads(cfg.threads)
    core = DescriptorCore(cfg.weights, cfg.device, cfg.min_points, latent_hypotheses=cfg.latent_hypotheses, processes=cfg.processes)
    core.wait_ready()  # the workers warmed up before the service announces itself
    verbs = {
        "encode": (EncodeRequest, core.encode),
        "descriptors": (DescriptorsRequest, core.descriptors),
        "localize": (LocalizeRequest, core.localize),
        "train_energy": (EnergyTrainRequest, core.train_energy),
        "refine": (RefineRequest, core.refine),
    }
    details = {"device": str(core.device), "categories": ",".join(core.categories)}
    run_service("descriptor", __version__, verbs, workers=cfg.workers, details=lambda: details)


if __name__ == "__main__":
    main()

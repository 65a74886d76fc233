"""Configuration of the descriptor service."""

from __future__ import annotations

from dataclasses import dataclass

from rndf_protocol.config import ServiceConfig


@dataclass(frozen=True)
class DescriptorConfig(ServiceConfig):
    device: str = "auto"  # auto | cpu | cuda
    weights: str = ""  # a .safetensors file or a folder of them, several joined by ':' (the first that names a category serves it); empty = every file shipped in rndf_descriptor/weights/
    # torch threads per request: concurrent work (a solve's two stages, the halves of a
    # refinement, the workers) fills the cores; 2 threads each oversubscribed them (docs/DESIGN.md)
    threads: int = 1
    min_points: int = 32  # fewer points than this cannot describe a shape
    # each cloud encoded whole and from this many - 1 half-subsets; a subset's latent is kept
    # only when it fits the cloud clearly better (1: the whole cloud only); docs/DESIGN.md "The NDF"
    latent_hypotheses: int = 4
    # searches and refinement parts run in this many worker processes (0: in the request's
    # thread): two stages in two threads serialise on the GIL (rndf_descriptor/processes.py)
    processes: int = 2

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.device not in ("auto", "cpu", "cuda"):
            raise ValueError(f"DescriptorConfig.device: must be auto, cpu or cuda, got {self.device!r}")
        for name in ("threads", "min_points", "latent_hypotheses"):
            if getattr(self, name) < 1:
                raise ValueError(f"DescriptorConfig.{name}: must be at least 1, got {getattr(self, name)}")
        if self.processes < 0:
            raise ValueError(f"DescriptorConfig.processes: must be >= 0, got {self.processes}")

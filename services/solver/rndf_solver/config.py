"""Configuration of the solver service."""

from __future__ import annotations

from dataclasses import dataclass

from rndf_protocol.config import ServiceConfig


@dataclass(frozen=True)
class SolverConfig(ServiceConfig):
    task_dir: str = "~/.local/share/rndf/tasks"  # taught tasks; searched before the shipped ones
    descriptor_timeout_s: float = 60.0
    # square a hang's handle hole onto the peg it is by (SolveConfig.seat_hangs); false: the
    # poses as R-NDF localised and refined them
    seat_hangs: bool = True
    # stand B on a container's floor, upright and clear of its walls (SolveConfig.stand_rests)
    stand_rests: bool = True

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.descriptor_timeout_s <= 0:
            raise ValueError(f"SolverConfig.descriptor_timeout_s: must be positive, got {self.descriptor_timeout_s}")

"""Configuration of the solver service."""

from __future__ import annotations

from dataclasses import dataclass

from rndf_protocol.config import ServiceConfig


@dataclass(frozen=True)
class SolverConfig(ServiceConfig):
    """The shared fields only, until this service's compute lands."""

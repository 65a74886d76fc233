"""Configuration of the sim service."""

from __future__ import annotations

from dataclasses import dataclass

from rndf_protocol.config import ServiceConfig


@dataclass(frozen=True)
class SimConfig(ServiceConfig):
    workers: int = 1  # one PyBullet world, touched by one thread at a time

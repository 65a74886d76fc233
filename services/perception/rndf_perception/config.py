"""Configuration of the perception service."""

from __future__ import annotations

from dataclasses import dataclass

from rndf_protocol.config import ServiceConfig


@dataclass(frozen=True)
class PerceptionConfig(ServiceConfig):
    # workspace box in the world frame (metres): above the table, in front of the robot and
    # clear of the arm in its home pose (whose hand reaches x = 0.31 m, z = 1.11 m)
    workspace_min: tuple[float, ...] = (0.32, -0.6, 0.6)
    workspace_max: tuple[float, ...] = (1.0, 0.6, 1.07)
    table_height: float = 0.625
    plane_distance: float = 0.006  # points this close to the table plane are table
    voxel: float = 0.003
    cluster_eps: float = 0.015  # DBSCAN neighbourhood
    cluster_min_points: int = 8
    min_object_points: int = 60  # smaller clusters are noise, not objects
    merge_distance: float = 0.03  # a small cluster this close to an object is part of it (a handle)
    locate_distance: float = 0.05  # `locate`: how far from where it was expected an object may be
    static_distance: float = 0.006  # `locate`: points this near the static cloud are its (two voxels)
    a_side: str = "+y"  # object A is the one on this side of the table (the demo puts A left)

    def __post_init__(self) -> None:
        super().__post_init__()
        if len(self.workspace_min) != 3 or len(self.workspace_max) != 3:
            raise ValueError("PerceptionConfig.workspace_min/workspace_max: need three numbers each")
        if any(lo >= hi for lo, hi in zip(self.workspace_min, self.workspace_max, strict=True)):
            raise ValueError("PerceptionConfig.workspace_min: must be below workspace_max on every axis")
        if self.a_side not in ("+x", "-x", "+y", "-y"):
            raise ValueError(f"PerceptionConfig.a_side: must be one of +x -x +y -y, got {self.a_side!r}")
        for name in ("plane_distance", "voxel", "cluster_eps", "merge_distance", "locate_distance", "static_distance"):
            if getattr(self, name) <= 0:
                raise ValueError(f"PerceptionConfig.{name}: must be positive, got {getattr(self, name)}")

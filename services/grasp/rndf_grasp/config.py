"""Configuration of the grasp service."""

from __future__ import annotations

from dataclasses import dataclass

from rndf_protocol.config import ServiceConfig

MAX_OPENING_M = 0.08  # the Panda hand's fingers open to 8 cm


@dataclass(frozen=True)
class GraspConfig(ServiceConfig):
    max_width: float = 0.065  # Panda fingers open to 8 cm: 7.5 mm a side (at 2.5 mm the fingertips landed on a mug wider lower down)
    min_width: float = 0.002  # thin walls (a bowl's rim) are grasped across their thickness
    # the cloud is thinned to one point per cube of the first of these, and of the next ones as
    # long as too few grasps were found: the 4 mm grid merges the two faces of a 3 mm bowl wall
    # into one (a shallow bowl had no pair on its rim), and the finer one alone, with noisier
    # normals, favoured grasps across thin walls that slipped (bowl pick and place 18 -> 14 of 20)
    voxels_m: tuple[float, ...] = (0.004, 0.0025)
    finger_depth: float = 0.03  # how deep the fingers reach past the contacts, along the approach
    # the hand opens wider than the contacts on each side by the first of these that leaves it
    # clear (a grasp's width), and the open hand is checked clear along its last approach_m
    # straight in: opened to its full 8 cm and checked only where it closes, an outer finger
    # swept a mug's handle on the way down and knocked the mug out of the grasp; 1 cm a side
    # left a shallow bowl (3 cm deep, sloped inside) no grasp from above
    clearances_m: tuple[float, ...] = (0.01, 0.005)
    approach_m: float = 0.10
    antipodal_deg: float = 15.0  # friction cone half-angle both contact normals must fall in
    samples: int = 400  # first contacts tried per request
    # approaches tried per contact pair: turned about the closing line from the one nearest
    # straight down (a mug hung by its handle needs a hand that came from the side)
    approach_tilts_deg: tuple[float, ...] = (0.0, 45.0, -45.0, 90.0, -90.0)
    # score lost per metre of gravity's lever on B about the grasp (`core._lever`): a rim grasp
    # of a mug to hang (5-6 cm) ranks below one across its body (1-2 cm)
    lever_weight: float = 10.0
    table_height: float = 0.625
    reach_m: float = 0.82  # TCP distance from the robot base the arm can reach
    # the wrist's distance from the shoulder (core.WRIST_BEHIND_TCP_M): 0.807 m at most over
    # 20000 random configurations within the Panda's joint limits; inverse kinematics near the
    # bound is found seldom
    wrist_reach_m: float = 0.80
    base: tuple[float, ...] = (0.0, 0.0, 0.625)
    seed: int = 0

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0 < self.min_width < self.max_width < MAX_OPENING_M:
            raise ValueError(f"GraspConfig.min_width, max_width: need 0 < min_width < max_width < {MAX_OPENING_M}")
        if not self.clearances_m or min(self.clearances_m) <= 0:
            raise ValueError(f"GraspConfig.clearances_m: one or more positive widths, widest first, got {self.clearances_m}")
        if not self.voxels_m or min(self.voxels_m) <= 0:
            raise ValueError(f"GraspConfig.voxels_m: one or more positive cube sizes, coarsest first, got {self.voxels_m}")
        if self.approach_m < 0:
            raise ValueError(f"GraspConfig.approach_m: must be >= 0, got {self.approach_m}")
        if not 0 < self.antipodal_deg < 90:
            raise ValueError(f"GraspConfig.antipodal_deg: must be in (0, 90), got {self.antipodal_deg}")
        if len(self.base) != 3:
            raise ValueError("GraspConfig.base: three numbers (the robot base position)")

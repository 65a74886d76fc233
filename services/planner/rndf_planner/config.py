"""Configuration of the planner service."""

from __future__ import annotations

from dataclasses import dataclass

from rndf_protocol.config import ServiceConfig


@dataclass(frozen=True)
class PlannerConfig(ServiceConfig):
    base: tuple[float, ...] = (0.0, 0.0, 0.625)  # robot base position in the world (on the table)
    table_height: float = 0.625
    speed: float = 0.4  # fraction of the Panda's velocity and acceleration limits
    # the same while holding something: swung at 2-4 rad/s, a bottle pivoted between the fingers
    carry_speed: float = 0.2
    plan_iterations: int = 8000  # RRTConnect's budget per free-space segment: counted, so load cannot change a plan
    plan_timeout_s: float = 30.0  # a guard against a hang only
    linear_step_m: float = 0.01  # IK spacing along straight tool lines
    open_width: float = 0.08
    # a held object that starts and ends level is carried within this tilt: tilted, a bottle held
    # by its neck pivoted between the fingers under its own weight and was set down askew
    carry_tilt_deg: float = 15.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if len(self.base) != 3:
            raise ValueError("PlannerConfig.base: three numbers (the robot base position)")
        if self.plan_iterations <= 0 or self.plan_timeout_s <= 0:
            raise ValueError("PlannerConfig.plan_iterations and plan_timeout_s: must be positive")
        for name in ("speed", "carry_speed"):
            if not 0 < getattr(self, name) <= 1:
                raise ValueError(f"PlannerConfig.{name}: must be in (0, 1], got {getattr(self, name)}")
        if not 0 < self.carry_tilt_deg <= 180:
            raise ValueError(f"PlannerConfig.carry_tilt_deg: must be in (0, 180], got {self.carry_tilt_deg}")

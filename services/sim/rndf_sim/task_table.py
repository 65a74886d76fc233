"""The benchmark tasks: which categories play A and B, and the labelled point on A (light: no
PyBullet import, so command-line registration stays fast)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Relation:
    name: str
    category_A: str
    category_B: str
    keypoint_A: str  # the labelled point x_AB, on A
    keypoint_B: str  # the point of B that the relation puts at x_AB (for diagnostics)
    needs_upright: bool


RELATIONS = {
    "mug_on_rack": Relation("mug_on_rack", "rack", "mug", "peg0_mid", "handle_centre", False),
    "bowl_on_mug": Relation("bowl_on_mug", "mug", "bowl", "rim_centre", "base_centre", True),
    "bottle_in_container": Relation("bottle_in_container", "container", "bottle", "floor_centre", "base_centre", True),
}


def relation(task: str) -> Relation:
    if task not in RELATIONS:
        raise ValueError(f"unknown task {task!r}; known: {', '.join(RELATIONS)}")
    return RELATIONS[task]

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
    # turns of B about the vertical through x_AB that keep the relation: an upright bowl or
    # bottle any way round; none for a mug hung on a peg, which rises 15-40 deg, so the turned
    # mug's handle meets it crosswise (judged in place: 0 of 5 turned hangs held)
    place_turns_deg: tuple[float, ...] = ()
    # B hangs on A's peg by a part symmetric across it (a handle): it may hang either way round
    # (mirrored on the peg, half a turn across it: the mug's opening faces the other side); it
    # is backed off along the peg before anything else, and the hand backs out of it along its
    # own axis after the release
    hangs_on_peg: bool = False


RELATIONS = {
    "mug_on_rack": Relation("mug_on_rack", "rack", "mug", "peg0_mid", "handle_centre", False, hangs_on_peg=True),
    "bowl_on_mug": Relation("bowl_on_mug", "mug", "bowl", "rim_centre", "base_centre", True, (90.0, 180.0, 270.0)),
    "bottle_in_container": Relation(
        "bottle_in_container", "container", "bottle", "floor_centre", "base_centre", True, (90.0, 180.0, 270.0)
    ),
}


def relation(task: str) -> Relation:
    if task not in RELATIONS:
        raise ValueError(f"unknown task {task!r}; known: {', '.join(RELATIONS)}")
    return RELATIONS[task]

"""The ground truth of whether a mug can hang on a rack at all (peg thickness against the hole),
and whether a bottle can stand in a container at all (upright in its widest compartment)."""

from __future__ import annotations

import numpy as np
import trimesh

from rndf_harness.fit import hang_fits, hole_diameter, peg_diameters, stand_fits
from rndf_sim.objects import ObjectInstance, make_object


def test_a_thick_paper_peg_does_not_fit_a_small_hole_and_a_thin_one_does():
    mug = make_object("mug", 1176)
    hole = hole_diameter(mug)
    assert 0.015 < hole < 0.025  # this mug's hole, as its handle's side view shows it: about 20 mm
    thick, thin = make_object("rack", 1090, "paper:easy"), make_object("rack", 1104, "paper:easy")
    assert peg_diameters(thick)[0] > hole > peg_diameters(thin)[0]
    assert hang_fits(thick, mug) is False
    assert hang_fits(thin, mug) is True


def test_every_peg_of_our_own_racks_is_measured_near_its_drawn_thickness():
    rack = make_object("rack", 1003)
    diameters = peg_diameters(rack)
    assert len(diameters) == sum(name.startswith("peg") for name in rack.axes)
    assert all(0.0065 < d < 0.016 for d in diameters)  # drawn 8-14 mm, warped by up to 10 %


def test_a_mesh_without_the_generators_keypoints_is_not_judged():
    mesh = trimesh.creation.annulus(0.02, 0.04, 0.08)
    user_mug = ObjectInstance("mug", "scan", mesh)
    assert hole_diameter(user_mug) is None
    assert hang_fits(make_object("rack", 1003), user_mug) is None
    assert np.isfinite(peg_diameters(make_object("rack", 1003))).all()


def test_a_bottle_fits_a_compartment_wider_than_it_and_not_one_narrower():
    """The 10 cm bottle stood on the 12 cm compartment's floor goes through a wall (in physics
    too, the judge's ideal pose fails); the 8 cm bottle in the 9.4 cm pen holder stands with
    0.8 mm to spare."""
    assert stand_fits(make_object("container", 696, "compartments"), make_object("bottle", 382)) is False
    assert stand_fits(make_object("container", 258, "pen_holder"), make_object("bottle", 567)) is True
    assert stand_fits(make_object("container", 1003), make_object("bottle", 1003)) is True


def test_a_container_mesh_without_the_generators_keypoints_is_not_judged():
    box = ObjectInstance("container", "scan", trimesh.creation.box((0.2, 0.15, 0.1)))
    assert stand_fits(box, make_object("bottle", 1003)) is None

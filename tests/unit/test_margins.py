"""The stability margin (``dmservo.studies.margins``): the boundary search and the grid, in-process."""
from __future__ import annotations

import pytest

from dmservo.studies import margins
from dmservo.studies.margins import FREE_CHOICES, FreeChoices


def test_the_nominal_point_does_not_cycle_and_the_bias_boundary_is_bracketed():
    defaults = FREE_CHOICES["defaults"]
    assert margins.cycles_at(defaults, {}, "acac") == {"step": False, "sine": False}
    b = margins.boundary(defaults, "w", "down", "acac")
    assert b["factor"] is not None and b["factor"] < b["clean"] < 1.0
    assert abs(b["factor"] - b["clean"]) <= margins.RESOLUTION * b["factor"]
    assert any(margins.cycles_at(defaults, {"w": b["factor"]}, "acac").values())
    assert not any(margins.cycles_at(defaults, {"w": b["clean"]}, "acac").values())
    assert b["distance"] == pytest.approx(1.0 - b["factor"])


def test_a_set_of_free_choices_scales_its_own_nominal_values():
    alt = FreeChoices("test", controller={"u_max": 35.0})
    assert alt.nominal("u_max") == 35.0 and alt.nominal("w") == 5.0 and alt.nominal("J_m") == 0.028
    r = margins.run_point(alt, {"u_max": 2.0, "w": 0.5}, "facac", "step")
    assert r.parameters["controller"]["u_max"] == 70.0 and r.parameters["plant"]["w"] == 2.5
    assert r.parameters["controller"]["feedforward"] is True


def test_the_grid_holds_one_cell_per_point_in_order():
    g = margins.grid(FREE_CHOICES["defaults"], controllers=("acac",), w_factors=(0.5, 1.0), j_factors=(1.0,),
                     u_factors=(1.0,))
    cells = g["cells"]["1/acac"]
    assert len(cells) == 1 and len(cells[0]) == 2
    assert cells[0][1] == []  # the nominal point
    assert "step" in cells[0][0]  # w x 0.5: the step limit-cycles (README, "Limit cycles")

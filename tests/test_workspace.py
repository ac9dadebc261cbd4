import math

import numpy as np
import pytest

from trusbot import RobotGeometry, StageGeometry
from trusbot.workspace import analyse_workspace, max_tilt_rad


def test_design_requirements_are_computed_and_cone_not_met():
    r = analyse_workspace(grid_points=41, azimuths=90)
    circle, depth, cone = (r.requirement(n) for n in ("insertion_circle", "insertion_depth", "insertion_cone"))
    assert circle["achieved_diameter_mm"] == pytest.approx(69.79, abs=5e-3) and circle["met"]
    assert depth["achieved_depth_mm"] == pytest.approx(90.0) and depth["met"]
    assert cone["achieved_apex_deg_at_center"] == pytest.approx(2 * math.degrees(math.atan(34.896 / 115)), abs=1e-3)
    assert cone["achieved_apex_deg_at_center"] == pytest.approx(33.76, abs=5e-3)
    assert not cone["met"]


def test_max_tilt_closed_form_matches_brute_force_search():
    q, beta = np.array([7.0, -4.0]), 0.7
    n = np.array([math.cos(beta), math.sin(beta)])
    tilt = float(max_tilt_rad(q, beta))
    phis = np.linspace(0, math.radians(45), 200001)
    ok = (np.hypot(*(q[:, None] + 115 * np.tan(phis) * n[:, None])) <= 34.896010329) & \
         (np.hypot(*(q[:, None] + 10 * np.tan(phis) * n[:, None])) <= 34.896010329)
    assert tilt == pytest.approx(phis[ok].max(), abs=1e-5)


def test_larger_stage_meets_the_cone_at_centre():
    big = StageGeometry(r_mm=90.0, d1_mm=42.0, d2_mm=70.0)
    r = analyse_workspace(RobotGeometry(top=big, bottom=big), grid_points=21, azimuths=60)
    cone = r.requirement("insertion_cone")
    assert cone["achieved_apex_deg_at_center"] > 50.0


def test_point_outside_vertical_reach_has_no_tilt():
    assert np.isnan(max_tilt_rad(np.array([40.0, 0.0]), 0.0))


# ------------------------------------------ any valid geometry (issue 10 item 13)
def _annulus_geometry():
    from trusbot.io.geometry_file import geometry_from_mapping
    return geometry_from_mapping({"top": {"delta_max_deg": 40.0}, "bottom": {"delta_max_deg": 40.0}})


def test_an_annulus_does_not_meet_the_insertion_circle():
    from trusbot.workspace import analyse_workspace
    rep = analyse_workspace(_annulus_geometry(), grid_points=21, azimuths=36)
    circle = rep.requirement("insertion_circle")
    assert not circle["met"] and circle["achieved_diameter_mm"] == 0.0
    assert circle["reach_inner_radius_mm"] == pytest.approx(17.019, abs=1e-3)
    assert circle["reach_outer_radius_mm"] == pytest.approx(34.896, abs=1e-3)
    cone = rep.requirement("insertion_cone")
    assert cone["achieved_apex_deg_at_center"] is None and not cone["met"]


def test_workspace_and_plan_agree_for_a_vertical_needle():
    import numpy as np

    from trusbot.errors import UnreachableError
    from trusbot.planning import plan
    from trusbot.workspace import max_tilt_rad
    g = _annulus_geometry()
    for radius in (0.0, 10.0, 17.5, 25.0, 34.0, 36.0):
        for angle in (0.3, 2.0, 4.0):
            q = radius * np.array([np.cos(angle), np.sin(angle)])
            ws = bool(np.isfinite(max_tilt_rad(q, 0.0, g)))
            try:
                plan([q[0], q[1], -200.0], geometry=g)
                planned = True
            except UnreachableError as exc:
                planned = False
                assert ("inside by" in str(exc)) == (radius < 17.0)
            assert ws == planned, (radius, angle)


def test_tilt_stops_at_the_hole():
    import numpy as np

    from trusbot.workspace import max_tilt_rad
    g = _annulus_geometry()
    # at radius 25 leaning inwards (towards the axis) the crossing reaches R_in = 17.019 at
    # the top stage (h = 115 mm) first: tan φ = (25 − 17.019) / 115
    q = np.array([25.0, 0.0])
    assert float(max_tilt_rad(q, np.pi, g)) == pytest.approx(np.arctan((25 - 17.019) / 115), abs=1e-4)
    # leaning outwards: R_out = 34.896 at the top stage
    assert float(max_tilt_rad(q, 0.0, g)) == pytest.approx(np.arctan((34.896 - 25) / 115), abs=1e-4)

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

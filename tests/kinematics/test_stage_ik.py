"""stage_ik: batch-first over points and error sets, with a reason and a residual per point."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trusbot import StageErrors, StageGeometry, UnreachableError
from trusbot.kinematics.stage_fk import stage_fk, stage_reach
from trusbot.kinematics.stage_ik import IK_REASONS, stage_ik

TOLERANCES = np.array([0.02, 0.02, 0.5, 0.3, 0.3, 0.5, 0.5])  # rad, rad, mm ... about a tolerance each


def _errors(rng, n):
    return rng.normal(0.0, 1.0, (n, 7)) * TOLERANCES


def _points(rng, n, radius=33.0):
    r = radius * np.sqrt(rng.uniform(0, 1, n))
    a = rng.uniform(-np.pi, np.pi, n)
    return np.stack([r * np.cos(a), r * np.sin(a)], axis=-1)


def test_a_batch_of_error_sets_equals_one_call_per_row():
    rng = np.random.default_rng(3)
    pts, errs = _points(rng, 200), _errors(rng, 200)
    batch = stage_ik(pts, errors=errs, strict=False)
    for p, e, q, ok in zip(pts, errs, batch.joints, batch.reachable):
        one = stage_ik(p, errors=StageErrors.from_array(e), strict=False)
        assert bool(one.reachable) == bool(ok)
        if ok:
            assert np.max(np.abs(one.joints - q)) < 1e-12


def test_a_swarm_of_error_sets_broadcasts_against_the_points():
    rng = np.random.default_rng(4)
    pts, swarm = _points(rng, 50, radius=30.0), _errors(rng, 8)
    sol = stage_ik(pts[None, :, :], errors=swarm[:, None, :], strict=False)
    assert sol.joints.shape == (8, 50, 2) and sol.reachable.shape == (8, 50)
    fk = stage_fk(sol.joints, errors=swarm[:, None, :])  # stage_fk takes swarms the same way
    assert np.nanmax(np.abs(fk - pts[None])) < 1e-9
    assert np.nanmax(sol.residual_mm) < 1e-9


@settings(max_examples=200, deadline=None)
@given(radius=st.floats(0.0, 34.0), angle=st.floats(-math.pi, math.pi),
       e=st.lists(st.floats(-1.0, 1.0), min_size=7, max_size=7),
       branch=st.sampled_from(["auto", "negative", "positive"]))
def test_every_solution_passes_the_forward_check(radius, angle, e, branch):
    x = np.asarray(e) * TOLERANCES
    p = np.array([radius * math.cos(angle) + x[5], radius * math.sin(angle) + x[6]])
    sol = stage_ik(p, errors=StageErrors.from_array(x), branch=branch, strict=False)
    if sol.reachable:
        assert float(sol.residual_mm) < 1e-9
        lo, hi = StageGeometry().delta_limits_rad
        assert lo - 1e-12 <= float(sol.delta_rad) <= hi + 1e-12
        assert sol.reason == "ok"
    else:
        assert str(sol.reason) in IK_REASONS[1:]


def test_reasons_name_why_a_point_has_no_solution():
    pts = np.array([[10.0, 5.0], [40.0, 0.0], [np.nan, 0.0], [20.0, 0.0]])
    sol = stage_ik(pts, strict=False)
    assert sol.reason.tolist() == ["ok", "beyond reach", "target not finite", "ok"]
    pos = stage_ik(pts, branch="positive", strict=False)  # ρ > 0 reaches 15.636 mm only
    assert pos.reason.tolist()[3] == "beyond reach"
    assert np.isnan(sol.residual_mm[1]) and sol.residual_mm[0] < 1e-9


def test_an_annulus_geometry_says_inside_reach_and_has_no_negative_branch():
    only_positive = StageGeometry(delta_limits_rad=(math.radians(47.0), math.radians(50.0)))
    reach = stage_reach(only_positive)
    assert reach.rho_min_mm > 0  # the ρ < 0 branch does not exist
    inside = np.array([0.5 * reach.inner_mm, 0.0])
    assert stage_ik(inside, only_positive, strict=False).reason == "inside reach"
    assert stage_ik(inside[None], only_positive, branch="negative", strict=False).reason[0] == "no such branch"
    with pytest.raises(UnreachableError, match="branch does not exist"):
        stage_ik(inside, only_positive, branch="negative")


def test_auto_without_current_falls_back_to_the_positive_branch():
    """Before, "auto" without present joints tried ρ < 0 only: a geometry whose Δ limits give
    ρ > 0 only had no reachable point at all."""
    only_positive = StageGeometry(delta_limits_rad=(math.radians(47.0), math.radians(50.0)))
    reach = stage_reach(only_positive)
    p = np.array([0.5 * (reach.inner_mm + reach.outer_mm), 3.0])
    one = stage_ik(p, only_positive)
    batch = stage_ik(np.stack([p, p]), only_positive)
    assert int(one.branch) == 1 and batch.branch.tolist() == [1, 1]
    assert np.allclose(stage_fk(one.joints, only_positive), p, atol=1e-9)


def test_the_strict_error_names_the_row_and_the_error_set_it_used():
    rng = np.random.default_rng(5)
    errs = _errors(rng, 3)
    pts = np.array([[5.0, 0.0], [5.0, 0.0], [60.0, 0.0]])
    with pytest.raises(UnreachableError, match=r"row 2\).*beyond by") as info:
        stage_ik(pts, errors=errs, stage_name="top")
    assert info.value.limit == "top reach"
    assert info.value.allowed == pytest.approx(stage_reach(errors=StageErrors.from_array(errs[2])).outer_mm)

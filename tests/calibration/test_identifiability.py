"""Observability and covariance reports of calibration/identifiability.py."""

import math

import numpy as np
import pytest

from trusbot import StageErrors, StageGeometry
from trusbot.calibration.identifiability import covariance_report, observability
from trusbot.kinematics.stage_fk import stage_jacobian_errors
from trusbot.kinematics.stage_ik import stage_ik
from trusbot.protocols import single_stage_protocol
from trusbot.tolerances import ManufacturingTolerances


def test_condition_number_and_o1_of_a_known_diagonal_jacobian():
    J = np.diag([10.0, 1.0, 0.1])
    obs = observability(J, np.ones(3), ("a", "b", "c"))
    np.testing.assert_allclose(obs.singular_values, [10.0, 1.0, 0.1])
    assert obs.condition_number == pytest.approx(100.0)
    assert obs.condition_number_unscaled == pytest.approx(100.0)
    # O1 = (σ1 σ2 σ3)^(1/3) / √n = 1 / √3
    assert obs.o1 == pytest.approx(1.0 / math.sqrt(3.0))
    assert obs.weak_combinations == [] and obs.warning() is None


def test_tolerance_scaling_equalises_columns_of_different_units():
    J = np.diag([10.0, 1.0, 0.1])
    obs = observability(J, np.array([0.1, 1.0, 10.0]), ("a", "b", "c"))
    assert obs.condition_number == pytest.approx(1.0)
    assert obs.condition_number_unscaled == pytest.approx(100.0)


def test_weak_combination_below_the_ratio_is_named_with_a_unit_vector():
    J = np.diag([10.0, 1.0, 0.1])
    obs = observability(J, np.ones(3), ("a", "b", "c"), weak_ratio=0.05)
    (weak,) = obs.weak_combinations
    assert weak["singular_value"] == pytest.approx(0.1)
    assert weak["combination"] == pytest.approx({"a": 0.0, "b": 0.0, "c": 1.0}, abs=1e-12)
    assert "+1.00·c" in obs.warning()


def test_two_equal_columns_give_their_difference_as_the_unseen_combination():
    rng = np.random.default_rng(3)
    col = rng.normal(size=(20, 1))
    J = np.hstack([col, col, rng.normal(size=(20, 1))])
    obs = observability(J, np.ones(3), ("a", "b", "c"))
    assert obs.condition_number > 1e12
    (weak,) = obs.weak_combinations
    w = weak["combination"]
    assert abs(w["a"]) == pytest.approx(1 / math.sqrt(2)) and w["a"] == pytest.approx(-w["b"])
    assert w["c"] == pytest.approx(0.0, abs=1e-9)


def test_radial_protocol_weak_combination_is_dtheta2_minus_dtheta1_with_the_lengths():
    g = StageGeometry()
    joints = stage_ik(single_stage_protocol().points, g, branch="negative").joints
    obs = observability(stage_jacobian_errors(joints, g), ManufacturingTolerances().stage_sd(),
                        StageErrors.NAMES)
    (weak,) = obs.weak_combinations  # one singular value below 10⁻³ of the largest
    w = weak["combination"]
    # δθ1 and δθ2 enter only as δθ2 − δθ1 (equal and opposite weights) ...
    assert w["dtheta1"] == pytest.approx(-w["dtheta2"]) and abs(w["dtheta1"]) > 0.1
    # ... traded against the three lengths, which all take part ...
    assert all(abs(w[n]) > 0.1 for n in ("dr", "dd1", "dd2"))
    # ... while the centre offset is fully seen
    assert abs(w["dx"]) < 1e-9 and abs(w["dy"]) < 1e-9
    warning = obs.warning()
    assert all(n in warning for n in ("dtheta1", "dtheta2", "dr", "dd1", "dd2"))
    assert "dx" not in warning and "dy" not in warning


def test_covariance_report_gives_sd_and_correlation_of_a_known_matrix():
    cov = np.array([[4.0, -1.2, 0.0], [-1.2, 1.0, 0.0], [0.0, 0.0, 0.0]])
    rep = covariance_report(cov, ("a", "b", "c"))
    assert rep.std == {"a": 2.0, "b": 1.0, "c": 0.0}
    assert rep.correlation[0][1] == pytest.approx(-0.6) and rep.correlation[1][0] == pytest.approx(-0.6)
    assert rep.correlation[0][0] == pytest.approx(1.0)
    # a parameter with zero deviation correlates with nothing (0, not NaN)
    assert rep.correlation[2] == [0.0, 0.0, 0.0]
    assert rep.to_dict()["std"]["a"] == 2.0


def test_describe_names_singular_values_condition_numbers_and_o1():
    import numpy as np

    from trusbot.calibration.identifiability import observability
    J = np.array([[1.0, 0.0], [0.0, 0.01], [0.0, 0.0]])
    obs = observability(J, np.ones(2), ("a", "b"))
    line = obs.describe("two parameters")
    assert line.startswith("observability of two parameters")
    assert "singular values [1, 0.01]" in line and "condition number 100" in line

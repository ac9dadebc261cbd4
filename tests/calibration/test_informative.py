
import numpy as np
import pytest

from trusbot.calibration import (PAPER_TABLE1, collinearity_index, groups_by_magnitude,
                                 informative_values)
from trusbot.kinematics import stage_fk


@pytest.fixture(scope="module")
def iv():
    return informative_values()


def test_table1_maxima_reproduced(iv):
    expected = {"dtheta1": 269.8, "dtheta2": 269.8, "dd1": 9.10, "dr": 4.87, "dd2": 1.63, "dx": 1.0, "dy": 1.0}
    for name, value in expected.items():
        assert iv.maximum[name] == pytest.approx(value, abs=0.05 if value > 100 else 0.005)
        if value < 100:  # the paper prints one decimal
            assert round(iv.maximum[name], 1) == PAPER_TABLE1[name]
        else:  # 269.8 against the paper's 269.1: 0.26 % apart (DESIGN.md §5)
            assert iv.maximum[name] == pytest.approx(PAPER_TABLE1[name], rel=3e-3)


def test_groups_are_derived_from_magnitudes_as_in_paper(iv):
    assert iv.groups == [("dtheta1", "dtheta2"), ("dd1", "dr"), ("dd2", "dx", "dy")]


def test_groups_follow_values_not_names():
    assert groups_by_magnitude({"x": 1.2, "y": 80.0, "z": 110.0}) == [("z", "y"), ("x",)]


def test_informative_value_is_finite_difference_of_fk_at_zero():
    q = np.radians([40.0, 80.0])
    iv = informative_values(step_deg=10.0)
    i, j = np.argmin(np.abs(iv.theta1_rad - q[0])), np.argmin(np.abs(iv.delta_rad - (q[1] - q[0])))
    h = 1e-6
    x = np.zeros(7)
    x[3] = h
    fd = (stage_fk(q, errors=x) - stage_fk(q, errors=-x)) / (2 * h)
    np.testing.assert_allclose(iv.components[i, j, :, 3], fd, rtol=1e-6)


def test_collinearity_shows_that_large_values_are_not_identifiable(iv):
    # dr has a middling informative value but is the least identifiable parameter
    assert iv.collinearity["dr"] > iv.collinearity["dtheta1"] > iv.collinearity["dd2"] > 10
    assert iv.collinearity["dx"] == pytest.approx(1.0, abs=1e-3)
    # tolerance scaling reorders the ranking: a 1.5-mm d1 error moves the end more than a 0.02-rad home error
    assert iv.tolerance_scaled["dd1"] > iv.tolerance_scaled["dtheta1"]


def test_collinearity_index_of_orthogonal_and_collinear_columns():
    assert collinearity_index(np.eye(3)).tolist() == pytest.approx([1.0, 1.0, 1.0])
    S = np.array([[1.0, 1.0], [0.0, 1e-3]])
    assert collinearity_index(S)[0] > 500

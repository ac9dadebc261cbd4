"""The calibrated needle driver (kinematics/needle.py) against closed forms and finite differences."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trusbot.errors import ConfigError
from trusbot.kinematics import insertion_for_target, needle_direction, needle_frame, needle_tip, needle_tip_jacobian
from trusbot.params import NeedleErrors

SD = np.array([2.0, 0.005, 0.005, 0.005, 0.5, 0.5])  # the tolerances' order of magnitude


def _lines(rng, n):
    """Guide lines as the positioner holds them: T1 near z = −25, T2 near z = −130, tilt < 25°."""
    t1 = np.column_stack([rng.uniform(-30, 30, (n, 2)), np.full(n, -25.0)])
    t2 = np.column_stack([rng.uniform(-30, 30, (n, 2)), np.full(n, -130.0)])
    return t1, t2


def test_zero_errors_give_the_design_tip_exactly():
    rng = np.random.default_rng(0)
    t1, t2 = _lines(rng, 20)
    s, phi = rng.uniform(0, 100, 20), rng.uniform(-3, 3, 20)
    u = (t2 - t1) / np.linalg.norm(t2 - t1, axis=1, keepdims=True)
    assert np.allclose(needle_tip(t1, t2, s, phi, NeedleErrors()), t2 + u * s[:, None], atol=1e-12)
    assert np.array_equal(needle_tip(t1, t2, s, phi), t2 + u * s[:, None])


@given(st.integers(0, 2**32 - 1))
@settings(max_examples=30, deadline=None)
def test_needle_frame_is_orthonormal_and_right_handed(seed):
    t1, t2 = _lines(np.random.default_rng(seed), 8)
    u = (t2 - t1) / np.linalg.norm(t2 - t1, axis=1, keepdims=True)
    n_a, n_b = needle_frame(u)
    frame = np.stack([n_a, n_b, -u], axis=-1)  # (n_a, n_b, −u) = (≈x, ≈y, ≈z)
    assert np.allclose(np.swapaxes(frame, -1, -2) @ frame, np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(frame), 1.0)


def test_eccentricity_turns_with_the_needle_about_its_axis():
    # half a turn puts the tip on the other side of the axis: tip(φ) + tip(φ + π) = 2 · (on-axis point)
    t1, t2 = np.array([3.0, -4.0, -25.0]), np.array([8.0, 2.0, -130.0])
    e = NeedleErrors(ds0=0.7, dscale=0.002, dtilt_a=0.003, ecc_a=0.4, ecc_b=-0.3)
    on_axis = needle_tip(t1, t2, 55.0, 0.0, NeedleErrors(ds0=0.7, dscale=0.002, dtilt_a=0.003))
    for phi in (0.0, 0.4, 2.0):
        a, b = needle_tip(t1, t2, 55.0, phi, e), needle_tip(t1, t2, 55.0, phi + np.pi, e)
        assert np.allclose(a + b, 2 * on_axis, atol=1e-12)
        assert np.linalg.norm(a - on_axis) == pytest.approx(0.5, abs=1e-12)  # |(0.4, −0.3)|


def test_tilt_turns_the_path_by_its_angle():
    t1, t2 = np.array([0.0, 0.0, -25.0]), np.array([0.0, 0.0, -130.0])
    d = needle_direction((t2 - t1) / 105.0, NeedleErrors(dtilt_a=0.01))
    assert np.degrees(np.arccos(-d[2])) == pytest.approx(np.degrees(np.arctan(0.01)), abs=1e-12)
    assert d[0] > 0 and d[1] == 0.0  # towards n_a = +x for a vertical needle


@given(st.integers(0, 2**32 - 1))
@settings(max_examples=25, deadline=None)
def test_jacobian_matches_central_differences(seed):
    rng = np.random.default_rng(seed)
    t1, t2 = _lines(rng, 6)
    s, phi = rng.uniform(0, 100, 6), rng.uniform(-np.pi, np.pi, 6)
    e = rng.normal(0, SD, (6, 6))
    J = needle_tip_jacobian(t1, t2, s, phi, e)
    h = np.full(6, 1e-6)
    numeric = np.stack([(needle_tip(t1, t2, s, phi, e + h[k] * np.eye(6)[k])
                         - needle_tip(t1, t2, s, phi, e - h[k] * np.eye(6)[k])) / (2 * h[k]) for k in range(6)], -1)
    assert np.allclose(J, numeric, rtol=1e-6, atol=1e-6)


def test_a_swarm_of_error_vectors_is_one_call():
    rng = np.random.default_rng(3)
    t1, t2 = _lines(rng, 5)
    s, phi = rng.uniform(0, 100, 5), rng.uniform(-3, 3, 5)
    swarm = rng.normal(0, SD, (4, 1, 6))
    batch = needle_tip(t1, t2, s, phi, swarm)
    assert batch.shape == (4, 5, 3)
    for p in range(4):
        assert np.allclose(batch[p], needle_tip(t1, t2, s, phi, NeedleErrors.from_array(swarm[p, 0])), atol=1e-12)


def test_insertion_for_target_inverts_the_tip():
    rng = np.random.default_rng(4)
    t1, t2 = _lines(rng, 10)
    s, phi = rng.uniform(0, 100, 10), rng.uniform(-3, 3, 10)
    e = rng.normal(0, SD, 6)
    ins, miss = insertion_for_target(t1, t2, needle_tip(t1, t2, s, phi, e), phi, e)
    assert np.allclose(ins, s, atol=1e-9) and np.allclose(miss, 0.0, atol=1e-9)


def test_an_error_array_of_the_wrong_length_is_refused():
    with pytest.raises(ConfigError, match="last axis of 6"):
        needle_tip(np.zeros(3), np.array([0, 0, -100.0]), 1.0, 0.0, np.zeros(5))

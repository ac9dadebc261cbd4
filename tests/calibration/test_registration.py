"""Image-to-base registration: closed-form fit, FRE/TRE against Monte Carlo, fiducial checks."""

import re
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trusbot.calibration.registration import (RegistrationError, invert_transform,
                                              predicted_tre_mm, register, rigid_fit,
                                              transform_points, tre_covariance)
from trusbot.twin.imaging import rotation_from_rotvec


def _transform(rotvec, t):
    T = np.eye(4)
    T[:3, :3] = rotation_from_rotvec(rotvec)
    T[:3, 3] = t
    return T


@settings(max_examples=40, deadline=None)
@given(rotvec=st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3),
       t=st.lists(st.floats(-500.0, 500.0), min_size=3, max_size=3),
       seed=st.integers(0, 2**16), n=st.integers(3, 12))
def test_rigid_fit_recovers_a_known_transform(rotvec, t, seed, n):
    rng = np.random.default_rng(seed)
    image = rng.uniform(-40.0, 40.0, (n, 3))
    T = _transform(rotvec, t)
    fit = rigid_fit(image, transform_points(T, image))
    assert np.allclose(fit, T, atol=1e-8)
    assert np.isclose(np.linalg.det(fit[:3, :3]), 1.0)


def test_reflection_is_fixed_for_planar_fiducials():
    # coplanar points through a mirror: the SVD's unconstrained optimum is a reflection
    rng = np.random.default_rng(3)
    image = np.column_stack([rng.uniform(-30, 30, (6, 2)), np.zeros(6)])
    base = image * [1.0, 1.0, -1.0] + rng.normal(0, 0.5, (6, 3))
    R = rigid_fit(image, base)[:3, :3]
    assert np.isclose(np.linalg.det(R), 1.0)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)


def test_inverse_is_image_from_base():
    T = _transform([0.1, -0.2, 0.3], [5.0, -3.0, 100.0])
    assert np.allclose(invert_transform(T) @ T, np.eye(4), atol=1e-12)


def _fre_and_tre_against_monte_carlo(trials: int, rtol_tre: float, rtol_moments: float) -> None:
    rng = np.random.default_rng(1)
    T = _transform([0.1, -0.2, 0.3], [5.0, -3.0, 100.0])
    F = rng.uniform(-30, 30, (8, 3))
    base = transform_points(T, F)
    targets = np.array([[0.0, 0, 0], [40, 0, 0], [0, 60, 20]])
    sigma = 0.5
    sq_err, fre2, sig2 = np.zeros(3), 0.0, 0.0
    for _ in range(trials):
        reg = register(F + rng.normal(0, sigma, F.shape), base)
        sq_err += np.sum((transform_points(reg.base_from_image, targets)
                          - transform_points(T, targets)) ** 2, axis=-1)
        fre2 += reg.fre_mm**2
        sig2 += reg.sigma_mm**2
    tre_mc = np.sqrt(sq_err / trials)
    predicted = predicted_tre_mm(transform_points(T, targets), base, math.sqrt(3) * sigma)
    assert np.allclose(tre_mc, predicted, rtol=rtol_tre)
    assert fre2 / trials == pytest.approx((1 - 2 / 8) * 3 * sigma**2, rel=rtol_moments)  # E FRE² = (1 − 2/N) FLE²
    assert sig2 / trials == pytest.approx(sigma**2, rel=rtol_moments)  # σ̂² unbiased


def test_fre_and_tre_agree_with_a_short_monte_carlo():
    # 300 trials: the TRE's Monte Carlo sd is about 2.5 %, the moments' about 3 %; tolerances ~4 sd
    _fre_and_tre_against_monte_carlo(300, rtol_tre=0.10, rtol_moments=0.12)


@pytest.mark.slow
def test_fre_and_tre_agree_with_monte_carlo():
    _fre_and_tre_against_monte_carlo(3000, rtol_tre=0.06, rtol_moments=0.05)


def test_tre_covariance_trace_is_fitzpatricks_formula():
    rng = np.random.default_rng(2)
    F = rng.normal(0, [30, 20, 10], (9, 3))
    target = np.array([25.0, -10.0, 40.0])
    c = F.mean(axis=0)
    w, V = np.linalg.eigh(np.cov((F - c).T, bias=True))
    # principal axes k: f_k² = mean squared distance of fiducials from axis k, d_k the target's
    Fk, tk = (F - c) @ V, (target - c) @ V
    f2 = np.array([np.mean(np.sum(np.delete(Fk, k, 1) ** 2, 1)) for k in range(3)])
    d2 = np.array([np.sum(np.delete(tk, k) ** 2) for k in range(3)])
    fle = 0.7
    expected = fle**2 / 9 * (1 + np.sum(d2 / f2) / 3)
    assert np.trace(tre_covariance(target, F, fle / math.sqrt(3))) == pytest.approx(expected, rel=1e-10)
    # batch shapes
    assert tre_covariance(np.zeros((4, 2, 3)), F, 1.0).shape == (4, 2, 3, 3)


@pytest.mark.parametrize("fle", [None, math.sqrt(3) * 0.3])
def test_bad_fiducial_is_named_by_its_line(fle):
    rng = np.random.default_rng(5)
    T = _transform([0.02, 0.01, -0.03], [1.0, -45.0, -150.0])
    F = rng.uniform(-25, 25, (10, 3))
    image = F + rng.normal(0, 0.3, F.shape)
    image[4] += [3.0, -2.0, 2.0]
    lines = np.arange(2, 12)
    reg = register(image, transform_points(T, F), fle_mm=fle, lines=lines)
    assert [c.line for c in reg.outliers] == [6]
    assert "line 6" in reg.warning()
    assert reg.to_dict()["outlier_lines"] == [6]


def test_good_fiducials_pass():
    rng = np.random.default_rng(6)
    F = rng.uniform(-25, 25, (10, 3))
    reg = register(F + rng.normal(0, 0.3, F.shape), F)
    assert reg.outliers == () and reg.warning() is None
    assert len(reg.checks) == 10


def test_invalid_fiducials_are_refused():
    with pytest.raises(RegistrationError, match="at least 3"):
        rigid_fit(np.zeros((2, 3)), np.zeros((2, 3)))
    line = np.outer(np.arange(5.0), [1.0, 2.0, 3.0])
    with pytest.raises(RegistrationError, match="collinear in the image frame"):
        register(line, line)
    with pytest.raises(RegistrationError, match="same shape"):
        rigid_fit(np.zeros((4, 3)), np.zeros((5, 3)))
    with pytest.raises(RegistrationError, match="finite"):
        rigid_fit(np.full((4, 3), np.nan), np.zeros((4, 3)))
    F = np.random.default_rng(0).normal(size=(5, 3))
    with pytest.raises(RegistrationError, match="FLE"):
        register(F, F, fle_mm=-1.0)
    with pytest.raises(RegistrationError, match="alpha"):
        register(F, F, alpha=2.0)


def _anisotropic_tre_against_monte_carlo(trials: int, atol: float) -> None:
    rng = np.random.default_rng(8)
    F = rng.uniform(-20, 20, (10, 3))
    targets = np.array([[0.0, 0, 0], [30, -10, 25]])
    iso = tre_covariance(targets, F, 0.4)
    assert np.allclose(tre_covariance(targets, F, fle_covariance_mm2=0.16 * np.eye(3)), iso)
    Sig = np.diag([1.0, 0.8, 0.05])
    L = np.linalg.cholesky(Sig)
    errs = []
    for _ in range(trials):
        reg = register(F, F + rng.normal(size=F.shape) @ L.T, fle_mm=1.0)
        errs.append(reg.to_base(targets) - targets)
    errs = np.array(errs)
    mc = np.einsum("tki,tkj->kij", errs, errs) / len(errs)
    predicted = tre_covariance(targets, F, fle_covariance_mm2=Sig)
    assert np.allclose(mc, predicted, atol=atol * np.abs(predicted).max())


def test_anisotropic_tre_agrees_with_a_short_monte_carlo_and_reduces_to_isotropic():
    # 300 trials: a covariance entry's Monte Carlo sd is about sqrt(2/300) = 8 % of the largest
    _anisotropic_tre_against_monte_carlo(300, atol=0.25)


@pytest.mark.slow
def test_anisotropic_tre_agrees_with_monte_carlo_and_reduces_to_isotropic():
    _anisotropic_tre_against_monte_carlo(3000, atol=0.08)



# ------------------------------------------------------------------ an anisotropic image (TRUS)
TRUS_SIGMA = np.array([0.15, 0.15, 0.6])  # σ along the image's x, y and its elevation z, mm


def _trus_sets(n_sets, n=10, seed=11):
    """Fiducial sets seen by an image whose z is four times worse than x, y, each turned at random."""
    rng = np.random.default_rng(seed)
    for _ in range(n_sets):
        F = rng.uniform(-25, 25, (n, 3)) + [0.0, 0.0, -180.0]
        T = _transform(rng.uniform(-np.pi, np.pi, 3), rng.normal(0, 30, 3))
        image = transform_points(invert_transform(T), F)
        yield image + rng.normal(0.0, 1.0, image.shape) * TRUS_SIGMA, F


@pytest.mark.parametrize("fle", [None, TRUS_SIGMA])
def test_outlier_test_holds_its_false_alarm_rate_under_trus_anisotropy(fle):
    """No outlier in any set: at α = 1 % at most 2 % of the sets may raise an alarm (an
    isotropic σ raised it in 14 % of them: the elevation axis's scatter read as outliers)."""
    alarms = [bool(register(image, F, fle_mm=fle).outliers) for image, F in _trus_sets(150)]
    assert np.mean(alarms) <= 0.02


def test_image_sigma_per_axis_is_estimated_without_bias():
    """Against the truth the sets were drawn with: the mean estimated σ² per image axis."""
    from trusbot.calibration.registration import _axis_variances
    v = []
    for image, F in _trus_sets(600, seed=12):
        T = rigid_fit(image, F)
        v.append(_axis_variances(image, (transform_points(T, image) - F) @ T[:3, :3]))
    np.testing.assert_allclose(np.mean(v, axis=0), TRUS_SIGMA**2, rtol=0.12)
    reg = register(*next(_trus_sets(1)))
    assert reg.sigma_source == "estimated (per image axis)" and reg.dof == 8
    assert reg.fle_mm == pytest.approx(math.sqrt(np.sum(reg.image_sigma_axes_mm**2)))


def test_a_given_anisotropic_fle_shapes_the_tre_and_names_the_outlier():
    image, F = next(_trus_sets(1, seed=13))
    reg = register(image, F, fle_mm=TRUS_SIGMA)
    R = reg.base_from_image[:3, :3]
    np.testing.assert_allclose(reg.fle_covariance_mm2[0], R @ np.diag(TRUS_SIGMA**2) @ R.T, atol=1e-12)
    assert reg.sigma_source == "given (per image axis)" and math.isinf(reg.dof)
    bad = image.copy()
    bad[3] += [1.5, 0.0, 0.0]  # 10 σ along the image's x, only 2.5 σ of its z
    assert [c.index for c in register(bad, F, fle_mm=TRUS_SIGMA).outliers] == [3]
    assert "(0.150, 0.150, 0.600) mm along the image's x, y, z" in register(bad, F, fle_mm=TRUS_SIGMA).warning()
    with pytest.raises(RegistrationError, match="one positive number of mm"):
        register(image, F, fle_mm=[0.1, 0.2])


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf, 1e154, -3e300])
@pytest.mark.parametrize("frame", ["image", "base"])
def test_a_corrupt_fiducial_is_refused_naming_its_row(bad, frame):
    # 1e154 used to pass the finiteness check and overflow in the checks (a bare ValueError)
    F = np.random.default_rng(3).uniform(-25, 25, (6, 3))
    P, Q = F.copy(), F + 0.1
    (P if frame == "image" else Q)[4, 2] = bad
    with pytest.raises(RegistrationError, match=rf"fiducial 5 \(line 9\): its {frame} z = {re.escape(str(bad))} mm "
                                               r"is not a finite coordinate.*1 such"):
        register(P, Q, lines=np.arange(5, 11))
    with pytest.raises(RegistrationError, match=rf"fiducial 5: its {frame} z"):
        rigid_fit(P, Q)

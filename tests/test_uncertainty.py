"""The per-target error budget: analytic Jacobians, sources, ellipsoid."""

import dataclasses
import math

import numpy as np
import pytest
from scipy import stats

from trusbot.calibration import ManufacturingTolerances, calibrate_assembly, calibrate_stage
from trusbot.calibration.two_step import calibration_from_results
from trusbot.errors import ConfigError
from trusbot.io import read_calibration, write_calibration
from trusbot.kinematics import robot_fk
from trusbot.params import AssemblyErrors, Calibration, StageErrors
from trusbot.planning import plan
from trusbot.uncertainty import (ErrorSources, ellipsoid, mahalanobis2, sources_from_calibration,
                                 tip_error_budget, tip_jacobians)

CAL = Calibration.paper_table5()


def _tip(q, cal):
    return robot_fk(q, calibration=cal).needle_tip_mm


def _joints():
    return plan([6.0, -4.0, -200.0], entry=[2.0, 1.0, -140.0], calibration=CAL).joints


def test_tip_jacobians_match_finite_differences():
    q = _joints()
    J = tip_jacobians(q, calibration=CAL)
    h = 1e-6
    for part, kind in (("top", StageErrors), ("bottom", StageErrors), ("assembly", AssemblyErrors)):
        base = (CAL.stage(part) if part != "assembly" else CAL.assembly).as_array()
        cols = []
        for i in range(base.size):
            step = np.zeros(base.size)
            step[i] = h
            plus, minus = (kind.from_array(base + s) for s in (step, -step))
            cp = CAL.with_stage(part, plus) if part != "assembly" else dataclasses.replace(CAL, assembly=plus)
            cm = CAL.with_stage(part, minus) if part != "assembly" else dataclasses.replace(CAL, assembly=minus)
            cols.append((_tip(q, cp) - _tip(q, cm)) / (2 * h))
        assert np.allclose(J.part(part), np.stack(cols, -1), rtol=1e-6, atol=1e-6), part
    cols = []
    for i in range(8):
        step = np.zeros(8)
        step[i] = h
        cols.append((_tip(q + step, CAL) - _tip(q - step, CAL)) / (2 * h))
    assert np.allclose(J.joints, np.stack(cols, -1), rtol=1e-6, atol=1e-6)


def test_tip_jacobians_broadcast_over_batches():
    q = _joints()
    for shape in [(), (1,), (5,), (3, 1)]:
        Q = np.broadcast_to(q, shape + (8,))
        J = tip_jacobians(Q, calibration=CAL)
        assert J.top.shape == shape + (3, 7) and J.joints.shape == shape + (3, 8)
        assert np.allclose(J.top, tip_jacobians(q, calibration=CAL).top)


def test_ellipsoid_of_an_isotropic_covariance():
    semi, axes = ellipsoid(np.diag([4.0, 1.0, 0.25]))
    k = math.sqrt(stats.chi2.ppf(0.95, 3))
    assert np.allclose(semi, k * np.array([2.0, 1.0, 0.5]))
    assert np.allclose(np.abs(axes[:, 0]), [1, 0, 0])
    assert mahalanobis2(np.array([2.0, 0, 0]), np.diag([4.0, 1.0, 0.25])) == pytest.approx(1.0)


def test_sources_say_what_was_assumed():
    s = sources_from_calibration(Calibration())
    assert any("manufacturing tolerances" in a for a in s.assumptions)
    assert any("registration" in a for a in s.assumptions)
    assert np.allclose(np.diag(s.parameter_covariance["top"]), ManufacturingTolerances().stage_sd() ** 2)
    bad = dataclasses.replace(CAL, meta={"covariance": {"top": [[1.0, 2.0], [2.0, 1.0]]}})
    with pytest.raises(ConfigError, match="7x7"):
        sources_from_calibration(bad)
    asym = np.eye(7)
    asym[0, 1] = 0.5
    with pytest.raises(ConfigError, match="not symmetric"):
        sources_from_calibration(dataclasses.replace(CAL, meta={"covariance": {"top": asym.tolist()}}))
    neg = -np.eye(7)
    with pytest.raises(ConfigError, match="positive semi-definite"):
        sources_from_calibration(dataclasses.replace(CAL, meta={"covariance": {"top": neg.tolist()}}))
    with pytest.raises(ConfigError, match="confidence"):
        tip_error_budget(_joints(), s, confidence=1.5)


def test_map_calibration_file_carries_its_covariance(ideal, tmp_path):
    rt = calibrate_stage(ideal.top, "map")
    rb = calibrate_stage(ideal.bottom, "map")
    ra = calibrate_assembly(ideal.assembly, calibration_from_results(rt, rb), "map")
    cal = calibration_from_results(rt, rb, ra)
    write_calibration(tmp_path / "c.json", cal)
    back = read_calibration(tmp_path / "c.json")
    s = sources_from_calibration(back)
    assert not any(a.startswith(("top", "bottom", "assembly")) for a in s.assumptions)
    assert np.allclose(s.parameter_covariance["top"], np.asarray(rt.covariance))
    assert s.pose_sigma_mm["bottom"] == pytest.approx(rb.residual_sigma_mm)
    sd = np.sqrt(np.diag(s.parameter_covariance["assembly"]))
    assert np.allclose(sd, [ra.std[n] for n in AssemblyErrors.NAMES])


def test_budget_adds_its_contributions():
    q = _joints()
    s = ErrorSources({"top": np.eye(7) * 1e-4, "bottom": np.eye(7) * 1e-4, "assembly": np.eye(6) * 0.01},
                     {"top": 0.5, "bottom": 0.3}, joint_resolution=np.full(8, 1e-4))
    b = tip_error_budget(q, s, calibration=CAL)
    assert set(b.contributions) == {"calibration", "encoders", "pose_scatter"}
    assert np.allclose(b.covariance_mm2, sum(b.contributions.values()))
    J = tip_jacobians(q, calibration=CAL)
    A2 = J.t2[:, :2]
    assert np.allclose(b.contributions["pose_scatter"],
                       0.25 * J.t1[:, :2] @ J.t1[:, :2].T + 0.09 * A2 @ A2.T)
    d = b.to_dict()
    assert d["tip_error_95_mm"] == pytest.approx(float(b.radius_mm))
    assert np.allclose(d["tip_covariance_mm2"], b.covariance_mm2)
    assert b.contains(np.zeros(3))

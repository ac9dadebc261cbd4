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
    assert np.allclose(np.diag(s.parameter_covariance["assembly"]), ManufacturingTolerances().assembly_sd() ** 2)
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
    # ideal data: the fit leaves the tracker's noise only, which is not the robot's pose scatter
    assert rb.residual_sigma_mm == pytest.approx(rb.tracker_sigma_mm)
    # (the replicates' pure error estimates the tracker's σ: its chance excess, ~1e-3 of a mm, is
    # what is left as pose scatter, not the tracker's σ counted again)
    assert s.pose_sigma_mm["bottom"] < 0.1 * rb.tracker_sigma_mm and not s.model_sigma_mm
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
    from trusbot.uncertainty.budget import _guide_second_order  # its own Monte Carlo test below
    assert np.allclose(b.contributions["pose_scatter"] - _guide_second_order(J, 0.25 + 0.09),
                       0.25 * J.t1[:, :2] @ J.t1[:, :2].T + 0.09 * A2 @ A2.T)
    d = b.to_dict()
    assert d["tip_error_95_mm"] == pytest.approx(float(b.radius_mm))
    assert np.allclose(d["tip_covariance_mm2"], b.covariance_mm2)
    assert b.contains(np.zeros(3))


# ------------------------------------------------------------------ the serial parts
from trusbot.calibration.registration import register, rigid_fit  # noqa: E402
from trusbot.kinematics import sagittal_to_base  # noqa: E402
from trusbot.kinematics.assembly import stage_end_points  # noqa: E402
from trusbot.kinematics.needle import needle_tip  # noqa: E402
from trusbot.params import NeedleErrors, ProbeErrors  # noqa: E402
from trusbot.planning import plan_from_image  # noqa: E402
from trusbot.twin import twin_truth  # noqa: E402
from trusbot.twin.imaging import fiducial_targets  # noqa: E402
from trusbot.uncertainty import ImageTarget  # noqa: E402

SERIAL = twin_truth()  # Table 5 and the twin's assumed probe and needle errors


def _serial_joints(cal=SERIAL):
    return plan([6.0, -4.0, -200.0], entry=[2.0, 1.0, -140.0], calibration=cal,
                needle_rotation_rad=0.7).joints


def test_needle_columns_of_the_tip_jacobian_match_finite_differences():
    q = _serial_joints()
    J = tip_jacobians(q, calibration=SERIAL)
    h = 1e-6
    base = SERIAL.needle.as_array()
    cols = []
    for i in range(6):
        step = np.zeros(6)
        step[i] = h
        plus, minus = (dataclasses.replace(SERIAL, needle=NeedleErrors.from_array(base + s)) for s in (step, -step))
        cols.append((_tip(q, plus) - _tip(q, minus)) / (2 * h))
    assert np.allclose(J.needle, np.stack(cols, -1), rtol=1e-6, atol=1e-7)
    # the needle joints exactly (insertion scaled and tilted, rotation turning the eccentricity)
    for j in (6, 7):
        step = np.zeros(8)
        step[j] = h
        fd = (_tip(q + step, SERIAL) - _tip(q - step, SERIAL)) / (2 * h)
        assert np.allclose(J.joints[:, j], fd, rtol=1e-6, atol=1e-8), j
    assert np.linalg.norm(J.joints[:, 6]) > 0.1  # 0.29 mm of eccentricity turns with φ
    # the stage columns through the calibrated driver (path length, tilt and eccentricity
    # turning with the needle frame): exact too
    cols = []
    for i in range(7):
        step = np.zeros(7)
        step[i] = h
        plus, minus = (SERIAL.with_stage("top", StageErrors.from_array(SERIAL.top.as_array() + s))
                       for s in (step, -step))
        cols.append((_tip(q, plus) - _tip(q, minus)) / (2 * h))
    fd = np.stack(cols, -1)
    assert np.allclose(J.top, fd, rtol=1e-6, atol=1e-6)
    nominal = tip_jacobians(q, calibration=dataclasses.replace(SERIAL, needle=NeedleErrors())).top
    assert not np.allclose(nominal, fd, rtol=1e-3, atol=1e-3)  # the needle errors matter here
    for j in (2, 3, 4, 5):
        step = np.zeros(8)
        step[j] = h
        fd = (_tip(q + step, SERIAL) - _tip(q - step, SERIAL)) / (2 * h)
        assert np.allclose(J.joints[:, j], fd, rtol=1e-6, atol=1e-6), j


def test_sources_read_the_serial_covariances_and_say_when_a_part_is_uncalibrated():
    C6 = np.diag(np.arange(1.0, 7.0)) * 1e-4
    C9 = np.diag(np.arange(1.0, 10.0)) * 1e-6
    cal = dataclasses.replace(SERIAL, meta={"covariance": {"needle": C6.tolist(), "probe": C9.tolist()}})
    s = sources_from_calibration(cal)
    assert np.allclose(s.parameter_covariance["needle"], C6) and np.allclose(s.parameter_covariance["probe"], C9)
    assert s.origin["needle"] == "covariance" and s.origin["top"] == "tolerances"
    assert not any(a.startswith(("needle", "probe")) for a in s.assumptions)
    with pytest.raises(ConfigError, match="6x6"):
        sources_from_calibration(dataclasses.replace(cal, meta={"covariance": {"needle": C9.tolist()}}))
    bare = sources_from_calibration(Calibration.paper_table5())  # a positioner-only calibration
    assert bare.origin["needle"] == "tolerances"
    assert np.allclose(np.diag(bare.parameter_covariance["needle"]), ManufacturingTolerances().needle_sd() ** 2)
    assert any("needle part is not calibrated" in a for a in bare.assumptions)
    b = tip_error_budget(_joints(), bare, calibration=CAL)
    assert b.sources["needle"] == "tolerances" and "probe" not in b.sources
    assert "needle_driver" in b.contributions
    assert not any(a.startswith("probe") for a in b.assumptions)  # a base-frame target
    assert b.to_dict()["sources"] == b.sources
    # an uncalibrated needle driver is not silently exact: its tolerance dominates a calibrated
    # positioner's radius
    small = {"top": np.eye(7) * 1e-8, "bottom": np.eye(7) * 1e-8, "assembly": np.eye(6) * 1e-4}
    b0 = tip_error_budget(_joints(), ErrorSources(small, {"top": 0.1, "bottom": 0.1}), calibration=CAL)
    b1 = tip_error_budget(_joints(), ErrorSources({**small, "needle": bare.parameter_covariance["needle"]},
                                                  {"top": 0.1, "bottom": 0.1}), calibration=CAL)
    assert "needle" not in b0.sources and b1.sources["needle"] == "given"
    assert float(b0.radius_mm) < 1.0 < 4.0 < float(b1.radius_mm)


def test_image_plane_target_adds_the_probe_covariance_and_its_encoders():
    probe_cov = np.diag(ManufacturingTolerances().probe_sd() ** 2)
    res = np.full(8, 1e-3)
    s = ErrorSources({"top": np.zeros((7, 7)), "bottom": np.zeros((7, 7)), "assembly": np.zeros((6, 6)),
                      "probe": probe_cov}, {"top": 0.0, "bottom": 0.0}, joint_resolution=res)
    uv, alpha, t = np.array([45.0, 52.0]), 0.1, 40.0
    p = plan_from_image(uv, "sagittal", alpha, t, calibration=SERIAL)
    target = ImageTarget("sagittal", uv, alpha, t)
    b = tip_error_budget(p.joints, s, calibration=SERIAL, image_target=target)
    # independent derivation: central differences of the image-to-base map of kinematics.probe
    h = 1e-6
    x0 = SERIAL.probe.as_array()
    cols = []
    for i in range(9):
        step = np.zeros(9)
        step[i] = h
        f = [sagittal_to_base(uv, alpha, t, errors=ProbeErrors.from_array(x0 + sg * step)) for sg in (1, -1)]
        cols.append((f[0] - f[1]) / (2 * h))
    Jp = np.stack(cols, -1)
    first = Jp @ probe_cov @ Jp.T
    # its largest axes are the first-order term's; the rest is second order (below)
    assert np.allclose(np.linalg.eigvalsh(b.contributions["probe_manipulator"])[-2:], np.linalg.eigvalsh(first)[-2:],
                       rtol=0.02)
    assert b.sources["probe"] == "given"
    assert any("sagittal image" in a for a in b.assumptions)
    no_image = tip_error_budget(p.joints, s, calibration=SERIAL)
    assert "probe_manipulator" not in no_image.contributions
    # the probe's encoders: one count of rotation moves the point by |v|·res, of translation by res
    extra = b.contributions["encoders"] - no_image.contributions["encoders"]
    qa = [sagittal_to_base(uv, alpha + sg * h, t, errors=SERIAL.probe) for sg in (1, -1)]
    qs = [sagittal_to_base(uv, alpha, t + sg * h, errors=SERIAL.probe) for sg in (1, -1)]
    Jq = np.column_stack([(qa[0] - qa[1]) / (2 * h), (qs[0] - qs[1]) / (2 * h)])
    assert np.allclose(extra, Jq @ np.diag(res[:2] ** 2 / 12) @ Jq.T, rtol=1e-5, atol=1e-14)


def test_needle_tip_fiducials_share_the_robot_error_monte_carlo():
    """Fiducials the robot's own needle put: the registration absorbs the rigid share of its error.

    Monte Carlo over needle-driver errors drawn from a covariance: the tip's true error against
    the lesion, the registration refitted (rigid_fit) each time, matches the joint model; the
    independent model predicts far more than happens (the test this model must pass, and the old
    one fails). The lesion is reached with the needle turned (φ = 1.2 rad, the fiducials at 0):
    its eccentricity then does not cancel, and the joint model must keep that part.
    """
    rng = np.random.default_rng(3)
    cal = SERIAL
    sigma_img = 0.3
    sd = ManufacturingTolerances().needle_sd()
    Sigma = np.diag(sd**2)
    fid_q = np.array([plan(t, calibration=cal).joints for t in fiducial_targets()])
    lesion = np.array([5.0, -3.0, -195.0])
    q = plan(lesion, calibration=cal, needle_rotation_rad=1.2).joints
    allq = np.vstack([fid_q, q])
    t1, t2 = stage_end_points(allq[:, 2:6], calibration=cal)
    model = needle_tip(t1, t2, allq[:, 7], allq[:, 6], cal.needle)
    P = 4000
    dn = rng.normal(0.0, sd, (P, 6))
    true = needle_tip(t1, t2, allq[:, 7], allq[:, 6], (cal.needle.as_array() + dn)[:, None, :])
    errors = np.empty((P, 3))
    for i in range(P):
        image = true[i, :-1] + rng.normal(0.0, sigma_img, (len(fid_q), 3))  # image frame = base
        T = rigid_fit(image, model[:-1])
        planned = T[:3, :3] @ lesion + T[:3, 3]
        errors[i] = planned - lesion + (true[i, -1] - model[-1])
    empirical = np.cov(errors.T)
    reg = register(model[:-1] + rng.normal(0.0, sigma_img, (len(fid_q), 3)), model[:-1],
                   fle_mm=math.sqrt(3) * sigma_img)
    zero = {"top": np.zeros((7, 7)), "bottom": np.zeros((7, 7)), "assembly": np.zeros((6, 6)), "needle": Sigma}
    joint = ErrorSources(zero, {"top": 0.0, "bottom": 0.0}, registration=reg, fiducial_joints=fid_q)
    b = tip_error_budget(q, joint, calibration=cal, target_mm=lesion)
    assert b.sources["registration"] == "needle-tip fiducials, jointly"
    ratio = np.trace(b.covariance_mm2) / np.trace(empirical)
    assert 0.9 < ratio < 1.1, ratio
    assert np.trace(b.contributions["needle_driver"]) > 0.5 * np.trace(b.contributions["registration"])
    inside = np.mean(mahalanobis2(errors, b.covariance_mm2) <= stats.chi2.ppf(0.95, 3))
    assert 0.93 < inside < 0.97, inside
    independent = tip_error_budget(q, dataclasses.replace(joint, fiducial_joints=None), calibration=cal,
                                   target_mm=lesion)
    assert np.trace(independent.covariance_mm2) / np.trace(empirical) > 3.0


def test_a_larger_leave_one_pose_out_sd_widens_the_needle_covariance():
    sd = np.array([0.01, 2e-4, 7e-4, 7e-4, 0.04, 0.04])
    C = np.diag(sd**2)
    C[2, 3] = C[3, 2] = 0.5 * sd[2] * sd[3]
    jk = dict(zip(NeedleErrors.NAMES, [0.002, 8e-4, 7e-3, 6e-3, 0.009, 0.005]))
    cal = dataclasses.replace(SERIAL, meta={"covariance": {"needle": C.tolist()},
                                            "pose_jackknife_std": {"needle": jk}})
    s = sources_from_calibration(cal)
    out = s.parameter_covariance["needle"]
    expected_sd = np.maximum(sd, [jk[n] for n in NeedleErrors.NAMES])
    assert np.allclose(np.sqrt(np.diag(out)), expected_sd)
    assert out[2, 3] / np.sqrt(out[2, 2] * out[3, 3]) == pytest.approx(0.5)  # correlations kept
    assert "leave-one-pose-out" in s.origin["needle"]
    assert sources_from_calibration(dataclasses.replace(cal, meta={"covariance": {"needle": C.tolist()}})
                                    ).origin["needle"] == "covariance"


# ------------------------------------------------------------------ typed uncertainty, misfit
from trusbot.uncertainty import (Assumption, CalibrationUncertainty, ModelError, Origin, Source,  # noqa: E402
                                 Topic)


def _stage_meta(sigma, dof, tracker=0.015, **extra):
    return {"residual_sigma_mm": {"top": sigma, "bottom": sigma}, "residual_dof": {"top": dof, "bottom": dof},
            "tracker_sigma_mm": {"top": tracker, "bottom": tracker}, **extra}


def test_calibration_uncertainty_reads_the_meta_once_typed():
    cov = np.diag(ManufacturingTolerances().stage_sd() ** 2) * 0.01
    meta = {"covariance": {"top": cov.tolist()}, "std": {"assembly": dict.fromkeys(AssemblyErrors.NAMES, 0.1)},
            **_stage_meta(0.02, 300.0)}
    u = CalibrationUncertainty.from_calibration(dataclasses.replace(CAL, meta=meta))
    assert u.parts["top"].origin is Origin.COVARIANCE and np.allclose(u.parts["top"].covariance, cov)
    assert u.parts["assembly"].origin is Origin.STD and np.allclose(np.diag(u.parts["assembly"].covariance), 0.01)
    assert "bottom" not in u.parts and u.residual_dof == {"top": 300.0, "bottom": 300.0}
    with pytest.raises(ConfigError, match="residual_dof.top = -3 must be a finite number > 0"):
        CalibrationUncertainty.from_calibration(dataclasses.replace(CAL, meta=_stage_meta(0.02, -3)))


def test_tracker_noise_is_not_counted_again_as_pose_scatter():
    """A fit that leaves exactly the tracker's noise adds nothing beyond the parameters' covariance
    (it used to add σ̂ = σ_t as pose scatter at each stage end)."""
    s = sources_from_calibration(dataclasses.replace(CAL, meta=_stage_meta(0.015, 500.0)))
    assert s.pose_sigma_mm == {"top": 0.0, "bottom": 0.0} and not s.model_sigma_mm
    b = tip_error_budget(_joints(), s, calibration=CAL)
    assert np.allclose(b.contributions[Source.POSE_SCATTER], 0.0) and Source.MODEL_ERROR not in b.contributions


def test_misfit_test_holds_its_false_alarm_rate_and_finds_a_small_excess():
    """The χ² test against an independent simulation: residuals of tracker noise alone raise the
    alarm in ~1 % of fits; an excess of 10 % in σ with ν = 2000 is found (a fixed 5× would miss it)."""
    rng = np.random.default_rng(3)
    nu = 60
    sigma_hat = np.sqrt(np.mean(rng.normal(0.0, 0.015, (4000, nu)) ** 2, axis=1))
    alarms = [ModelError.test("top", float(s), nu, 0.015).significant for s in sigma_hat]
    assert 0.005 <= np.mean(alarms) <= 0.016
    small = ModelError.test("top", 0.0165, 2000.0, 0.015)
    assert small.significant and small.sigma_mm == pytest.approx(math.sqrt(0.0165**2 - 0.015**2))
    assert "χ² test" in small.warning() and "model error" in small.warning()
    assert ModelError.test("top", 0.0165, 10.0, 0.015).warning() is None  # ν = 10 cannot tell


def test_a_misfit_enters_the_budget_as_model_error_and_names_itself():
    s = sources_from_calibration(dataclasses.replace(CAL, meta=_stage_meta(0.3, 500.0)))
    excess = math.sqrt(0.3**2 - 0.015**2)
    assert s.model_sigma_mm == pytest.approx({"top": excess, "bottom": excess})
    b = tip_error_budget(_joints(), s, calibration=CAL)
    J = tip_jacobians(_joints(), calibration=CAL)
    from trusbot.uncertainty.budget import _guide_second_order
    expected = excess**2 * (J.t1[:, :2] @ J.t1[:, :2].T + J.t2[:, :2] @ J.t2[:, :2].T)
    assert np.allclose(b.contributions[Source.MODEL_ERROR] - _guide_second_order(J, 2 * excess**2), expected)
    assert sum(a.topic is Topic.TOP and "χ² test" in a for a in b.assumptions) == 1
    assert "model_error" in b.to_dict()["contributions_mm"]


def test_assembly_misfit_beyond_the_stages_becomes_model_error_at_the_tip():
    meta = _stage_meta(0.015, 500.0)
    for key, value in (("residual_sigma_mm", 0.14), ("residual_dof", 800.0), ("tracker_sigma_mm", 0.015)):
        meta[key]["assembly"] = value
    s = sources_from_calibration(dataclasses.replace(CAL, meta=meta))
    assert s.model_sigma_mm == pytest.approx({"tip": math.sqrt(0.14**2 - 0.015**2)})
    assert any(a.topic is Topic.ASSEMBLY and "assembled robot" in a for a in s.assumptions)


def test_replicates_split_pose_scatter_from_lack_of_fit():
    meta = _stage_meta(0.46, 500.0, lack_of_fit={p: {"pure_error_mm": [0.08, 0.08], "lack_of_fit_mm": 0.45,
                                                      "lack_of_fit_p": 1e-8} for p in ("top", "bottom")})
    s = sources_from_calibration(dataclasses.replace(CAL, meta=meta))
    assert s.pose_sigma_mm["top"] == pytest.approx(math.sqrt(0.08**2 - 0.015**2))
    assert s.model_sigma_mm["top"] == pytest.approx(0.45)
    assert any("beyond the repeatability" in a for a in s.assumptions)


def test_assumptions_are_filtered_by_topic_not_by_their_words():
    s = dataclasses.replace(sources_from_calibration(Calibration()),
                            assumptions=(Assumption("probe: said of the top stage", Topic.TOP),
                                         Assumption("about the probe", Topic.PROBE)))
    b = tip_error_budget(_joints(), s)
    assert list(b.assumptions) == ["probe: said of the top stage"]  # kept: its topic is the top stage
    assert b.to_dict()["tip_error_mm"] == b.to_dict()["tip_error_95_mm"]
    assert "tip_error_95_mm" not in tip_error_budget(_joints(), s, confidence=0.9).to_dict()


# ------------------------------------------------------------------ the uncalibrated budget
from trusbot.kinematics.stage_fk import singularity_margin_rad  # noqa: E402
from trusbot.params import StageGeometry  # noqa: E402
from trusbot.uncertainty import workable_stage_prior  # noqa: E402


def test_workable_stage_prior_matches_rejection_sampling():
    """Against an independent Monte Carlo: stages drawn from the tolerances, those whose exact
    (nonlinear) singular Δ falls inside the Δ range rejected, the survivors' covariance."""
    g, sd = StageGeometry(), ManufacturingTolerances().stage_sd()
    C, p_jam = workable_stage_prior(g, sd)
    x = np.random.default_rng(7).normal(0.0, sd, (200_000, 7))
    ok = singularity_margin_rad(np.array([0.0, g.delta_limits_rad[1]]), g, x) > 0
    assert p_jam == pytest.approx(1 - ok.mean(), abs=0.01)
    assert np.allclose(np.sqrt(np.diag(C)), x[ok].std(axis=0), rtol=0.04)
    assert np.allclose(C, np.cov(x[ok].T), atol=0.04 * np.outer(sd, sd))


def test_uncalibrated_budget_is_honest_on_robots_drawn_from_the_tolerances():
    """30 twin robots planned with the design model (bench/uncertainty.py --uncalibrated: 200)."""
    from trusbot.twin.coverage import uncalibrated_study
    r = uncalibrated_study(range(30), scenario="ideal", n_targets=4)
    p95 = np.percentile(r.error_mm, 95)
    assert 2.0 < np.mean(r.mahalanobis2) < 4.5
    assert 0.5 < np.median(r.radius_95_mm) / p95 < 2.0


def test_plan_without_calibration_says_why_its_tip_error_is_large(capsys):
    from trusbot.cli import main
    assert main(["plan", "--target", "5", "5", "-190"]) == 0
    out = capsys.readouterr().out
    assert "why: uncalibrated: the largest term is the bottom stage's manufacturing tolerances" in out


def test_the_probe_term_carries_its_second_order_part():
    """Against an independent Monte Carlo of the exact image-to-base map (kinematics.probe): a
    probe calibrated from a marker (its axis known to 2 % of the tolerances) whose zero offsets
    dalpha, ds the marker cannot see stay at their tolerances. The mean-square error of the picked
    point, its thinnest axis included, where the first-order term alone gives a quarter of it."""
    from trusbot.kinematics.probe import probe_point
    sd = ManufacturingTolerances().probe_sd() * np.where(np.isin(np.arange(9), [7, 8]), 1.0, 0.02)
    probe_cov = np.diag(sd**2)
    s = ErrorSources({"top": np.zeros((7, 7)), "bottom": np.zeros((7, 7)), "assembly": np.zeros((6, 6)),
                      "probe": probe_cov}, {"top": 0.0, "bottom": 0.0})
    uv, alpha, t = np.array([45.0, 52.0]), 0.1, 40.0
    target = ImageTarget("sagittal", uv, alpha, t)
    b = tip_error_budget(plan_from_image(uv, "sagittal", alpha, t, calibration=SERIAL).joints, s,
                         calibration=SERIAL, image_target=target)
    C = b.contributions["probe_manipulator"]
    m, x0 = target.in_probe_frame(), SERIAL.probe.as_array()
    x = x0 + np.random.default_rng(5).normal(0.0, 1.0, (200_000, 9)) * sd
    d = probe_point(m, alpha, t, errors=x) - probe_point(m, alpha, t, errors=x0)
    mse = d.T @ d / len(d)
    w, V = np.linalg.eigh(mse)
    np.testing.assert_allclose(np.diag(V.T @ C @ V), w, rtol=0.05)
    first = np.diag(V.T @ (C - b.contributions["probe_manipulator"] + _first_order_probe(target, probe_cov)) @ V)
    assert first[0] < 0.5 * w[0]  # the first-order term alone misses half the thinnest axis's variance



def _first_order_probe(target, cov):
    from trusbot.kinematics.probe import probe_point_jacobian
    J = probe_point_jacobian(target.in_probe_frame(), target.probe_rotation_rad, target.probe_translation_mm,
                             errors=SERIAL.probe)
    return J @ cov @ J.T


def _compliant(cal, cov_top, comp=(1.0e-5, -8.0e-5, 0.2)):
    """``cal`` with a compliance of the top stage and its 10 x 10 covariance stored as the calibration does."""
    from trusbot.uncertainty.sources import COMPLIANT_NAMES
    part = {"parameters": dict(zip(("cf_x", "cf_y", "c_asym"), comp)), "names": list(COMPLIANT_NAMES),
            "covariance": np.asarray(cov_top).tolist()}
    meta = {**cal.meta, "compliance": {"top": part},
            "covariance": {"top": np.asarray(cov_top)[:7, :7].tolist()}}
    return dataclasses.replace(cal, meta=meta)


def test_the_compliance_covariance_enters_the_budget_as_finite_differences_propagate_it():
    sd = np.concatenate([np.full(2, 1e-3), np.full(5, 0.05), [2e-5, 2e-5, 0.05]])
    small = np.diag(sd**2)
    large = small.copy()
    large[7:, 7:] *= 16.0  # the compliance 4 x less certain
    comp = (1.0e-5, -8.0e-5, 0.2)
    cal_small, cal_large = _compliant(CAL, small, comp), _compliant(CAL, large, comp)
    q = plan([6.0, -4.0, -200.0], entry=[2.0, 1.0, -140.0], calibration=cal_small).joints
    budgets = [tip_error_budget(q, sources_from_calibration(c), calibration=c) for c in (cal_small, cal_large)]
    assert budgets[0].sources["top"].startswith("covariance, with the compliance")
    assert float(budgets[1].radius_mm) > float(budgets[0].radius_mm)
    # ∂tip/∂(the ten top parameters) by central differences of the deflected model's FK
    x0 = np.concatenate([CAL.top.as_array(), comp])
    h = np.concatenate([np.full(7, 1e-6), [1e-9, 1e-9, 1e-6]])
    cols = []
    for i in range(10):
        tips = []
        for sign in (1, -1):
            x = x0.copy()
            x[i] += sign * h[i]
            c = _compliant(CAL.with_stage("top", StageErrors.from_array(x[:7])), small, tuple(x[7:]))
            tips.append(_tip(q, c))
        cols.append((tips[0] - tips[1]) / (2 * h[i]))
    G = np.stack(cols, -1)
    from trusbot.uncertainty import Source
    added = budgets[1].contributions[Source.CALIBRATION] - budgets[0].contributions[Source.CALIBRATION]
    np.testing.assert_allclose(added, G @ (large - small) @ G.T, rtol=1e-4, atol=1e-10)
    # the compliance part alone moves the tip by some hundredths of a mm here
    assert np.sqrt(np.trace(added)) > 0.01


def test_a_compliant_stage_without_a_stored_compliance_covariance_takes_its_prior():
    cal = _compliant(CAL, np.eye(10) * 1e-6)
    meta = {**cal.meta, "compliance": {"top": {"parameters": cal.meta["compliance"]["top"]["parameters"]}}}
    sources = sources_from_calibration(dataclasses.replace(cal, meta=meta))
    assert sources.parameter_covariance["top"].shape == (10, 10)
    assert any("compliance's covariance is not stored" in a for a in sources.assumptions)
    with pytest.raises(ConfigError, match="do not belong together"):
        tip_error_budget(_joints(), sources, calibration=CAL)


def test_pose_scatter_lifts_a_vertical_needle_to_second_order_as_monte_carlo_shows():
    # in-plane scatter of T1, T2 has no first-order effect along a vertical needle, but the tip,
    # l beyond T2, swings on a sphere about it: the budget's z sd is the Monte Carlo's, not 0
    q = np.zeros(8)
    q[2:6] = np.radians([-15.0, 15.0, -15.0, 15.0])
    q[7] = 90.0
    s1, s2 = 1.0, 0.7
    budget = tip_error_budget(q, ErrorSources({}, {"top": s1, "bottom": s2}))
    t1, t2 = stage_end_points(q[2:6])
    rng = np.random.default_rng(5)
    n = 200_000
    d1, d2 = np.zeros((n, 3)), np.zeros((n, 3))
    d1[:, :2], d2[:, :2] = rng.normal(0.0, s1, (n, 2)), rng.normal(0.0, s2, (n, 2))
    e = needle_tip(t1 + d1, t2 + d2, q[7], 0.0, NeedleErrors()) - needle_tip(t1, t2, q[7], 0.0, NeedleErrors())
    mse = e.T @ e / n
    np.testing.assert_allclose(np.diag(budget.covariance_mm2), np.diag(mse), rtol=0.03)
    assert math.sqrt(mse[2, 2]) > 0.015  # what the first order (0 along z) misses


def test_a_batch_budget_gives_one_radius_per_plan_per_source_and_its_json():
    q1 = _joints()
    q2 = plan([-10.0, 8.0, -190.0], entry=[-4.0, 5.0, -140.0], calibration=CAL).joints
    s = ErrorSources({"top": np.eye(7) * 1e-4, "bottom": np.eye(7) * 1e-4, "assembly": np.eye(6) * 0.01},
                     {"top": 0.5, "bottom": 0.3}, joint_resolution=np.full(8, 1e-4))
    batch = tip_error_budget(np.stack([q1, q2]), s, calibration=CAL)
    singles = [tip_error_budget(q, s, calibration=CAL) for q in (q1, q2)]
    radii = batch.contribution_radii_mm()
    d = batch.to_dict()
    for i, single in enumerate(singles):
        one = single.contribution_radii_mm()
        assert set(radii) == set(one)
        for k in one:
            assert np.shape(radii[k]) == (2,)
            assert radii[k][i] == pytest.approx(one[k], rel=1e-12)
            assert d["contributions_mm"][k][i] == pytest.approx(one[k], rel=1e-12)
        di = single.to_dict()
        assert d["tip_error_mm"][i] == pytest.approx(di["tip_error_mm"], rel=1e-12)
        np.testing.assert_allclose(d["ellipsoid_axes"][i], di["ellipsoid_axes"], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(d["tip_covariance_mm2"][i], di["tip_covariance_mm2"], rtol=1e-12)
    assert radii["calibration"][0] != pytest.approx(radii["calibration"][1])  # two plans, two numbers


def test_tip_jacobians_refuse_an_unknown_part_name():
    J = tip_jacobians(_joints(), calibration=CAL)
    assert np.array_equal(J.part("top"), J.top)
    with pytest.raises(ConfigError, match="unknown part 'probe': expected one of top, bottom, assembly, needle"):
        J.part("probe")

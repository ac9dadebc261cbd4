"""Serial calibration of the probe manipulator and the needle driver (calibration/serial*.py).

Known errors (the twin's truth) are recovered from noisy twin data; the Jacobians the fits use
are checked by finite differences; what marker data cannot determine is found by computation.
"""

import dataclasses

import numpy as np
import pytest

from trusbot import ConfigError
from trusbot.calibration.serial import calibrate_needle, calibrate_probe, pose_jackknife_std
from trusbot.calibration.serial_fitness import MARKER_NAMES, GuideNeedleFitness, NeedleFitness, ProbeFitness
from trusbot.calibration.serial_identifiability import (identifiability, needle_identifiability,
                                                        probe_identifiability)
from trusbot.calibration.calibrate import CalibrationOptions
from trusbot.io import ProbeData
from trusbot.kinematics.probe import probe_point
from trusbot.params import NeedleErrors, ProbeErrors
from trusbot.protocols import needle_protocol, probe_protocol
from trusbot.twin import run_needle_protocol, run_probe_protocol, simulation_twin, true_marker_mm

PROBE_IDENTIFIABLE = ("daxis_x", "daxis_y", "dc_x", "dc_y", "dtrans_x", "dtrans_y", "dscale")


def _probe_run(seed, scenario="ideal"):
    robot = simulation_twin("probe", rng=seed, scenario=scenario)
    marker = true_marker_mm(seed)
    protocol = probe_protocol()
    data = run_probe_protocol(robot, protocol, marker_mm=marker)
    return robot, marker, protocol, data


def _needle_run(seed, scenario="ideal", protocol=None):
    robot = simulation_twin("needle", rng=seed, scenario=scenario)
    data = run_needle_protocol(robot, protocol or needle_protocol())
    return robot, data


@pytest.fixture(scope="module")
def probe_run():
    return _probe_run(3)


@pytest.fixture(scope="module")
def needle_run():
    return _needle_run(3)


# ----------------------------------------------------------------------------- Jacobians
def _finite_difference(fun, x, h):
    cols = []
    for k in range(x.size):
        step = np.zeros_like(x)
        step[k] = h[k]
        cols.append((fun(x + step) - fun(x - step)) / (2 * h[k]))
    return np.stack(cols, axis=-1)


def test_probe_fitness_jacobian_matches_finite_differences():
    """All twelve columns: the nine errors' (kinematics) and the marker's (R), at a non-zero point."""
    rng = np.random.default_rng(1)
    q = np.column_stack([rng.uniform(-1.4, 1.4, 20), rng.uniform(-40, 90, 20)])
    fit = ProbeFitness(ProbeData(q, rng.normal(size=(20, 3))), marker_mm=(25.0, 3.0, 40.0))
    sd = CalibrationOptions().tolerances.probe_sd()
    x = np.concatenate([rng.normal(0, 3 * sd), rng.normal(0, 2.0, 3)])
    h = np.concatenate([1e-3 * sd, np.full(3, 1e-3)])
    numeric = _finite_difference(fit.full_residuals, x, h)
    assert np.allclose(fit.full_jacobian(x), numeric, rtol=1e-6, atol=1e-7)
    # the free-subset Jacobian is the matching columns
    free = np.array([0, 4, 9, 11])
    sub = ProbeFitness(fit_data(fit), marker_mm=(25.0, 3.0, 40.0), free=free, fixed=x)
    assert np.allclose(sub.jacobian(x[free]), fit.full_jacobian(x)[..., free])
    assert np.allclose(sub.residuals(x[free]), fit.full_residuals(x))


def fit_data(fit):
    return ProbeData(np.column_stack([fit.alpha, fit.s]), fit.measured)


def test_needle_fitness_jacobian_matches_finite_differences(needle_run):
    robot, data = needle_run
    fit = NeedleFitness(data, robot.geometry, robot.true_calibration)
    rng = np.random.default_rng(2)
    sd = CalibrationOptions().tolerances.needle_sd()
    x = rng.normal(0, 3 * sd)
    numeric = _finite_difference(fit.full_residuals, x, 1e-3 * sd)
    assert np.allclose(fit.jacobian(x), numeric, rtol=1e-6, atol=1e-7)


def test_a_swarm_of_parameter_vectors_is_one_call(probe_run):
    _, _, _, data = probe_run
    fit = ProbeFitness(data)
    X = np.random.default_rng(0).normal(0, 0.01, (5, 12))
    assert np.allclose(fit(X), [fit(x[None])[0] for x in X])
    assert fit.residuals(X).shape == (5, len(data), 3)


# ----------------------------------------------------------------------------- identifiability
def test_marker_data_cannot_determine_the_zero_offsets_and_the_analysis_says_so():
    ident = probe_identifiability(probe_protocol().joints)
    held = {item["parameter"]: item for item in ident.not_identifiable}
    assert set(held) == {"dalpha", "ds"}
    # dalpha turns the marker about the axis (as moving it along e_v would: marker 25 mm off
    # the axis along e_a); ds moves it along the axis (as its height would)
    assert held["dalpha"]["trades_with"] == ["marker_y_mm"]
    assert held["ds"]["trades_with"] == ["marker_z_mm"]
    assert all(item["singular_value"] < 1e-12 for item in held.values())
    assert ident.identifiable == PROBE_IDENTIFIABLE + MARKER_NAMES
    # the identifiable ten are well determined by the 9 x 7 x 2 grid (computed: 140.7)
    assert ident.fitted_observability.condition_number < 200
    assert not ident.fitted_observability.weak_combinations
    assert "dalpha (trades exactly with marker_y_mm" in ident.warning()


def test_a_marker_off_both_in_plane_axes_trades_dalpha_with_both_coordinates():
    ident = probe_identifiability(probe_protocol().joints, marker_mm=(20.0, 15.0, 40.0))
    held = {item["parameter"]: item for item in ident.not_identifiable}
    assert set(held["dalpha"]["trades_with"]) == {"marker_x_mm", "marker_y_mm"}
    # the weights are those of the rotation: d(R m)/d alpha = R (-m_y, m_x, 0)
    combo = held["dalpha"]["combination"]
    ratio = combo["marker_x_mm"] / combo["marker_y_mm"]
    assert ratio == pytest.approx(-15.0 / 20.0, rel=1e-6)


def test_one_rotation_leaves_more_unidentifiable_and_each_named_direction_is_null():
    """A protocol that never turns the probe cannot see the axis: the analysis finds more null
    directions, and each one it names really moves no measurement."""
    joints = np.column_stack([np.zeros(7), np.linspace(-40, 90, 7)])
    ident = probe_identifiability(joints)
    assert len(ident.not_identifiable) > 2
    fit = ProbeFitness(ProbeData(joints, np.zeros((7, 3))))
    J = fit.full_jacobian(np.zeros(12)).reshape(-1, 12)
    scale = np.concatenate([CalibrationOptions().tolerances.probe_sd(), np.full(3, 5.0)])
    for item in ident.not_identifiable:
        v = np.array([item["combination"].get(n, 0.0) for n in ProbeFitness.names])
        assert np.linalg.norm((J * scale) @ v) < 1e-9 * np.linalg.norm(J * scale)


def test_needle_errors_are_all_identifiable_from_depths_and_rotations(needle_run):
    robot, data = needle_run
    ident = needle_identifiability(data, geometry=robot.geometry, calibration=robot.true_calibration)
    assert ident.identifiable == NeedleErrors.NAMES and not ident.not_identifiable
    assert ident.fitted_observability.condition_number < 30  # computed: 11.9


def test_one_depth_cannot_separate_scale_and_tilt_from_the_zero_offset():
    robot, data = _needle_run(0, protocol=needle_protocol(depths=1))
    ident = needle_identifiability(data, calibration=robot.true_calibration)
    assert {item["parameter"] for item in ident.not_identifiable} == {"dscale", "dtilt_a", "dtilt_b"}


def test_identifiability_needs_a_candidate_it_may_drop():
    J = np.array([[1.0, 1.0], [2.0, 2.0]])  # two equal columns
    ident = identifiability(J, np.ones(2), ("a", "b"), candidates=())
    assert ident.not_identifiable == [] and ident.identifiable == ("a", "b")
    ident = identifiability(J, np.ones(2), ("a", "b"), candidates=("b",))
    assert ident.identifiable == ("a",) and ident.not_identifiable[0]["trades_with"] == ["a"]


# ----------------------------------------------------------------------------- recovery
def _z(result, truth, names):
    return np.array([(result.parameters.as_dict()[n] - truth.as_dict()[n]) / result.std[n] for n in names])


@pytest.mark.parametrize("method", ["lm", "map"])
def test_probe_errors_are_recovered_from_noisy_twin_data(probe_run, method):
    robot, marker, protocol, data = probe_run
    truth = robot.true_calibration.probe
    r = calibrate_probe(data, method)
    z = _z(r, truth, PROBE_IDENTIFIABLE)
    assert np.all(np.abs(z) < 4.0), dict(zip(PROBE_IDENTIFIABLE, z.round(2)))
    # and the sd are small: the data determined them (less than a tenth of the tolerance)
    sd = CalibrationOptions().tolerances.probe_dict()
    assert all(r.std[n] < 0.1 * sd[n] for n in PROBE_IDENTIFIABLE)
    # the residual is the tracker's noise (σ = 0.015 mm per axis: √3 σ per point)
    assert r.average_error_mm == pytest.approx(np.sqrt(3) * 0.015, rel=0.2)
    assert r.initial_error_mm > 10 * r.average_error_mm  # the probe errors cost 0.44 mm here
    # the fitted model (zero offsets held, marker fitted) puts the marker where it really is
    fitted = np.array([r.nuisance[n] for n in MARKER_NAMES])
    predicted = probe_point(fitted, data.joints[:, 0], data.joints[:, 1], errors=r.parameters)
    true = probe_point(marker, data.joints[:, 0], data.joints[:, 1], errors=truth)
    assert np.sqrt(np.mean(np.sum((predicted - true) ** 2, axis=1))) < 0.01


def test_probe_lm_holds_the_zero_offsets_and_map_keeps_their_prior(probe_run):
    _, _, _, data = probe_run
    lm, map_ = calibrate_probe(data, "lm"), calibrate_probe(data, "map")
    assert (lm.parameters.dalpha, lm.parameters.ds) == (0.0, 0.0)
    assert set(lm.fitted) == set(PROBE_IDENTIFIABLE) and "dalpha" not in lm.std
    assert lm.covariance is None  # lm does not know the held ones: no 9 x 9 covariance
    held = {h["parameter"]: h for h in map_.held}
    prior = CalibrationOptions().tolerances.probe_dict()
    for name in ("dalpha", "ds"):
        assert held[name]["posterior_sd"] == pytest.approx(prior[name], rel=1e-4)
        assert map_.std[name] == pytest.approx(prior[name], rel=1e-4)
        assert abs(getattr(map_.parameters, name)) < 0.01 * prior[name]  # the prior mean
    assert "map keeps them at their prior (posterior sd = prior sd)" in map_.warnings[0]
    assert "lm holds them at 0" in lm.warnings[0]
    assert np.asarray(map_.covariance).shape == (9, 9)
    # the identifiable estimates agree between the two methods (the prior barely matters)
    for n in PROBE_IDENTIFIABLE:
        assert abs(lm.parameters.as_dict()[n] - map_.parameters.as_dict()[n]) < 0.1 * lm.std[n]


@pytest.mark.parametrize("method", ["lm", "map"])
def test_needle_errors_are_recovered_from_noisy_twin_data(needle_run, method):
    robot, data = needle_run
    truth = robot.true_calibration.needle
    r = calibrate_needle(data, robot.true_calibration, method)
    z = _z(r, truth, NeedleErrors.NAMES)
    assert np.all(np.abs(z) < 4.0), dict(zip(NeedleErrors.NAMES, z.round(2)))
    sd = CalibrationOptions().tolerances.needle_dict()
    assert all(r.std[n] < 0.1 * sd[n] for n in NeedleErrors.NAMES)
    assert r.average_error_mm == pytest.approx(np.sqrt(3) * 0.015, rel=0.2)
    assert r.held == [] and r.fitted == NeedleErrors.NAMES


def test_the_reported_sd_are_honest_over_seeds():
    """Over six twins the z-scores (estimate − truth)/sd of the identifiable parameters have a
    mean square near 1 (sd neither too small nor too large)."""
    zs_probe, zs_needle = [], []
    for seed in range(6):
        robot, _, _, data = _probe_run(10 + seed)
        zs_probe.append(_z(calibrate_probe(data, "map"), robot.true_calibration.probe, PROBE_IDENTIFIABLE))
        robot, data = _needle_run(10 + seed)
        zs_needle.append(_z(calibrate_needle(data, robot.true_calibration, "map"),
                            robot.true_calibration.needle, NeedleErrors.NAMES))
    for zs in (np.concatenate(zs_probe), np.concatenate(zs_needle)):
        assert 0.4 < np.mean(zs**2) < 2.0, np.mean(zs**2)
        assert np.max(np.abs(zs)) < 4.5


def test_a_wrong_positioner_calibration_shows_in_the_needle_fit(needle_run):
    """With the nominal positioner instead of the true one the fit is much worse: T1 and T2
    come from the calibration given (a test that the fit uses it)."""
    robot, data = needle_run
    good = calibrate_needle(data, robot.true_calibration, "lm", reference="positioner")
    bad = calibrate_needle(data, None, "lm", reference="positioner")
    assert bad.average_error_mm > 10 * good.average_error_mm
    assert good.reference == bad.reference == "positioner"


def test_unknown_method_and_bad_marker_are_refused(probe_run):
    _, _, _, data = probe_run
    with pytest.raises(ConfigError, match="unknown method for a serial part 'pso'"):
        calibrate_probe(data, "pso")
    with pytest.raises(ConfigError, match="three finite numbers"):
        calibrate_probe(data, "lm", marker_mm=(np.nan, 0.0, 40.0))


def test_result_dict_carries_the_stage_fields_and_what_was_held(probe_run):
    _, _, _, data = probe_run
    doc = calibrate_probe(data, "map").to_dict()
    for key in ("parameters", "initial_error_mm", "average_error_mm", "seconds", "std", "correlation",
                "observability", "identifiability", "held", "nuisance", "nuisance_std", "part"):
        assert key in doc
    assert set(doc["parameters"]) == set(ProbeErrors.NAMES)
    assert [h["parameter"] for h in doc["held"]] == ["dalpha", "ds"]
    assert doc["identifiability"]["identifiable"] == list(PROBE_IDENTIFIABLE + MARKER_NAMES)


def test_unmodeled_positioner_errors_are_reported_not_hidden():
    """In the paper scenario the positioner's sag, backlash and repeatability move T1 and T2 at
    each pose: on the positioner model the needle residuals are far above the tracker's noise
    and the result says so; on the measured guide line they cancel (no warning)."""
    robot, data = _needle_run(1, scenario="paper")
    r = calibrate_needle(data, robot.true_calibration, "map", reference="positioner")
    assert r.residual_sigma_mm > 5 * 0.015
    assert any("the model misses an effect" in w and "measure the guide line" in w for w in r.warnings)
    guide = calibrate_needle(data, robot.true_calibration, "map")
    assert guide.reference == "guide" and not any("misses" in w for w in guide.warnings)
    robot, data = _needle_run(1, scenario="ideal")
    ideal = calibrate_needle(data, robot.true_calibration, "map", reference="positioner")
    assert not any("misses" in w for w in ideal.warnings)


def test_with_result_stores_a_serial_part_only_where_it_belongs(probe_run, needle_run):
    from trusbot.calibration import with_result
    from trusbot.params import Calibration
    _, _, _, data = probe_run
    probe = calibrate_probe(data, "map")
    robot, ndata = needle_run
    needle = calibrate_needle(ndata, robot.true_calibration, "lm")
    cal = with_result(with_result(Calibration.paper_table5(), "probe", probe), "needle", needle)
    assert cal.probe == probe.parameters and cal.needle == needle.parameters
    assert cal.top == Calibration.paper_table5().top
    assert cal.meta["method"] == {"probe": "map", "needle": "lm"}
    assert np.asarray(cal.meta["covariance"]["probe"]).shape == (9, 9)
    assert np.asarray(cal.meta["covariance"]["needle"]).shape == (6, 6)  # lm, nothing held
    lm_probe = with_result(cal, "probe", calibrate_probe(data, "lm"))
    assert "probe" not in lm_probe.meta["covariance"]  # lm held two: no 9 x 9 covariance
    assert set(lm_probe.meta["std"]["probe"]) == set(PROBE_IDENTIFIABLE)
    with pytest.raises(TypeError, match="needs a calibrate_needle result"):
        with_result(cal, "needle", probe)
    with pytest.raises(TypeError, match="needs a calibrate_stage result"):
        with_result(cal, "top", probe)


def test_the_pose_jackknife_sees_what_the_model_sd_assumes_away():
    """Paper scenario: the positioner's unmodeled pose errors are common to a pose's readings.
    The model sd then understate the error; the leave-one-pose-out sd do not (truth within
    3 × the larger of the two for every parameter of four twins). Ideal scenario: the two agree
    within the jackknife's own scatter."""
    worst = 0.0
    for seed in range(4):
        robot, data = _needle_run(20 + seed, scenario="paper")
        r = calibrate_needle(data, robot.true_calibration, "map", reference="positioner")
        t = robot.true_calibration.needle.as_dict()
        for n in NeedleErrors.NAMES:
            sd = max(r.std[n], r.pose_jackknife_std[n])
            worst = max(worst, abs(r.parameters.as_dict()[n] - t[n]) / sd)
    assert worst < 3.0
    robot, data = _needle_run(20, scenario="ideal")
    r = calibrate_needle(data, robot.true_calibration, "map", reference="positioner")
    ratio = np.array([r.pose_jackknife_std[n] / r.std[n] for n in NeedleErrors.NAMES])
    assert np.all((0.3 < ratio) & (ratio < 3.0)), ratio


def test_too_few_poses_give_no_jackknife():
    robot, data = _needle_run(0, protocol=needle_protocol(poses=3))
    assert calibrate_needle(data, robot.true_calibration, "lm", reference="positioner").pose_jackknife_std is None


def test_the_result_does_not_depend_on_the_nominal_marker_guess(probe_run):
    """The marker is found first (the residuals are linear in it): a guess on the axis, where the
    axis tilt would look unidentifiable, gives the same calibration as the right nominal."""
    _, _, _, data = probe_run
    good = calibrate_probe(data, "lm", marker_mm=(25.0, 0.0, 40.0))
    far = calibrate_probe(data, "lm", marker_mm=(0.0, 0.0, 0.0))
    assert [h["parameter"] for h in far.held] == ["dalpha", "ds"]
    np.testing.assert_allclose(far.x, good.x, atol=1e-7)
    assert far.initial_error_mm == pytest.approx(good.initial_error_mm, rel=1e-6)
    assert far.nuisance == pytest.approx(good.nuisance, abs=1e-6)


# ----------------------------------------------------------------------------- on the measured guide
def test_guide_fitness_jacobian_matches_finite_differences():
    """All 6 + 6K columns (needle errors, each pose's T2 and guide point) at a non-zero point."""
    _, data = _needle_run(3, scenario="paper", protocol=needle_protocol(poses=3, depths=2, rotations=3))
    fit = GuideNeedleFitness(data)
    assert fit.n_poses == 3 and fit.n_all == 24
    rng = np.random.default_rng(0)
    x = np.concatenate([[1.0, 0.01, 0.01, -0.02, 0.3, -0.2], rng.normal(0, 0.5, fit.n_all - 6)])
    numeric = _finite_difference(fit.full_residuals, x, np.full(fit.n_all, 1e-5))
    assert np.allclose(fit.full_jacobian(x), numeric, rtol=1e-6, atol=1e-7)


def _guide_z(seed, scenario):
    robot, data = _needle_run(seed, scenario=scenario)
    truth = robot.true_calibration.needle
    guide = calibrate_needle(data, None, "map")
    old = calibrate_needle(data, robot.true_calibration, "map", reference="positioner")
    return guide, old, _z(guide, truth, NeedleErrors.NAMES), _z(old, truth, NeedleErrors.NAMES)


def test_the_measured_guide_recovers_the_needle_in_the_paper_scenario_with_honest_sd():
    """Paper scenario (sag, backlash, repeatability of the positioner at every pose): on the
    measured guide line the pose errors cancel. The residual is the tracker's, every error is
    within 3.5 sd of the truth, and the z-scores' mean square over four twins is near 1; on the
    positioner model the same data give z far beyond (the defect the guide removes)."""
    zs, zs_old = [], []
    for seed in range(100, 104):
        guide, old, z, z_old = _guide_z(seed, "paper")
        assert guide.reference == "guide" and guide.guide_poses == 7
        assert guide.residual_sigma_mm < 1.5 * 0.015 < 5 * 0.015 < old.residual_sigma_mm
        assert guide.average_error_mm < 0.04 < 1.0 < old.average_error_mm
        assert guide.pose_jackknife_std is None and old.pose_jackknife_std is not None
        zs.append(z)
        zs_old.append(z_old)
    zs, zs_old = np.concatenate(zs), np.concatenate(zs_old)
    assert np.max(np.abs(zs)) < 3.5, zs.round(2)
    assert 0.3 < np.mean(zs**2) < 2.0, np.mean(zs**2)
    assert np.mean(zs_old**2) > 4.0  # the positioner model's sd understate its error


def test_on_the_guide_the_positioner_calibration_is_not_used():
    robot, data = _needle_run(5, scenario="paper", protocol=needle_protocol(poses=4, depths=3, rotations=2))
    a = calibrate_needle(data, None, "lm")
    b = calibrate_needle(data, robot.true_calibration, "lm", reference="guide")
    np.testing.assert_array_equal(a.x, b.x)
    assert a.covariance is not None and np.asarray(a.covariance).shape == (6, 6)
    assert a.to_dict()["reference"] == "guide" and a.identifiability.identifiable == NeedleErrors.NAMES
    old = dataclasses.replace(data, ins_mm=None, guide_mm=None)
    assert calibrate_needle(old, robot.true_calibration, "lm").reference == "positioner"
    with pytest.raises(ConfigError, match="no measured guide line"):
        calibrate_needle(old, None, "lm", reference="guide")
    with pytest.raises(ConfigError, match="unknown needle reference 'tracker'"):
        calibrate_needle(data, None, "lm", reference="tracker")


def test_on_the_guide_the_jackknife_agrees_with_the_model_sd():
    """Why calibrate_needle reports no jackknife on the measured guide: it says what std says
    (ratios within the jackknife's own scatter with 7 poses)."""
    _, data = _needle_run(100, scenario="paper")
    r = calibrate_needle(data, None, "map")
    jk = pose_jackknife_std(data, None, "map", reference="guide")
    ratio = np.array([jk[n] / r.std[n] for n in NeedleErrors.NAMES])
    assert np.all((0.4 < ratio) & (ratio < 2.0)), ratio


def test_lm_sd_include_the_held_zero_offsets():
    """Probes drawn from the tolerances: lm holds ds and dalpha at 0, which moves dc_x, dc_y by
    ds × the axis tilt. Their sd now carry the held ones' prior (their z-scores stay within 3.5;
    conditional on ds = 0 one was 5.1 over these seeds)."""
    from trusbot.twin.coverage import draw_truth
    z, notes = [], []
    for seed in range(8, 12):
        truth = draw_truth(np.random.default_rng([seed, 1]), serial_rng=np.random.default_rng([seed, 2]))
        robot = simulation_twin("probe", rng=seed, scenario="ideal", truth=truth)
        r = calibrate_probe(run_probe_protocol(robot, probe_protocol(), marker_mm=true_marker_mm(seed)), "lm")
        z.append(_z(r, robot.true_calibration.probe, ("dc_x", "dc_y")))
        notes.append(r.held[0]["note"])
    assert np.max(np.abs(z)) < 3.5, np.round(z, 2)
    assert all("their standard deviations include its prior sd" in n for n in notes)

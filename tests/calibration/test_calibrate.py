import numpy as np
import pytest

from trusbot import StageErrors, TrusbotError
from trusbot.calibration import calibrate_assembly, calibrate_stage, calibration_from_results
from trusbot.kinematics import stage_fk

LS = ["lm", "map"]


def held_out_error(result, truth, joints):
    d = stage_fk(joints, errors=result.parameters) - stage_fk(joints, errors=truth)
    return float(np.sqrt(np.mean(np.sum(d**2, axis=-1))))


@pytest.mark.parametrize("stage", ["top", "bottom"])
@pytest.mark.parametrize("method", LS)
def test_least_squares_recover_truth_within_a_few_std_on_ideal_data(ideal, held_out_joints, stage, method):
    res = calibrate_stage(ideal.stage(stage), method)
    truth = ideal.truth.stage(stage)
    for name in StageErrors.NAMES:
        z = (getattr(res.parameters, name) - getattr(truth, name)) / res.std[name]
        assert abs(z) < 4, f"{name}: {z:.1f} std from the truth"
    assert held_out_error(res, truth, held_out_joints) < 0.005
    assert res.residual_sigma_mm == pytest.approx(0.015, rel=0.15)


def test_lm_std_of_dx_is_sigma_over_root_m(ideal):
    res = calibrate_stage(ideal.top, "lm")
    assert res.std["dx"] == pytest.approx(0.015 / np.sqrt(288), rel=0.2)


@pytest.mark.parametrize("stage", ["top", "bottom"])
def test_infopso_predicts_held_out_within_0_03_mm_and_stays_physical(ideal, held_out_joints, stage):
    res = calibrate_stage(ideal.stage(stage), "infopso", rng=3)
    assert held_out_error(res, ideal.truth.stage(stage), held_out_joints) < 0.03
    assert res.physical and res.parameters.max_length_error_mm() <= 5.0
    assert "sweeps over groups {dtheta1, dtheta2} → {dd1, dr} → {dd2, dx, dy}" in res.message  # no Python repr


@pytest.mark.parametrize("stage", ["top", "bottom"])
def test_on_paper_data_pso_drifts_unphysical_while_infopso_and_map_stay_physical(paper, stage):
    data = paper.stage(stage)
    pso = calibrate_stage(data, "pso", rng=1)
    info = calibrate_stage(data, "infopso", rng=1)
    map_ = calibrate_stage(data, "map")
    assert not pso.physical and pso.parameters.max_length_error_mm() > 10
    assert any("unphysical" in w for w in pso.warnings)
    assert info.physical and map_.physical
    # all fit the data about equally well: the difference is in the parameters
    assert info.average_error_mm == pytest.approx(pso.average_error_mm, rel=0.05)
    assert map_.average_error_mm == pytest.approx(pso.average_error_mm, rel=0.05)
    # and the high-informative parameters agree (the paper's Tables 2-3 observation)
    assert abs(info.parameters.dx - pso.parameters.dx) < 0.05


def test_stochastic_methods_are_deterministic_for_a_seed(ideal):
    a = calibrate_stage(ideal.top, "infopso", rng=7)
    b = calibrate_stage(ideal.top, "infopso", rng=7)
    assert a.parameters == b.parameters


def test_map_warns_about_the_poorly_identified_combination(ideal):
    res = calibrate_stage(ideal.top, "map")
    assert res.warnings and "dr" in res.warnings[0] and "poorly identified" in res.warnings[0]
    assert res.observability.condition_number > 1e3


def test_assembly_step_recovers_offsets(ideal):
    stages = calibration_from_results(calibrate_stage(ideal.top, "map"), calibrate_stage(ideal.bottom, "map"))
    truth = ideal.truth.assembly.as_array()
    for method in ("map", "infopso"):
        res = calibrate_assembly(ideal.assembly, stages, method, rng=0)
        np.testing.assert_allclose(res.parameters.as_array(), truth, atol=0.15)
        assert res.average_error_mm < 0.05 < res.initial_error_mm


def test_unknown_method_is_refused_by_one_config_error_everywhere(ideal):
    from trusbot.calibration import calibrate_probe
    from trusbot.errors import ConfigError
    stages = calibration_from_results(calibrate_stage(ideal.top, "map"), calibrate_stage(ideal.bottom, "map"))
    for call in (lambda: calibrate_stage(ideal.top, "ga"), lambda: calibrate_assembly(ideal.assembly, stages, "ga")):
        with pytest.raises(ConfigError, match="unknown method 'ga': expected one of infopso, pso, lm, map"):
            call()
    with pytest.raises(ConfigError, match="unknown model 'ga': expected one of"):
        calibrate_stage(ideal.top, "map", model="ga")
    with pytest.raises(ConfigError, match="unknown method for a serial part 'ga': expected one of lm, map"):
        calibrate_probe(None, "ga")  # refused before the data is read


def test_robust_map_resists_tracker_outliers():
    from trusbot.calibration import CalibrationOptions
    from trusbot.twin import OpticalTracker, VirtualRobot, run_stage_protocol, single_stage_protocol
    tracker = OpticalTracker(sigma_mm=0.015, outlier_probability=0.05, outlier_sigma_mm=3.0,
                             rng=np.random.default_rng(4))
    robot = VirtualRobot(scenario="ideal", tracker=tracker, rng=4)
    data = run_stage_protocol(robot, "top", single_stage_protocol())
    truth = robot.true_calibration.top
    rng = np.random.default_rng(5)
    th1 = rng.uniform(-np.pi, np.pi, 300)
    held = np.stack([th1, th1 + rng.uniform(0.57, 0.77, 300)], axis=-1)
    plain = calibrate_stage(data, "map")
    robust = calibrate_stage(data, "map", options=CalibrationOptions(robust=True))
    assert held_out_error(robust, truth, held) < 0.5 * held_out_error(plain, truth, held)
    assert robust.residual_sigma_mm < plain.residual_sigma_mm


def test_assembly_step_refuses_a_stage_model_undefined_at_its_poses(ideal):
    from trusbot import Calibration
    bad = Calibration(top=StageErrors(dr=40.0, dd1=-10.0))
    with pytest.raises(TrusbotError, match=r"not defined at \d+ of 141 assembly poses"):
        calibrate_assembly(ideal.assembly, bad, "map")
    from trusbot.calibration import verify
    with pytest.raises(TrusbotError, match="verification poses"):
        verify(ideal.verification, bad)


def test_with_result_replaces_one_part_and_keeps_the_rest(ideal):
    from trusbot import Calibration
    from trusbot.calibration import with_result
    base = Calibration.paper_table5()
    base = Calibration(base.top, base.bottom, base.assembly, meta={"method": {"top": "lm"}, "note": "x"})
    res = calibrate_stage(ideal.bottom, "map")
    cal = with_result(base, "bottom", res)
    assert cal.bottom == res.parameters and cal.top == base.top and cal.assembly == base.assembly
    assert cal.meta["method"] == {"top": "lm", "bottom": "map"} and cal.meta["note"] == "x"
    assert set(cal.meta["std"]) == {"bottom"}
    info = calibrate_stage(ideal.bottom, "infopso", rng=0)
    assert "std" not in with_result(cal, "bottom", info).meta


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_non_finite_fitness_gives_no_result(ideal):
    """Issue 10 item 12: a 1e308 measurement used to print 'inf -> inf mm' with exit 0."""
    import dataclasses

    from trusbot.calibration import calibrate_stage
    from trusbot.errors import TrusbotError
    xy = ideal.top.xy_mm.copy()
    xy[5, 1] = 1e308
    bad = dataclasses.replace(ideal.top, xy_mm=xy)
    with pytest.raises(TrusbotError, match=r"lm: the fitness is not finite"):
        calibrate_stage(bad, "lm")

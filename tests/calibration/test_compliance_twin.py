"""The compliance model on twin data: a load law of another shape, no load, the paper's sizes, use."""

import json

import numpy as np
import pytest
from scipy.optimize import least_squares

from trusbot.calibration import calibrate_stage, with_result
from trusbot.errors import DataFileError
from trusbot.io import read_calibration, write_calibration
from trusbot.kinematics.compliance import compliance_of, deflected_stage_fk
from trusbot.kinematics.stage_fk import stage_fk, stage_jacobian_errors
from trusbot.params import Calibration
from trusbot.planning import plan
from trusbot.protocols import single_stage_protocol
from trusbot.twin.experiments import run_stage_protocol, simulation_twin
from trusbot.twin.robot import VirtualRobot
from trusbot.twin.scenarios import get_scenario


def _stage_data(scenario, stage, seed, protocol=None):
    robot = VirtualRobot(scenario=scenario, rng=seed)
    return run_stage_protocol(robot, stage, protocol or single_stage_protocol())


def _rms(result, data):
    p = deflected_stage_fk(data.joints, errors=result.parameters, compliance=result.compliance)
    return float(np.sqrt(np.mean(np.sum((p - data.xy_mm) ** 2, -1))))


@pytest.mark.parametrize("stage", ["top", "bottom"])
def test_auto_chooses_compliance_on_a_load_law_of_another_shape(stage):
    """issue 23, done when: hardening springs, unequal drives, link bending, a load at -105°."""
    data = _stage_data("load-other", stage, seed=11)
    auto = calibrate_stage(data, "map", model="auto")
    kinematic = calibrate_stage(data, "map", model="kinematic")
    assert auto.model == "compliance" and auto.cross_validation.chosen == "compliance"
    cv = auto.cross_validation.held_out_rms_mm
    assert cv["compliance"] < 0.5 * cv["kinematic"]
    # poses the calibration never saw (another protocol, another twin seed)
    fresh = _stage_data("load-other", stage, seed=12, protocol=single_stage_protocol(traces=7, points=5,
                                                                                      repetitions=1))
    assert _rms(auto, fresh) < 0.5 * _rms(kinematic, fresh)
    # the repeatability (0.1 mm per axis, no backlash in this law) from the replicates, within 25 %
    sigma = get_scenario("load-other").stage(stage).repeatability_mm
    assert np.allclose(kinematic.pure_error_mm, sigma, rtol=0.25)
    assert kinematic.lack_of_fit_p < 1e-6
    assert any("lack of fit" in w and "systematic" in w for w in kinematic.warnings)
    direction = auto.compliance.load_direction_deg
    assert abs(direction - (-105.0)) < 15.0  # the load's direction, found (not assumed -90)


@pytest.mark.parametrize("stage", ["top", "bottom"])
def test_auto_keeps_kinematic_without_a_load(stage):
    # `simulate stage --stage bottom --scenario ideal --seed 0`: the compliance model won by 0.8 %
    # (1e-4 mm) with the paired test alone; a gain under 2 % is not taken (failed before)
    data = run_stage_protocol(simulation_twin(f"stage {stage}", rng=0, scenario="ideal"), stage,
                              single_stage_protocol())
    result = calibrate_stage(data, "map", model="auto")
    assert result.model == "kinematic" and result.compliance is None
    assert "not more than the fold-to-fold noise" in result.model_reason
    assert not result.lack_of_fit.systematic


def test_compliance_with_a_swarm_method_is_refused():
    data = _stage_data("ideal", "top", seed=3)
    with pytest.raises(Exception, match="infopso stays kinematic"):
        calibrate_stage(data, "infopso", model="compliance")


def _errors(stage, seed):
    data = _stage_data("paper-load", stage, seed)
    e0 = np.sqrt(np.mean(np.sum((data.xy_mm - stage_fk(data.joints)) ** 2, -1)))
    sol = least_squares(lambda x: (stage_fk(data.joints, errors=x) - data.xy_mm).ravel(), np.zeros(7),
                        jac=lambda x: stage_jacobian_errors(data.joints, errors=x).reshape(-1, 7),
                        method="lm")
    return e0, np.sqrt(np.mean(np.sum(sol.fun.reshape(-1, 2) ** 2, -1)))


@pytest.mark.parametrize("stage,paper_e0,paper_e1", [("top", 2.778, 1.499), ("bottom", 1.543, 0.975)])
def test_paper_load_scenario_reproduces_tables_2_3(stage, paper_e0, paper_e1):
    e0, e1 = np.array([_errors(stage, seed) for seed in range(4)]).mean(axis=0)
    assert e0 == pytest.approx(paper_e0, rel=0.25)
    assert e1 == pytest.approx(paper_e1, rel=0.25)


def test_paper_load_residual_is_mostly_the_load():
    data = _stage_data("paper-load", "top", seed=5)
    kinematic = calibrate_stage(data, "map")
    compliance = calibrate_stage(data, "map", model="compliance")
    assert kinematic.lack_of_fit.pure_error_total_mm < 0.2 < kinematic.average_error_mm
    assert compliance.average_error_mm < 0.25 * kinematic.average_error_mm


@pytest.fixture(scope="module")
def compliant_calibration():
    cal = Calibration.paper_table5()
    for stage in ("top", "bottom"):
        cal = with_result(cal, stage, calibrate_stage(_stage_data("paper-load", stage, 2), "map",
                                                      model="compliance"))
    return cal


def test_calibration_file_keeps_the_compliance_and_its_covariance(tmp_path, compliant_calibration):
    path = tmp_path / "cal.json"
    write_calibration(path, compliant_calibration)
    back = read_calibration(path)
    for stage in ("top", "bottom"):
        assert compliance_of(back, stage) == compliance_of(compliant_calibration, stage)
        part = back.meta["compliance"][stage]
        assert np.shape(part["covariance"]) == (10, 10) and len(part["names"]) == 10
        assert np.shape(back.meta["covariance"][stage]) == (7, 7)  # the kinematic block, as before
        assert back.meta["lack_of_fit"][stage]["lack_of_fit_p"] >= 0
    doc = json.loads(path.read_text())
    doc.pop("compliance")
    path.write_text(json.dumps(doc))
    assert compliance_of(read_calibration(path), "top") is None  # an old file: kinematic


@pytest.mark.parametrize("part,value,message", [
    ({"parameters": {"cf_x": 0.5}}, None, "beyond the plausible"),
    ({"parameters": {"c_asym": 1.5}}, None, "must lie in"),
    ({"parameters": {"cf_z": 0.0}}, None, "unknown parameter 'cf_z'"),
    ({"parameters": {}, "names": ["a", "b"], "covariance": [[1.0]]}, None, "square list"),
])
def test_a_bad_compliance_part_is_refused(tmp_path, part, value, message):
    path = tmp_path / "cal.json"
    path.write_text(json.dumps({"schema": "trusbot/calibration-1", "compliance": {"top": part}}))
    with pytest.raises(DataFileError, match=message):
        read_calibration(path)


def test_plan_commands_the_deflected_model_onto_the_target(compliant_calibration):
    rigid = Calibration.paper_table5()
    target, entry = np.array([3.0, 4.0, -200.0]), np.array([0.0, 0.0, -140.0])
    compensated = plan(target, entry=entry, calibration=compliant_calibration)  # forward check inside
    plain = plan(target, entry=entry, calibration=rigid)
    assert np.max(np.abs(compensated.joints[2:6] - plain.joints[2:6])) > 1e-4
    from trusbot.kinematics import robot_fk
    assert np.linalg.norm(robot_fk(compensated.joints, calibration=compliant_calibration).needle_tip_mm
                          - target) < 1e-6


def test_paper_load_is_worst_near_the_hinged_circle_centre_as_fig_19():
    """Fig. 19: after the kinematic calibration the top stage is off most near the centre, and more
    than the bottom stage."""
    left = {}
    for stage in ("top", "bottom"):
        data = _stage_data("paper-load", stage, seed=6)
        fit = calibrate_stage(data, "map")
        err = np.linalg.norm(stage_fk(data.joints, errors=fit.parameters) - data.xy_mm, axis=-1)
        radius = np.linalg.norm(stage_fk(data.joints), axis=-1)
        left[stage] = err.mean()
        if stage == "top":
            assert err[radius < 10].mean() > 1.5 * err[radius > 20].mean()
    assert left["top"] > 1.2 * left["bottom"]

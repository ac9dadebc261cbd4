import math

import numpy as np
import pytest
from scipy.optimize import least_squares

from trusbot import ConfigError, RobotGeometry
from trusbot.kinematics import check_joint_limits, stage_fk, stage_ik, stage_jacobian_errors
from trusbot.twin import (OpticalTracker, VirtualRobot, assembly_protocol, get_scenario,
                          run_stage_protocol, single_stage_protocol, verification_protocol)


def test_tracker_noise_matches_configured_sigma():
    tracker = OpticalTracker(sigma_mm=0.015, rng=np.random.default_rng(5))
    readings = tracker.measure(np.zeros((20000, 3)))
    assert np.std(readings, axis=0) == pytest.approx([0.015] * 3, rel=0.03)
    assert np.abs(np.mean(readings, axis=0)).max() < 0.001


def test_tracker_registration_round_trip():
    c, s = math.cos(0.3), math.sin(0.3)
    T = np.array([[c, -s, 0, 100.0], [s, c, 0, -20.0], [0, 0, 1, 1500.0], [0, 0, 0, 1]])
    tracker = OpticalTracker(sigma_mm=0.0, tracker_from_base=T)
    p = np.array([[1.0, 2.0, -30.0]])
    assert not np.allclose(tracker.measure(p), p)
    np.testing.assert_allclose(tracker.measure_in_base(p), p, atol=1e-12)


def test_tracker_outliers_and_validation():
    tracker = OpticalTracker(sigma_mm=0.0, outlier_probability=1.0, outlier_sigma_mm=2.0,
                             rng=np.random.default_rng(0))
    assert np.std(tracker.measure(np.zeros((5000, 3)))) == pytest.approx(2.0, rel=0.05)
    with pytest.raises(ConfigError, match="sigma_mm"):
        OpticalTracker(sigma_mm=-1.0)
    with pytest.raises(ConfigError, match="rigid transform"):
        OpticalTracker(tracker_from_base=np.ones((4, 4)))


def test_single_stage_protocol_has_288_poses_within_limits():
    protocol = single_stage_protocol()
    assert len(protocol) == 288
    sol = stage_ik(protocol.points, branch="negative")
    lo, hi = RobotGeometry().top.delta_limits_rad
    assert np.all((sol.delta_rad > lo) & (sol.delta_rad < hi))
    # every point is visited three times, approached from both sides
    assert np.bincount(protocol.labels["repetition"]).tolist() == [96, 96, 96]


def test_assembly_protocol_has_141_neighbour_pairs_of_21_points():
    protocol = assembly_protocol()
    assert len(protocol) == 141
    assert len(np.unique(protocol.top_points, axis=0)) == 21
    assert np.max(np.abs(protocol.top_points - protocol.bottom_points)) <= 10.0
    for top, bottom in zip(protocol.top_points, protocol.bottom_points):
        q = np.concatenate([[0.5, 0.0], stage_ik(top).joints, stage_ik(bottom).joints, [0.0, 0.0]])
        check_joint_limits(q)


def test_verification_protocol_uses_other_positions():
    cal, ver = assembly_protocol(), verification_protocol()
    overlap = (np.abs(ver.top_points[:, None, :] - cal.top_points[None]).max(-1) < 1e-9).any()
    assert not overlap and len(ver) == 100


def test_unknown_scenario_is_refused():
    with pytest.raises(ConfigError, match="unknown scenario 'real'"):
        get_scenario("real")


def _errors(stage, seed):
    robot = VirtualRobot(scenario="paper", rng=seed)
    data = run_stage_protocol(robot, stage, single_stage_protocol())
    e0 = np.sqrt(np.mean(np.sum((data.xy_mm - stage_fk(data.joints)) ** 2, -1)))
    sol = least_squares(lambda x: (stage_fk(data.joints, errors=x) - data.xy_mm).ravel(), np.zeros(7),
                        jac=lambda x: stage_jacobian_errors(data.joints, errors=x).reshape(-1, 7),
                        method="lm")
    return e0, np.sqrt(np.mean(np.sum(sol.fun.reshape(-1, 2) ** 2, -1))), sol.x


@pytest.mark.parametrize("stage,paper_e0,paper_e1", [("top", 2.778, 1.499), ("bottom", 1.543, 0.975)])
def test_paper_scenario_reproduces_tables_2_3(stage, paper_e0, paper_e1):
    runs = np.array([_errors(stage, seed)[:2] for seed in range(6)])
    e0, e1 = runs.mean(axis=0)
    assert e0 == pytest.approx(paper_e0, rel=0.25)
    assert e1 == pytest.approx(paper_e1, rel=0.25)


def test_ideal_scenario_residual_is_tracker_noise():
    robot = VirtualRobot(scenario="ideal", rng=1)
    data = run_stage_protocol(robot, "top", single_stage_protocol())
    sol = least_squares(lambda x: (stage_fk(data.joints, errors=x) - data.xy_mm).ravel(), np.zeros(7),
                        method="lm")
    rms_axis = np.sqrt(np.mean(sol.fun**2) * len(sol.fun) / (len(sol.fun) - 7))
    assert rms_axis == pytest.approx(0.015, rel=0.15)

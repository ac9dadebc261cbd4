"""The closed loop on the twin: every move safe, the needle seen, the tip brought nearer than open loop."""

import dataclasses
import logging

import numpy as np
import pytest

from trusbot.closed_loop import ClosedLoopOptions, TipFilter, closed_loop_insertion
from trusbot.errors import ConfigError
from trusbot.imaging.planes import ImagePlane
from trusbot.imaging.render import render_frame
from trusbot.planning import plan
from trusbot.safety import INSERTED_TOLERANCE_MM, check_move
from trusbot.tip_filter import curvature_prior
from trusbot.twin.robot import VirtualRobot
from trusbot.twin.tissue import NeedleInTissue, TissueModel
from trusbot.twin.tissue_study import TissueScanner, draw_target, redrawn_covariance, study_budget, tissue_trial

SMALL = ClosedLoopOptions(transverse_lead_mm=25.0, sagittal=ImagePlane("sagittal", 256, 256, 0.4),
                          transverse=ImagePlane("transverse", 256, 256, 0.4, lateral0_mm=-51.2))


def test_closed_loop_brings_a_bending_needle_to_the_target_with_every_move_safe():
    tissue = TissueModel(curvature_per_mm=1 / 700, gland_shift_mm=3.0, gland_length_mm=20.0)
    opened = tissue_trial(5, tissue=tissue, closed=False)
    closed = tissue_trial(5, tissue=tissue, closed=True, options=SMALL)
    r = closed["result"]
    robot = closed["robot"]
    for (_, a), (_, b) in zip(r.moves, r.moves[1:]):
        check_move(a, b, robot.geometry, robot.drive.resolution())
        if max(a[7], b[7]) > INSERTED_TOLERANCE_MM:  # needle in: probe and positioner hold
            assert np.allclose(a[:6], b[:6], atol=1e-9)
    assert sum(s.sagittal_seen for s in r.steps) >= len(r.steps) // 2
    assert any(s.transverse_seen for s in r.steps)
    assert opened["error_mm"] > 1.5  # the bend and the gland's shift, uncorrected
    assert closed["error_mm"] < 1.0 < opened["error_mm"]
    # the loop knows roughly how well it did: its measured error and the truth agree to a millimetre
    assert abs(np.linalg.norm(r.measured_error_mm) - closed["error_mm"]) < 1.0
    assert 0 < r.radius_95_mm < 3.0
    # κ: duty-cycled steering cancels most of the bend it could learn from; what it states holds the truth
    k_prior, sd_prior = curvature_prior(SMALL.curvature_range_per_mm)
    assert abs(r.curvature_per_mm - 1 / 700) < 2.5 * r.curvature_sd_per_mm and r.curvature_sd_per_mm <= sd_prior


def test_tip_filter_update_matches_the_information_form():
    # second law: the Joseph-form update equals the information-form posterior for a full measurement
    P = np.diag([4.0, 1.0, 9.0])
    f = TipFilter(np.zeros(3), P)
    R = np.eye(3) * 0.25
    z = np.array([1.0, -2.0, 0.5])
    f.update(np.eye(3), z, R)
    info = np.linalg.inv(np.linalg.inv(P) + np.linalg.inv(R))
    assert np.allclose(f.P, info) and np.allclose(f.x, info @ np.linalg.inv(R) @ z)
    g = TipFilter(np.zeros(3), P)
    H = np.array([[1.0, 0, 0], [0, 0, 1.0]])
    g.update(H, z[[0, 2]], R[:2, :2])
    assert g.P[1, 1] == 1.0 and g.x[1] == 0.0  # the unseen axis keeps its prior



def test_encoder_update_constrains_along_the_needle_only():
    from trusbot.closed_loop import encoder_update
    d = np.array([0.0, 0.6, -0.8])
    f = TipFilter(np.zeros(3), np.eye(3) * 4.0)
    encoder_update(f, np.array([0.0, 3.0, -4.0]), d, 0.09)  # the model's tip 5 mm along d
    assert f.x @ d == pytest.approx(5.0 * 4.0 / 4.09)  # Kalman gain 4 / (4 + 0.09)
    across = np.array([1.0, 0.0, 0.0])
    assert f.x @ across == 0.0 and across @ f.P @ across == 4.0
    assert d @ f.P @ d == pytest.approx(4.0 * 0.09 / 4.09)


def _rig(seed, tissue, target=None):
    robot = VirtualRobot(scenario="paper", rng=seed)
    robot.home()
    target = draw_target(np.random.default_rng([seed, 2424])) if target is None else np.asarray(target, float)
    needle = NeedleInTissue(robot, tissue, target)
    p = plan(target, geometry=robot.geometry, calibration=robot.truth, current=robot.read_joints())
    return robot, needle, target, study_budget(robot, p)


class NoNeedleScanner(TissueScanner):
    """Frames of the tissue alone: the detectors have nothing to find."""

    def frames(self):
        q = self.needle.robot.read_joints()
        robot = self.needle.robot
        return tuple(render_frame(plane, q[0], q[1], shaft_mm=np.empty((0, 3)), target_mm=self.needle.true_target(),
                                  probe=robot.geometry.probe, errors=robot.true_calibration.probe, rng=self.rng)
                     for plane in (self.options.sagittal, self.options.transverse))


def test_detections_that_fail_are_said_counted_and_widen_the_estimate(caplog):
    # before, a frame without a needle was skipped in silence
    robot, needle, target, budget = _rig(3, TissueModel(1 / 1000, 2.0, 20.0), [2.0, -3.0, -175.0])
    options = dataclasses.replace(SMALL, max_passes=1)
    with caplog.at_level(logging.WARNING, logger="trusbot.closed_loop"):
        r = closed_loop_insertion(needle, NoNeedleScanner(needle, options, rng=np.random.default_rng(1)), target,
                                  robot.truth, budget.covariance_mm2, options=options,
                                  resolution=robot.drive.resolution())
    expected = sum((s.estimate_mm[2] < -140.0 - 5.0) for s in r.steps)  # the tip 5 mm or more in tissue
    assert r.sagittal_missed >= expected - 1 > 3 and r.transverse_missed >= 1
    assert len(r.misses) == r.sagittal_missed + r.transverse_missed + r.rejected
    assert sum("no needle found" in m.message for m in caplog.records) == r.sagittal_missed + r.transverse_missed
    assert not any(s.sagittal_seen or s.transverse_seen for s in r.steps)
    d = r.to_dict()
    assert d["sagittal_missed"] == r.sagittal_missed and d["misses"] == r.misses
    # seen nothing, the loop says it knows only its prior: the 95 % radius is the budget's, not a detection's
    assert r.radius_95_mm > 0.8 * np.sqrt(np.linalg.eigvalsh(budget.covariance_mm2)[1]) * 1.96
    for (_, a), (_, b) in zip(r.moves, r.moves[1:]):
        check_move(a, b, robot.geometry, robot.drive.resolution())


class _SecondPlan(Exception):
    pass


def test_a_reinsertion_aims_by_the_persistent_offset_only(monkeypatch):
    # before, the whole offset seen was cancelled: the next positioner move's fresh random error came on top
    import trusbot.closed_loop as loop
    options = dataclasses.replace(SMALL, max_passes=2, goal_mm=0.05)  # re-insert at the first informed step
    tissue = TissueModel(1 / 1500, 1.0, 20.0)
    shifts = {}
    for name in ("all redrawn", "all persists"):
        aims, seen = [], []

        def recorded(aim, aims=aims, **kw):
            aims.append(np.array(aim, float))
            if len(aims) == 2:
                raise _SecondPlan  # the re-insertion's plan is all this test needs
            return plan(aim, **kw)

        monkeypatch.setattr(loop, "plan", recorded)
        robot, needle, target, budget = _rig(7, tissue, [3.0, 4.0, -180.0])
        scanner = TissueScanner(needle, options, rng=np.random.default_rng(2))
        redrawn = budget.covariance_mm2 if name == "all redrawn" else None
        with pytest.raises(_SecondPlan):
            closed_loop_insertion(needle, scanner, target, robot.truth, budget.covariance_mm2,
                                  redrawn_covariance_mm2=redrawn, options=options,
                                  resolution=robot.drive.resolution(), on_step=seen.append)
        d = np.array([0.0, 0.0, -1.0])
        shift = aims[1] - seen[-1].target_mm  # the aim against the target as the images had it
        shifts[name] = shift - (shift @ d) * d
    assert np.linalg.norm(shifts["all redrawn"]) < 1e-6  # nothing persists: aim at the target itself
    assert np.linalg.norm(shifts["all persists"]) > 0.3  # the line's offset is cancelled


def test_the_loop_refuses_a_covariance_that_is_not_one():
    robot, needle, target, budget = _rig(1, TissueModel.ideal())
    scanner = TissueScanner(needle, SMALL)
    with pytest.raises(ConfigError, match="positive semi-definite 3x3"):
        closed_loop_insertion(needle, scanner, target, robot.truth, -np.eye(3), options=SMALL)
    with pytest.raises(ConfigError, match="goal_mm = 0"):
        dataclasses.replace(SMALL, goal_mm=0.0)
    assert not robot.read_joints()[7]  # nothing moved
    assert np.allclose(redrawn_covariance(budget), budget.contributions["pose_scatter"]
                       + budget.contributions["encoders"])

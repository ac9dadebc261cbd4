"""The closed loop on the twin: every move safe, the needle seen, the tip brought nearer than open loop."""

import numpy as np
import pytest

from trusbot.closed_loop import ClosedLoopOptions, TipFilter
from trusbot.imaging.planes import ImagePlane
from trusbot.safety import INSERTED_TOLERANCE_MM, check_move
from trusbot.twin.tissue import TissueModel
from trusbot.twin.tissue_study import tissue_trial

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

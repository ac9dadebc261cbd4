import numpy as np
import pytest

from trusbot import Calibration
from trusbot.calibration import verify
from trusbot.kinematics import stage_end_points


def test_verification_matches_direct_computation(paper):
    data, cal = paper.verification, paper.truth
    res = verify(data, cal)
    i = 17
    for p, z in enumerate((-140.0, -200.0)):
        s = (z - data.ins_mm[i, 2]) / (data.tip_mm[i, 2] - data.ins_mm[i, 2])
        measured = data.ins_mm[i] + s * (data.tip_mm[i] - data.ins_mm[i])
        t1, t2 = stage_end_points(data.joints[i], calibration=cal)
        s = (z - t1[2]) / (t2[2] - t1[2])
        model = t1 + s * (t2 - t1)
        assert res.modified_each_mm[p, i] == pytest.approx(np.linalg.norm(model - measured), abs=1e-12)
    assert res.reduction[1] == pytest.approx(
        (res.original_error_mm[1] - res.modified_error_mm[1]) / res.original_error_mm[1])


def test_truth_verifies_to_tracker_noise_on_ideal_data(ideal):
    res = verify(ideal.verification, ideal.truth)
    assert max(res.modified_error_mm) < 0.05
    assert min(res.original_error_mm) > 1.0


def test_zero_calibration_has_no_reduction(ideal):
    res = verify(ideal.verification, Calibration())
    assert res.reduction == [0.0, 0.0]

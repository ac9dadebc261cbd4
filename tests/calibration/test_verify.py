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


def test_fig19_groups_at_the_insertion_plane_follow_the_bottom_stage_positions(paper):
    result = verify(paper.verification, paper.truth)
    groups = result.groups(0)
    # the verification grid (4 × 4, 10-mm pitch, centred) has bottom points at three radii
    assert [g.label for g in groups] == ["7.1", "15.8", "21.2"]
    assert sum(g.original_mm.size for g in groups) == len(paper.verification)
    far = result.groups(1)
    assert all("–" in g.label for g in far)
    assert sum(g.modified_mm.size for g in far) == len(paper.verification)


def test_error_group_flags_compare_medians_and_spreads():
    from trusbot.calibration.verify import ErrorGroup
    g = ErrorGroup("x", np.array([1.0, 2.0, 3.0, 4.0]), np.array([0.5, 0.6, 3.0, 3.5]))
    assert g.lower and not g.tighter
    d = g.to_dict()
    assert d["n"] == 4 and d["original_median_mm"] == 2.5 and d["modified_median_mm"] == pytest.approx(1.8)

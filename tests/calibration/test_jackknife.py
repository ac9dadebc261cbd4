"""The leave-one-group-out standard deviations (calibration/jackknife.py) against closed forms."""

import numpy as np

from trusbot.calibration.jackknife import MIN_GROUPS, leave_one_group_out_std, positioner_pose_groups


def test_the_jackknife_of_a_mean_is_its_standard_error():
    # for the mean, x_(g) − x̄ = −(x_g − mean)/(K − 1), so the jackknife sd is exactly s/√K
    rng = np.random.default_rng(3)
    values = rng.normal(size=(9, 2)) * [1.0, 30.0]
    groups = np.arange(9)
    std = leave_one_group_out_std(groups, lambda keep: values[keep].mean(axis=0))
    assert std is not None
    np.testing.assert_allclose(std, values.std(axis=0, ddof=1) / np.sqrt(9), rtol=1e-12)


def test_each_refit_leaves_out_exactly_one_whole_group():
    groups = np.array([0, 0, 1, 2, 2, 2, 3, 1])
    masks = []
    leave_one_group_out_std(groups, lambda keep: masks.append(keep.copy()) or np.zeros(1))
    assert [np.flatnonzero(~m).tolist() for m in masks] == [[0, 1], [2, 7], [3, 4, 5], [6]]


def test_too_few_groups_give_none_without_refitting():
    calls = []
    groups = np.arange(MIN_GROUPS - 1)
    assert leave_one_group_out_std(groups, lambda keep: calls.append(1) or np.zeros(1)) is None
    assert calls == []
    assert leave_one_group_out_std(np.zeros(0, int), lambda keep: np.zeros(1)) is None


def test_poses_are_the_same_four_joints_to_a_microradian():
    base = np.array([[0.1, 0.2, 0.3, 0.4], [0.5, 0.6, 0.7, 0.8]])
    joints = np.concatenate([base, base + 3e-7, base[:1] + 1e-5])
    groups = positioner_pose_groups(joints)
    assert groups[0] == groups[2] and groups[1] == groups[3]
    assert len({groups[0], groups[1], groups[4]}) == 3

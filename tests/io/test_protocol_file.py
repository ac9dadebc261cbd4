import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from trusbot import DataFileError
from trusbot.io import read_stage_poses, stage_pose_columns, write_table

finite = st.floats(-3.0, 3.0, allow_nan=False, width=64)


@settings(max_examples=25, deadline=None)
@given(joints=arrays(float, st.tuples(st.integers(1, 6), st.just(2)), elements=finite),
       approach=st.floats(0.0, 0.2, allow_nan=False))
def test_pose_file_round_trip(tmp_path_factory, joints, approach):
    path = tmp_path_factory.mktemp("poses") / "p.csv"
    write_table(path, stage_pose_columns(joints, joints * 10.0, approach))
    poses = read_stage_poses(path)
    assert poses.points is None and len(poses) == len(joints)
    np.testing.assert_array_equal(poses.joints, joints)  # floats are written exactly
    assert poses.approach_rad == approach


def test_points_only_file_gives_targets(tmp_path):
    path = tmp_path / "t.csv"
    path.write_text("x_mm,y_mm\n1.5,2\n-3,4\n")
    poses = read_stage_poses(path)
    assert poses.joints is None
    np.testing.assert_array_equal(poses.points, [[1.5, 2.0], [-3.0, 4.0]])


@pytest.mark.parametrize("text,match", [
    ("theta1_rad,theta2_rad,approach_rad\n0.1,0.2,0.01\n0.1,0.2,0.02\n", "one value >= 0"),
    ("theta1_rad,theta2_rad,approach_rad\n0.1,0.2,-0.01\n", "one value >= 0"),
    ("a,b\n1,2\n", "missing column 'x_mm'"),
])
def test_bad_pose_files(tmp_path, text, match):
    path = tmp_path / "p.csv"
    path.write_text(text)
    with pytest.raises(DataFileError, match=match):
        read_stage_poses(path)

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trusbot import JointLimitError, UnreachableError
from trusbot.kinematics.probe import (base_to_sagittal, base_to_transverse,
                                      probe_joints_for_target, sagittal_to_base, transverse_to_base)


@settings(max_examples=100, deadline=None)
@given(u=st.floats(0, 60), v=st.floats(0, 60), rot=st.floats(-1.5, 1.5), trans=st.floats(-50, 100))
def test_sagittal_image_round_trip(u, v, rot, trans):
    p = sagittal_to_base(u, v, rot, trans)
    uu, vv, off = base_to_sagittal(p, rot, trans)
    assert uu == pytest.approx(u, abs=1e-9) and vv == pytest.approx(v, abs=1e-9)
    assert off == pytest.approx(0.0, abs=1e-9)


@settings(max_examples=100, deadline=None)
@given(a=st.floats(-40, 40), b=st.floats(0, 60), rot=st.floats(-1.5, 1.5), trans=st.floats(-50, 100))
def test_transverse_image_round_trip(a, b, rot, trans):
    p = transverse_to_base(a, b, rot, trans)
    aa, bb, off = base_to_transverse(p, rot, trans)
    assert aa == pytest.approx(a, abs=1e-9) and bb == pytest.approx(b, abs=1e-9)
    assert off == pytest.approx(0.0, abs=1e-9)


def test_probe_joints_put_target_in_both_planes():
    target = np.array([12.0, 5.0, -190.0])
    rot, trans = probe_joints_for_target(target)
    _, v, off_sag = base_to_sagittal(target, rot, trans)
    _, _, off_tr = base_to_transverse(target, rot, trans)
    assert v > 0 and abs(off_sag) < 1e-9 and abs(off_tr) < 1e-9


def test_probe_refuses_target_below_axis_and_on_axis():
    with pytest.raises(JointLimitError, match="probe_rotation_rad"):
        probe_joints_for_target([0.0, -80.0, -190.0])
    with pytest.raises(UnreachableError, match="on the probe axis"):
        probe_joints_for_target([0.0, -45.0, -190.0])
    with pytest.raises(JointLimitError, match="probe_translation_mm = -55.000"):
        probe_joints_for_target([0.0, 0.0, -90.0])
    assert math.isfinite(probe_joints_for_target([0.0, 0.0, -190.0])[1])

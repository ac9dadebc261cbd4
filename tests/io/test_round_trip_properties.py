"""Property tests: measurement CSV and calibration JSON files read back what was written."""

import math
import uuid

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from trusbot import AssemblyErrors, Calibration, DataFileError, StageErrors
from trusbot.io import (AssemblyData, StageData, measurement_tags, read_assembly_csv,
                        read_calibration, read_stage_csv, write_assembly_csv, write_calibration,
                        write_stage_csv)
from trusbot.kinematics.stage_fk import stage_fk
from trusbot.params import RobotGeometry
from trusbot.tolerances import CalibrationBounds, check_calibration

SETTINGS = settings(max_examples=40, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])
DELTA_LOW, DELTA_HIGH = (math.radians(30.0), math.radians(50.0))
BOUNDS = CalibrationBounds.from_tolerances()


def _fresh(folder, name):
    """A path no earlier example used (``tmp_path`` is shared by one test's examples)."""
    return folder / f"{uuid.uuid4().hex}-{name}"


@st.composite
def stage_joints(draw, n_min=7, n_max=20):
    """Joints (N, 2) rad with Δ inside the design limits, θ1 within one turn."""
    n = draw(st.integers(n_min, n_max))
    theta1 = draw(st.lists(st.floats(-math.pi, math.pi), min_size=n, max_size=n))
    delta = draw(st.lists(st.floats(DELTA_LOW, DELTA_HIGH), min_size=n, max_size=n))
    theta1 = np.array(theta1)
    return np.column_stack([theta1, theta1 + np.array(delta)])


@SETTINGS
@given(joints=stage_joints(), stage=st.sampled_from(["top", "bottom"]),
       protocol=st.sampled_from(["radial", "pairs", "my poses.csv"]), seed=st.integers(0, 2**32 - 1))
def test_stage_csv_round_trip_keeps_joints_points_and_tag_line(tmp_path, joints, stage, protocol, seed):
    noise = np.random.default_rng(seed).normal(scale=0.05, size=joints.shape)
    data = StageData(joints, stage_fk(joints) + noise)
    path = _fresh(tmp_path, "stage.csv")
    tags = measurement_tags("stage", stage=stage, protocol=protocol)
    write_stage_csv(path, data, tags=tags)
    assert path.read_text().splitlines()[0].startswith("# trusbot: kind=stage stage=" + stage)
    back = read_stage_csv(path, stage=stage)
    np.testing.assert_array_equal(back.joints, data.joints)
    np.testing.assert_array_equal(back.xy_mm, data.xy_mm)
    assert back.tags == tags and back.tags["protocol"] == "_".join(protocol.split())


@SETTINGS
@given(top=stage_joints(6, 15), seed=st.integers(0, 2**32 - 1))
def test_assembly_csv_round_trip_keeps_every_column_and_tag_line(tmp_path, top, seed):
    rng = np.random.default_rng(seed)
    n = top.shape[0]
    theta_b1 = rng.uniform(-math.pi, math.pi, n)
    bottom = np.column_stack([theta_b1, theta_b1 + rng.uniform(DELTA_LOW, DELTA_HIGH, n)])
    g = RobotGeometry()
    t1 = np.column_stack([stage_fk(top, g.top), np.full(n, g.z_t_mm)])
    ins = np.column_stack([stage_fk(bottom, g.bottom), np.full(n, g.z_b_mm)])  # T2, tracked
    ins += rng.normal(scale=0.05, size=(n, 3))
    tip = ins + 0.5 * (ins - t1)  # a point on the needle line T1 → T2, beyond T2
    data = AssemblyData(np.column_stack([top, bottom]), ins, tip,
                        extra={"note": [f"row {i}" for i in range(n)]})
    path = _fresh(tmp_path, "assembly.csv")
    tags = measurement_tags("assembly", protocol="verification")
    write_assembly_csv(path, data, tags=tags)
    assert path.read_text().splitlines()[0] == "# trusbot: kind=assembly protocol=verification"
    back = read_assembly_csv(path)
    np.testing.assert_array_equal(back.joints, data.joints)
    np.testing.assert_array_equal(back.ins_mm, data.ins_mm)
    np.testing.assert_array_equal(back.tip_mm, data.tip_mm)
    assert back.extra == data.extra and back.tags == tags


def _within(bounds: dict[str, float], names):
    return st.tuples(*[st.floats(-bounds[n], bounds[n]) for n in names])


@SETTINGS
@given(top=_within(BOUNDS.stage, StageErrors.NAMES), bottom=_within(BOUNDS.stage, StageErrors.NAMES),
       assembly=_within(BOUNDS.assembly, AssemblyErrors.NAMES))
def test_calibration_json_round_trip_within_plausibility_bounds(tmp_path, top, bottom, assembly):
    cal = Calibration(StageErrors(*top), StageErrors(*bottom), AssemblyErrors(*assembly),
                      meta={"method": "map"})
    path = _fresh(tmp_path, "cal.json")
    try:
        check_calibration(cal)
    except DataFileError:
        # within every single bound but an impossible mechanism together: refused, nothing written
        try:
            write_calibration(path, cal)
        except DataFileError as exc:
            assert "not written" in str(exc)
        else:
            raise AssertionError("an implausible calibration was written")
        assert not path.exists()
        return
    write_calibration(path, cal)
    back = read_calibration(path)
    assert back == cal
    np.testing.assert_array_equal(back.top.as_array(), cal.top.as_array())
    assert back.meta["method"] == "map"


@SETTINGS
@given(top=_within({n: 0.3 * v for n, v in BOUNDS.stage.items()}, StageErrors.NAMES),
       bottom=_within({n: 0.3 * v for n, v in BOUNDS.stage.items()}, StageErrors.NAMES),
       assembly=_within(BOUNDS.assembly, AssemblyErrors.NAMES))
def test_calibration_json_round_trip_of_three_sigma_errors_is_exact(tmp_path, top, bottom, assembly):
    cal = Calibration(StageErrors(*top), StageErrors(*bottom), AssemblyErrors(*assembly))
    path = _fresh(tmp_path, "cal.json")
    write_calibration(path, cal)
    assert read_calibration(path) == cal

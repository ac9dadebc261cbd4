"""Probe and needle measurement files: round trips, tags, and bad files named by line and column."""

import math

import numpy as np
import pytest

from trusbot import ConfigError, DataFileError
from trusbot.io import (NeedleData, ProbeData, StageData, measurement_tags, read_needle_csv, read_probe_csv,
                        read_stage_csv, write_needle_csv, write_probe_csv, write_stage_csv)
from trusbot.io.table import format_table
from trusbot.kinematics.assembly import needle_axis, stage_end_points
from trusbot.protocols import needle_protocol, probe_protocol


def _probe_data(n=12) -> ProbeData:
    q = probe_protocol(rotations=4, translations=3, repetitions=1).joints[:n]
    tip = np.column_stack([np.zeros(len(q)), np.full(len(q), -45.0), -150.0 - q[:, 1]])
    marker = tip + np.column_stack([25 * np.cos(q[:, 0]), 25 * np.sin(q[:, 0]), np.full(len(q), 40.0)])
    return ProbeData(q, marker, {"note": [f"r{i}" for i in range(len(q))]})


def _needle_data() -> NeedleData:
    p = needle_protocol(poses=2, depths=3, rotations=2)
    positioner = np.repeat(p.positioner_joints(), 6, axis=0)
    k, depth, rot = p.rows()
    t1, t2 = stage_end_points(positioner)
    tip = t2 + needle_axis(t1, t2) * depth[:, None]
    return NeedleData(positioner, np.column_stack([rot, depth]), tip)


def test_probe_round_trip_keeps_tags_extra_columns_and_exact_floats(tmp_path):
    data = _probe_data()
    path = tmp_path / "p.csv"
    write_probe_csv(path, data, tags=measurement_tags("probe", protocol="grid", marker_x_mm="25.0"))
    assert path.read_text().splitlines()[0] == "# trusbot: kind=probe protocol=grid marker_x_mm=25.0"
    back = read_probe_csv(path)
    np.testing.assert_array_equal(back.joints, data.joints)
    np.testing.assert_array_equal(back.marker_mm, data.marker_mm)
    assert back.extra == data.extra and back.tags["kind"] == "probe"


def test_needle_round_trip(tmp_path):
    data = _needle_data()
    path = tmp_path / "n.csv"
    write_needle_csv(path, data, tags=measurement_tags("needle"))
    back = read_needle_csv(path)
    np.testing.assert_array_equal(back.positioner, data.positioner)
    np.testing.assert_array_equal(back.needle, data.needle)
    np.testing.assert_array_equal(back.tip_mm, data.tip_mm)


def test_a_file_of_another_kind_is_refused(tmp_path):
    """The tag says what a file holds: a needle (or stage) file with the probe columns too is
    refused by the probe reader, and the reverse."""
    n = len(_needle_data())
    cols = _needle_data().columns()
    cols.update({"probe_rotation_rad": np.zeros(n), "probe_translation_mm": np.zeros(n),
                 "marker_x_mm": np.zeros(n), "marker_y_mm": np.full(n, -45.0),
                 "marker_z_mm": np.full(n, -150.0)})
    both = tmp_path / "both.csv"
    both.write_text(format_table(cols, measurement_tags("needle")))
    assert len(read_needle_csv(both)) == n
    with pytest.raises(DataFileError, match="holds needle measurements .* not probe measurements") as info:
        read_probe_csv(both)
    assert info.value.column == "kind"
    both.write_text(format_table(cols, measurement_tags("probe")))
    assert len(read_probe_csv(both)) == n
    with pytest.raises(DataFileError, match="holds probe measurements .* not needle measurements"):
        read_needle_csv(both)
    cols = _probe_data(8).columns()
    cols.update({"theta1_rad": np.zeros(8), "theta2_rad": np.full(8, 0.7), "x_mm": np.zeros(8),
                 "y_mm": np.zeros(8)})
    both.write_text(format_table(cols, measurement_tags("probe")))
    with pytest.raises(DataFileError, match="holds probe measurements"):
        read_stage_csv(both, stage="top")
    stage = tmp_path / "s.csv"
    write_stage_csv(stage, StageData(np.array([[0.0, 0.7]] * 8), np.zeros((8, 2))),
                    tags=measurement_tags("stage", stage="top"))
    with pytest.raises(DataFileError, match="missing column 'probe_rotation_rad'"):
        read_probe_csv(stage)


def _probe_text(edit=None) -> str:
    data = _probe_data()
    cols = {k: list(v) for k, v in data.columns().items()}
    if edit:
        edit(cols)
    return format_table(cols)


@pytest.mark.parametrize("edit,line,column,match", [
    (lambda c: c["marker_y_mm"].__setitem__(3, "abc"), 5, "marker_y_mm", "'abc' is not a number"),
    (lambda c: c["marker_z_mm"].__setitem__(0, "nan"), 2, "marker_z_mm", "not a finite number"),
    (lambda c: c["probe_rotation_rad"].__setitem__(2, 45.0), 4, "probe_rotation_rad", "looks like degrees"),
    (lambda c: c["probe_rotation_rad"].__setitem__(2, 1.7), 4, "probe_rotation_rad", "outside its limits"),
    (lambda c: c["probe_translation_mm"].__setitem__(6, 120.0), 8, "probe_translation_mm",
     "by 20 mm"),
    (lambda c: c["marker_x_mm"].__setitem__(5, 1e6), 7, "marker_x_mm", "from the probe tip"),
])
def test_bad_probe_files_name_the_line_and_column(tmp_path, edit, line, column, match):
    path = tmp_path / "bad.csv"
    path.write_text(_probe_text(edit))
    with pytest.raises(DataFileError, match=match) as info:
        read_probe_csv(path)
    assert (info.value.line, info.value.column) == (line, column)


def test_probe_file_missing_column_and_too_few_rows(tmp_path):
    path = tmp_path / "bad.csv"
    path.write_text(_probe_text(lambda c: c.pop("marker_z_mm")))
    with pytest.raises(DataFileError, match="missing column 'marker_z_mm'") as info:
        read_probe_csv(path)
    assert info.value.line == 1
    short = ProbeData(_probe_data().joints[:3], _probe_data().marker_mm[:3])
    write_probe_csv(path, short)
    with pytest.raises(DataFileError, match="3 rows of probe measurements; at least 4"):
        read_probe_csv(path)


def _needle_text(edit) -> str:
    cols = {k: list(v) for k, v in _needle_data().columns().items()}
    edit(cols)
    return format_table(cols)


@pytest.mark.parametrize("edit,line,column,match", [
    (lambda c: c["needle_insertion_mm"].__setitem__(4, 130.0), 6, "needle_insertion_mm", "by 30 mm"),
    (lambda c: c["needle_insertion_mm"].__setitem__(1, -5.0), 3, "needle_insertion_mm", "outside its limits"),
    (lambda c: c["needle_rotation_rad"].__setitem__(0, 90.0), 2, "needle_rotation_rad", "looks like degrees"),
    (lambda c: c["theta_b2_rad"].__setitem__(2, c["theta_b1_rad"][2] + math.radians(40.0) * 180 / math.pi),
     4, "theta_b2_rad", "looks like degrees"),
    (lambda c: c["tip_y_mm"].__setitem__(7, c["tip_y_mm"][7] + 80.0), 9, "tip_y_mm",
     "from where the design model puts it"),
    (lambda c: c["tip_x_mm"].__setitem__(3, "inf"), 5, "tip_x_mm", "not a finite number"),
])
def test_bad_needle_files_name_the_line_and_column(tmp_path, edit, line, column, match):
    path = tmp_path / "bad.csv"
    path.write_text(_needle_text(edit))
    with pytest.raises(DataFileError, match=match) as info:
        read_needle_csv(path)
    assert (info.value.line, info.value.column) == (line, column)


def test_a_needle_point_within_the_margin_is_accepted(tmp_path):
    """The plausibility bound is the model's tip ± 50 mm: a 10 mm calibration error passes."""
    path = tmp_path / "ok.csv"
    path.write_text(_needle_text(lambda c: c["tip_y_mm"].__setitem__(7, c["tip_y_mm"][7] + 10.0)))
    assert len(read_needle_csv(path)) == 12


def test_needle_round_trip_with_the_measured_guide_line(tmp_path):
    """The optional guide columns (T2 and the guide point 70 mm beyond it) are written after the
    tip and read back exactly; a file without them reads as before (no guide)."""
    data = _needle_data()
    t1, t2 = stage_end_points(data.positioner)
    guide = t2 + needle_axis(t1, t2) * 70.0
    with_guide = NeedleData(data.positioner, data.needle, data.tip_mm, ins_mm=t2, guide_mm=guide)
    path = tmp_path / "g.csv"
    write_needle_csv(path, with_guide, tags=measurement_tags("needle"))
    header = path.read_text().splitlines()[1].split(",")
    assert header[9:] == ["ins_x_mm", "ins_y_mm", "ins_z_mm", "guide_x_mm", "guide_y_mm", "guide_z_mm"]
    back = read_needle_csv(path)
    assert back.has_guide and back.extra == {}
    np.testing.assert_array_equal(back.ins_mm, t2)
    np.testing.assert_array_equal(back.guide_mm, guide)
    write_needle_csv(path, data)
    assert not read_needle_csv(path).has_guide
    with pytest.raises(ConfigError, match="both ins_mm and guide_mm"):
        NeedleData(data.positioner, data.needle, data.tip_mm, ins_mm=t2)


def test_needle_tips_are_judged_against_the_calibrated_positioner(tmp_path):
    """A robot whose stage planes sit 45 mm lower than designed (9 tolerances) and whose link
    lengths are 1-2 tolerances off (a plausible calibration) puts its tips 49-76 mm off the
    design: refused against the design, accepted against its own calibration (``calibrate
    needle --params``), and a tip 60 mm off that calibration is still refused."""
    from trusbot.params import AssemblyErrors, Calibration, StageErrors
    from trusbot.tolerances import check_calibration
    cal = Calibration(top=StageErrors(dr=3.0, dd1=-2.0, dx=4.0), bottom=StageErrors(dr=-3.0, dd1=2.0, dy=-4.0),
                      assembly=AssemblyErrors(dx_b=3.0, dz_t=-45.0, dz_b=-45.0))
    check_calibration(cal)  # a calibration file may hold it
    data = _needle_data()
    t1, t2 = stage_end_points(data.positioner, calibration=cal)
    tip = t2 + needle_axis(t1, t2) * data.needle[:, 1:]
    path = tmp_path / "far.csv"
    write_needle_csv(path, NeedleData(data.positioner, data.needle, tip), tags=measurement_tags("needle"))
    with pytest.raises(DataFileError, match="from where the design model puts it"):
        read_needle_csv(path)
    assert len(read_needle_csv(path, calibration=cal)) == len(tip)
    moved = tip.copy()
    moved[4, 0] += 60.0
    write_needle_csv(path, NeedleData(data.positioner, data.needle, moved), tags=measurement_tags("needle"))
    with pytest.raises(DataFileError, match=r"from where the calibrated positioner \(--params\) puts it"):
        read_needle_csv(path, calibration=cal)

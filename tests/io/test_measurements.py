import numpy as np
import pytest

from trusbot import DataFileError
from trusbot.io import (AssemblyData, StageData, read_assembly_csv, read_stage_csv,
                        write_assembly_csv, write_stage_csv)

GOOD = "theta1_rad,theta2_rad,x_mm,y_mm,note\n" + "".join(
    f"{0.1 * i},{0.1 * i + 0.7},{i}.5,-{i},row{i}\n" for i in range(8))


def test_stage_round_trip_keeps_extra_columns_and_exact_floats(tmp_path):
    path = tmp_path / "s.csv"
    path.write_text(GOOD)
    data = read_stage_csv(path)
    assert len(data) == 8 and data.extra["note"][3] == "row3"
    out = tmp_path / "o.csv"
    write_stage_csv(out, data)
    back = read_stage_csv(out)
    np.testing.assert_array_equal(back.joints, data.joints)
    assert back.extra == data.extra


def test_assembly_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    th = rng.uniform(-1, 1, (7, 2))
    joints = np.column_stack([th[:, 0], th[:, 0] + 0.7, th[:, 1], th[:, 1] + 0.6])
    ins = rng.normal(size=(7, 3)) + [0.0, 0.0, -130.0]
    data = AssemblyData(joints, ins, ins + rng.normal(size=(7, 3)) + [0.0, 0.0, -70.0])
    path = tmp_path / "a.csv"
    write_assembly_csv(path, data)
    back = read_assembly_csv(path)
    np.testing.assert_array_equal(back.tip_mm, data.tip_mm)


def _bad(text):
    return text


@pytest.mark.parametrize("text,match", [
    ("", r"line 1: the file is empty"),
    ("theta1_rad,x_mm,y_mm\n1,2,3\n", r"line 1, column 'theta2_rad': missing column"),
    (GOOD.replace("0.5,-0", "abc,-0", 1), r"line 2, column 'x_mm': 'abc' is not a number"),
    (GOOD.replace("1.5,-1", "nan,-1", 1), r"line 3, column 'x_mm': nan is not a finite number"),
    (GOOD.replace("2.5,-2", "inf,-2", 1), r"line 4, column 'x_mm': inf is not a finite number"),
    (GOOD.replace("0.30000000000000004,1.0", "17.2,57.3", 1), (
        r"line 5, column 'theta2_rad': the stage Δ = theta2_rad − theta1_rad = 40.1 looks like degrees")),
    (GOOD.replace(",row5", "", 1), r"line 7: row has 4 fields, the header has 5"),
    ("theta1_rad,theta2_rad,x_mm,y_mm\n0,0.7,1,1\n", r"1 rows of stage measurements; at least 7 are needed"),
])
def test_bad_stage_files_name_line_and_column(tmp_path, text, match):
    path = tmp_path / "s.csv"
    path.write_text(text)
    with pytest.raises(DataFileError, match=match):
        read_stage_csv(path)


def test_blank_lines_keep_line_numbers(tmp_path):
    path = tmp_path / "s.csv"
    lines = GOOD.splitlines()
    lines.insert(2, "")
    lines[4] = lines[4].replace("2.5", "zz")
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataFileError, match=r"line 5, column 'x_mm'"):
        read_stage_csv(path)


def test_missing_file_and_binary_file(tmp_path):
    with pytest.raises(DataFileError, match="cannot read"):
        read_stage_csv(tmp_path / "none.csv")
    (tmp_path / "b.csv").write_bytes(b"\xff\xfe\x00\x81")
    with pytest.raises(DataFileError, match="line 1: byte 0xff at column 1 is not UTF-8"):
        read_stage_csv(tmp_path / "b.csv")


def test_stage_subset():
    d = StageData(np.arange(8.0).reshape(4, 2), np.ones((4, 2)), {"k": list("abcd")})
    s = d.subset(np.array([0, 2]))
    assert s.extra["k"] == ["a", "c"] and s.joints.shape == (2, 2)


# --------------------------------------------- radians judged by Δ (issue 10 item 11)
def _stage_text(rows):
    return "theta1_rad,theta2_rad,x_mm,y_mm\n" + "".join(f"{a},{b},{x},{y}\n" for a, b, x, y in rows)


def test_a_disc_just_past_one_turn_is_valid(tmp_path):
    rows = [(5.6, 6.285, -20.0, 3.0)] + [(0.1 * i, 0.1 * i + 0.7, -10.0, 1.0) for i in range(7)]
    path = tmp_path / "s.csv"
    path.write_text(_stage_text(rows))
    assert read_stage_csv(path).joints[0].tolist() == [5.6, 6.285]


def test_delta_outside_the_limits_is_its_own_error_naming_the_row(tmp_path):
    rows = [(0.1 * i, 0.1 * i + 0.7, -10.0, 1.0) for i in range(8)]
    rows[3] = (0.3, 0.3 + 1.2, -10.0, 1.0)
    path = tmp_path / "s.csv"
    path.write_text(_stage_text(rows))
    with pytest.raises(DataFileError, match=r"line 5, column 'theta2_rad': the stage Δ = .* = 1.2 rad "
                                            r"\(68.755°\) is outside the Δ limits .* by 18.755°"):
        read_stage_csv(path)


def test_degrees_are_told_by_delta_even_within_2pi(tmp_path):
    # θ = 1°, 5° ... with Δ = 35 looks like degrees although every value is below 2π ... in rad:
    rows = [(2.0 + 0.1 * i, 2.0 + 0.1 * i + 0.7, -10.0, 1.0) for i in range(8)]
    rows[2] = (10.0, 45.0, -10.0, 1.0)
    path = tmp_path / "s.csv"
    path.write_text(_stage_text(rows))
    with pytest.raises(DataFileError, match=r"line 4, column 'theta2_rad': .*= 35 looks like degrees"):
        read_stage_csv(path)


def test_assembly_delta_is_judged_per_stage(tmp_path):
    data = _assembly()
    joints = data.joints.copy()
    joints[2, 3] = joints[2, 2] + 0.2
    path = tmp_path / "a.csv"
    write_assembly_csv(path, AssemblyData(joints, data.ins_mm, data.tip_mm))
    with pytest.raises(DataFileError, match=r"line 4, column 'theta_b2_rad': the bottom stage Δ"):
        read_assembly_csv(path)


# --------------------------------------------- non-physical values (issue 10 item 12)
def test_absurd_position_is_refused_with_its_line(tmp_path):
    rows = [(0.1 * i, 0.1 * i + 0.7, -10.0, 1.0) for i in range(8)]
    rows[4] = (0.4, 1.1, -10.0, 1e308)
    path = tmp_path / "s.csv"
    path.write_text(_stage_text(rows))
    with pytest.raises(DataFileError, match=r"line 6, column 'y_mm': .* is 1e\+308 mm; this robot can "
                                            r"measure at most 84.896 mm"):
        read_stage_csv(path)


def _assembly(n=7):
    rng = np.random.default_rng(1)
    th = rng.uniform(-1, 1, (n, 2))
    joints = np.column_stack([th[:, 0], th[:, 0] + 0.7, th[:, 1], th[:, 1] + 0.6])
    ins = rng.normal(size=(n, 3)) + [0.0, 0.0, -130.0]
    return AssemblyData(joints, ins, ins + [1.0, 0.0, -70.0])


@pytest.mark.parametrize("field,row,value,match", [
    ("ins_mm", (3, 1), 1e308, r"line 5, column 'ins_x_mm': the distance of T2"),
    ("ins_mm", (2, 2), 0.0, r"line 4, column 'ins_z_mm': .*bottom stage plane"),
    ("tip_mm", (1, 2), -1e9, r"line 3, column 'tip_z_mm': the distance from T2 to the needle point"),
    ("tip_mm", (1, 2), -100.0, r"line 3, column 'tip_z_mm': the needle point .* is not below T2"),
    ("tip_mm", (0, 0), 120.0, r"line 2, column 'tip_x_mm': the measured needle line is tilted"),
])
def test_absurd_assembly_values_are_refused(tmp_path, field, row, value, match):
    data = _assembly()
    arrays = {"ins_mm": data.ins_mm.copy(), "tip_mm": data.tip_mm.copy()}
    arrays[field][row] = value
    path = tmp_path / "a.csv"
    write_assembly_csv(path, AssemblyData(data.joints, arrays["ins_mm"], arrays["tip_mm"]))
    with pytest.raises(DataFileError, match=match):
        read_assembly_csv(path)


# --------------------------------------------- stage tag (issue 10 item 9)
def test_stage_tag_is_written_read_and_checked(tmp_path):
    from trusbot.io import measurement_tags
    data = read_stage_csv(_write(tmp_path, GOOD))
    path = tmp_path / "bottom.csv"
    write_stage_csv(path, data, tags=measurement_tags("stage", stage="bottom", protocol="radial"))
    assert path.read_text().splitlines()[0] == "# trusbot: kind=stage stage=bottom protocol=radial"
    back = read_stage_csv(path, stage="bottom")
    assert back.tags == {"kind": "stage", "stage": "bottom", "protocol": "radial"}
    with pytest.raises(DataFileError, match=r"holds measurements of the bottom stage .* not of the top stage"):
        read_stage_csv(path, stage="top")
    # line numbers stay the file's own: the header is line 2 here
    text = path.read_text().splitlines()
    text[4] = text[4].replace(text[4].split(",")[2], "zz", 1)
    path.write_text("\n".join(text) + "\n")
    with pytest.raises(DataFileError, match=r"line 5, column 'x_mm'"):
        read_stage_csv(path, stage="bottom")


def test_untagged_file_is_accepted_for_either_stage(tmp_path):
    path = _write(tmp_path, GOOD)
    assert read_stage_csv(path, stage="top").tags == {}
    assert len(read_stage_csv(path, stage="bottom")) == 8


def test_assembly_file_is_not_a_stage_file(tmp_path):
    from trusbot.io import measurement_tags
    path = tmp_path / "a.csv"
    write_assembly_csv(path, _assembly(), tags=measurement_tags("assembly", protocol="pairs"))
    assert read_assembly_csv(path).tags["protocol"] == "pairs"
    text = path.read_text().replace("kind=assembly", "kind=stage")
    path.write_text(text)
    with pytest.raises(DataFileError, match=r"holds stage measurements"):
        read_assembly_csv(path)


def test_malformed_tag_is_refused(tmp_path):
    path = _write(tmp_path, "# trusbot: stage top\n" + GOOD)
    with pytest.raises(DataFileError, match=r"line 1: tag line: 'stage' is not key=value"):
        read_stage_csv(path)


def _write(tmp_path, text):
    path = tmp_path / "in.csv"
    path.write_text(text)
    return path

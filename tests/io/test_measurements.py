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
    data = AssemblyData(rng.uniform(-1, 1, (7, 4)), rng.normal(size=(7, 3)), rng.normal(size=(7, 3)))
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
    (GOOD.replace("0.30000000000000004,1.0", "17.2,57.3", 1), r"line 5, column 'theta1_rad': 17.2 looks like degrees"),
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

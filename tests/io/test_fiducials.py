"""The fiducial CSV of ``trusbot register``."""

import numpy as np
import pytest

from trusbot.errors import DataFileError
from trusbot.io.fiducials import FIDUCIAL_COLUMNS, FiducialData, read_fiducials_csv, write_fiducials_csv

HEADER = ",".join(FIDUCIAL_COLUMNS)


def test_round_trip_keeps_values_lines_and_extra_columns(tmp_path):
    rng = np.random.default_rng(0)
    data = FiducialData(rng.normal(size=(4, 3)), rng.normal(size=(4, 3)), np.arange(2, 6),
                        {"label": ["a", "b", "c", "d"]})
    path = tmp_path / "f.csv"
    write_fiducials_csv(path, data)
    back = read_fiducials_csv(path)
    assert np.array_equal(back.image_mm, data.image_mm) and np.array_equal(back.base_mm, data.base_mm)
    assert back.lines.tolist() == [2, 3, 4, 5] and back.extra == {"label": ["a", "b", "c", "d"]}


def test_lines_count_blank_lines(tmp_path):
    path = tmp_path / "f.csv"
    path.write_text(HEADER + "\n1,2,3,4,5,6\n\n1,2,4,4,5,7\n2,2,3,5,5,6\n")
    assert read_fiducials_csv(path).lines.tolist() == [2, 4, 5]


@pytest.mark.parametrize("body, match", [
    ("image_x_mm,image_y_mm,image_z_mm,base_x_mm,base_y_mm\n1,2,3,4,5\n", "missing column 'base_z_mm'"),
    (HEADER + "\n1,2,3,4,5,6\n1,2,x,4,5,6\n1,2,3,4,5,6\n", r"line 3, column 'image_z_mm': 'x' is not a number"),
    (HEADER + "\n1,2,3,4,5,6\n1,2,3,4,5,nan\n1,2,3,4,5,6\n", r"line 3, column 'base_z_mm'.*not a finite"),
    (HEADER + "\n1,2,3,4,5,6\n", "1 rows of fiducials; at least 3"),
])
def test_bad_files_name_line_and_column(tmp_path, body, match):
    path = tmp_path / "f.csv"
    path.write_text(body)
    with pytest.raises(DataFileError, match=match):
        read_fiducials_csv(path)


def test_missing_file(tmp_path):
    with pytest.raises(DataFileError, match="cannot read"):
        read_fiducials_csv(tmp_path / "nope.csv")


def test_registration_file_round_trip_and_refusals(tmp_path):
    from trusbot.calibration.registration import register
    from trusbot.calibration.registration_file import (read_registration, registration_to_dict,
                                              write_registration)
    rng = np.random.default_rng(1)
    F = rng.uniform(-20, 20, (6, 3))
    reg = register(F + rng.normal(0, 0.2, F.shape), F + [1.0, 2.0, 3.0])
    path = tmp_path / "reg.json"
    write_registration(path, reg)
    back = read_registration(path)
    assert np.allclose(back.base_from_image, reg.base_from_image) and back.sigma_mm == reg.sigma_mm
    doc = registration_to_dict(reg)
    doc["base_from_image"][0][3] += 0.5
    path.write_text(__import__("json").dumps(doc))
    with pytest.raises(DataFileError, match="disagrees with the fiducials by 0.5000 mm"):
        read_registration(path)
    doc = registration_to_dict(reg)
    doc["schema"] = "x"
    path.write_text(__import__("json").dumps(doc))
    with pytest.raises(DataFileError, match="unknown schema"):
        read_registration(path)
    del doc["fiducials_image_mm"]
    doc["schema"] = "trusbot/registration-1"
    path.write_text(__import__("json").dumps(doc))
    with pytest.raises(DataFileError, match="missing 'fiducials_image_mm'"):
        read_registration(path)
    path.write_text("{")
    with pytest.raises(DataFileError, match="not valid JSON"):
        read_registration(path)

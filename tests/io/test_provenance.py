"""io/provenance: round trips, hashes computed independently, malformed provenance refused."""

import dataclasses
import hashlib
import json

import pytest

from trusbot.errors import DataFileError
from trusbot.io import Provenance, data_record, geometry_sha256, load_calibration
from trusbot.params import Calibration, RobotGeometry, StageGeometry


def test_round_trip_through_the_file(tmp_path):
    data = tmp_path / "top.csv"
    data.write_bytes("\ufeff# trusbot: kind=stage stage=top\ntheta1_rad,theta2_rad,x_mm,y_mm\n".encode())
    parent = tmp_path / "parent.json"
    parent.write_text(json.dumps({"schema": "trusbot/calibration-1"}))
    made = Provenance.create(robot_id="r-1", geometry=RobotGeometry(), data_files=(str(data),),
                             started_from=str(parent), parent=None)
    assert made.data[0].tag == "# trusbot: kind=stage stage=top"  # after the byte-order mark
    assert made.data[0].sha256 == hashlib.sha256(data.read_bytes()).hexdigest()
    assert made.chain == ({"path": str(parent), "sha256": hashlib.sha256(parent.read_bytes()).hexdigest()},)
    assert Provenance.from_dict(made.to_dict()) == made
    from trusbot.io import write_calibration
    write_calibration(tmp_path / "c.json", Calibration.paper_table5(), provenance=made)
    assert load_calibration(tmp_path / "c.json").source.provenance == made


def test_the_geometry_hash_follows_the_numbers():
    other = dataclasses.replace(RobotGeometry(), top=StageGeometry(r_mm=66.5))
    assert geometry_sha256(other) != geometry_sha256(RobotGeometry())
    assert len(geometry_sha256(RobotGeometry())) == 64


def test_a_file_without_a_tag_line_records_none(tmp_path):
    f = tmp_path / "export.csv"
    f.write_text("theta1_rad,theta2_rad,x_mm,y_mm\n0,0.6,1,2\n")
    assert data_record(f).tag is None


@pytest.mark.parametrize("provenance, match", [
    ([], "'provenance' must be an object"),
    ({"robot_id": "a b", "created": "x", "trusbot_version": "x", "geometry_sha256": "x"}, "not a robot id"),
    ({"robot_id": None, "created": 5, "trusbot_version": "x", "geometry_sha256": "x"}, "provenance.created"),
    ({"robot_id": None, "created": "x", "trusbot_version": "x", "geometry_sha256": "x", "data": [{"path": 1}]},
     "provenance.data"),
    ({"robot_id": None, "created": "x", "trusbot_version": "x", "geometry_sha256": "x", "chain": "no"},
     "provenance.chain"),
])
def test_malformed_provenance_is_refused_naming_the_field(tmp_path, provenance, match):
    f = tmp_path / "c.json"
    f.write_text(json.dumps({"schema": "trusbot/calibration-1", "provenance": provenance}))
    with pytest.raises(DataFileError, match=match):
        load_calibration(f)

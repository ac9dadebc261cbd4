import json

import pytest

from trusbot import Calibration, DataFileError, StageErrors
from trusbot.io import read_calibration, write_calibration


def test_round_trip_keeps_numbers_and_meta(tmp_path):
    cal = Calibration.paper_table5()
    cal = Calibration(cal.top, cal.bottom, cal.assembly, meta={"method": "map", "std": {"a": 1}})
    path = tmp_path / "cal.json"
    write_calibration(path, cal)
    back = read_calibration(path)
    assert back == cal and back.meta["method"] == "map"
    assert not list(tmp_path.glob(".*tmp"))


def test_missing_parts_mean_zero(tmp_path):
    path = tmp_path / "c.json"
    path.write_text(json.dumps({"schema": "trusbot/calibration-1", "stages": {"top": {"dr": 1.5}}}))
    cal = read_calibration(path)
    assert cal.top == StageErrors(dr=1.5) and cal.bottom == StageErrors()


@pytest.mark.parametrize("doc,match", [
    ({"schema": "other/1"}, r"unknown schema 'other/1'"),
    ({"stages": {}}, r"unknown schema None"),
    ({"schema": "trusbot/calibration-1", "stages": {"middle": {}}}, r"unknown stage 'middle'"),
    ({"schema": "trusbot/calibration-1", "stages": {"top": {"d_r": 1}}}, r"unknown parameter 'd_r'"),
    ({"schema": "trusbot/calibration-1", "stages": {"top": {"dr": "1"}}},
     r"'stages.top.dr' = '1' is not a finite number"),
    ({"schema": "trusbot/calibration-1", "assembly": {"dz_b": True}}, r"not a finite number"),
    ({"schema": "trusbot/calibration-1", "assembly": {"dz": 1.0}}, r"unknown parameter 'dz'"),
    ([1, 2], r"must hold a JSON object"),
])
def test_bad_documents_are_refused_by_name(tmp_path, doc, match):
    path = tmp_path / "c.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(DataFileError, match=match):
        read_calibration(path)


def test_invalid_json_names_the_line(tmp_path):
    path = tmp_path / "c.json"
    path.write_text('{\n "schema": "trusbot/calibration-1",\n oops\n}')
    with pytest.raises(DataFileError, match=r"c.json, line 3: not valid JSON"):
        read_calibration(path)


def test_missing_file(tmp_path):
    with pytest.raises(DataFileError, match="cannot read"):
        read_calibration(tmp_path / "none.json")


def test_failed_write_leaves_old_file_intact(tmp_path, monkeypatch):
    path = tmp_path / "c.json"
    write_calibration(path, Calibration())
    before = path.read_text()

    def boom(*a, **k):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr("os.replace", boom)
    with pytest.raises(DataFileError, match="No space left"):
        write_calibration(path, Calibration.paper_table5())
    assert path.read_text() == before
    assert [p.name for p in tmp_path.iterdir()] == ["c.json"]

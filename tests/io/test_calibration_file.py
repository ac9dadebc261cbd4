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


# --------------------------------------------------------------- plausibility (issue 10 item 6)
@pytest.mark.parametrize("doc,match", [
    ({"assembly": {"dz_t": -200}}, r"column 'assembly.dz_t'.*-200 mm is beyond the plausible ±50 mm .* by 150 mm"),
    ({"stages": {"top": {"dd1": 1e6}}}, r"stages.top.dd1 = 1e\+06 mm is beyond the plausible ±15 mm"),
    ({"stages": {"bottom": {"dx": 1e300}}}, r"stages.bottom.dx = 1e\+300 mm is beyond the plausible ±20 mm"),
    ({"stages": {"top": {"dd1": -30}}}, r"stages.top.dd1 = -30 mm is beyond the plausible ±15 mm"),
    ({"stages": {"top": {"dr": -66}}}, r"stages.top.dr = -66 mm is beyond the plausible ±20 mm"),
    ({"stages": {"top": {"dtheta1": 1.0}}}, r"dtheta1 = 1 rad \(57.3°\) is beyond the plausible ±0.2 rad"),
    ({"stages": {"top": {"dd1": -14, "dr": 20}}}, r"singular at Δ\* = 21.444°.*could not move"),
])
def test_implausible_values_are_refused_naming_the_bound(tmp_path, doc, match):
    path = tmp_path / "c.json"
    path.write_text(json.dumps({"schema": "trusbot/calibration-1", **doc}))
    with pytest.raises(DataFileError, match=match):
        read_calibration(path)


def test_the_bounds_are_ten_tolerances():
    from trusbot.tolerances import CalibrationBounds, ManufacturingTolerances
    tol = ManufacturingTolerances()
    b = CalibrationBounds.from_tolerances(tol)
    assert b.stage["dr"] == 10 * tol.dr_mm and b.assembly["dz_b"] == 10 * tol.assembly_z_mm
    # the paper's identified errors are well inside
    from trusbot.tolerances import check_calibration
    check_calibration(Calibration.paper_table5())


def test_an_implausible_calibration_is_not_written(tmp_path):
    from trusbot import AssemblyErrors
    path = tmp_path / "c.json"
    with pytest.raises(DataFileError, match=r"not written.*assembly.dz_t"):
        write_calibration(path, Calibration(assembly=AssemblyErrors(dz_t=-200.0)))
    assert not path.exists()


# --------------------------------------------------------------- provenance (issue 10 item 8)
def test_source_names_file_parts_and_defaults(tmp_path):
    from trusbot.io import load_calibration
    path = tmp_path / "top.json"
    path.write_text(json.dumps({"schema": "trusbot/calibration-1",
                                "stages": {"top": StageErrors(dr=1.5).as_dict(), "bottom": {"dr": 0.5}}}))
    loaded = load_calibration(path)
    src = loaded.source
    assert loaded.calibration.top.dr == 1.5
    assert src.present == ("stages.top", "stages.bottom") and src.defaulted == ("assembly", "probe", "needle")
    assert src.partial == {"stages.bottom": ("dtheta1", "dtheta2", "dd1", "dd2", "dx", "dy")}
    assert src.missing(["stages.top"]) == []
    assert src.missing(["stages.top", "stages.bottom", "assembly"]) == ["stages.bottom", "assembly"]
    w = src.warning(["stages.top", "stages.bottom", "assembly"], "verify")
    assert str(path) in w and "assembly" in w and "has no assembly; stages.bottom lacks dtheta1" in w
    doc = src.to_dict(needed=["assembly"])
    assert doc["path"] == str(path) and doc["missing_needed"] == ["assembly"]
    assert doc["defaulted_to_zero"] == ["assembly", "probe", "needle"]
    assert "zero: assembly" in src.describe()


def test_nominal_source_says_so():
    from trusbot.io import load_calibration
    loaded = load_calibration(None)
    assert loaded.calibration == Calibration() and loaded.source.is_nominal
    assert loaded.source.missing(["assembly"]) == [] and loaded.source.warning(["assembly"], "plan") is None
    assert loaded.source.to_dict()["nominal"] is True


# ----------------------------------------------------- serial parts (issue 13 item 1)
def test_serial_parts_round_trip_and_old_files_load_with_them_zero(tmp_path):
    import dataclasses

    from trusbot.io import load_calibration
    from trusbot.params import NeedleErrors, ProbeErrors
    cal = dataclasses.replace(Calibration.paper_table5(), probe=ProbeErrors(dc_x=0.3, dscale=0.002),
                              needle=NeedleErrors(ds0=1.1, ecc_b=-0.2))
    path = tmp_path / "all.json"
    write_calibration(path, cal)
    loaded = load_calibration(path)
    assert loaded.calibration == cal
    assert loaded.source.present == ("stages.top", "stages.bottom", "assembly", "probe", "needle")
    old = tmp_path / "old.json"  # a file written before the serial parts existed
    old.write_text(json.dumps({"schema": "trusbot/calibration-1", "stages": {"top": {"dr": 1.0}}}))
    again = load_calibration(old)
    assert again.calibration.probe == ProbeErrors() and again.calibration.needle == NeedleErrors()
    assert "probe" in again.source.defaulted and "needle" in again.source.defaulted


@pytest.mark.parametrize("part, body, match", [
    ("probe", {"dscale": 0.2}, r"probe.dscale = 0.2 \(20 %\) is beyond the plausible ±0.05 \(5 %\)"),
    ("needle", {"ds0": 50.0}, r"needle.ds0 = 50 mm is beyond the plausible ±20 mm .* by 30 mm"),
    ("needle", {"bevel": 1.0}, r"unknown parameter 'bevel' in 'needle'"),
    ("probe", {"dalpha": "x"}, r"'probe.dalpha' = 'x' is not a finite number"),
])
def test_implausible_or_malformed_serial_parts_are_refused_by_name(tmp_path, part, body, match):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({"schema": "trusbot/calibration-1", part: body}))
    with pytest.raises(DataFileError, match=match):
        read_calibration(path)

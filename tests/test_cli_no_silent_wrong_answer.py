"""Issue 10 items 6–13 through the CLI, each reproduced as the issue states it."""

import csv
import io
import json
import math

import numpy as np
import pytest

from trusbot.cli import main
from trusbot.io import write_assembly_csv, write_stage_csv


def _cal(tmp_path, doc, name="c.json"):
    path = tmp_path / name
    path.write_text(json.dumps({"schema": "trusbot/calibration-1", **doc}))
    return str(path)


def _rows(text):
    return list(csv.DictReader(io.StringIO(text)))


# ----------------------------------------------------------------- item 6
@pytest.mark.parametrize("doc,match", [
    ({"assembly": {"dz_t": -200}}, "assembly.dz_t = -200 mm is beyond the plausible ±50 mm"),
    ({"stages": {"top": {"dd1": -30}}}, "stages.top.dd1 = -30 mm is beyond the plausible ±15 mm"),
    ({"stages": {"top": {"dr": -70}}}, "stages.top.dr = -70 mm is beyond the plausible ±20 mm"),
    ({"stages": {"top": {"dd1": 1e6}}}, "stages.top.dd1 = 1e+06 mm"),
    ({"stages": {"bottom": {"dx": 1e300}}}, "stages.bottom.dx = 1e+300 mm"),
])
def test_implausible_calibration_is_refused_by_plan(tmp_path, capsys, doc, match):
    assert main(["plan", "--target", "3", "4", "-200", "--params", _cal(tmp_path, doc)]) == 2
    out = capsys.readouterr()
    assert match in out.err and out.out == ""


def test_implausible_calibration_is_refused_by_fk(tmp_path, capsys):
    q = tmp_path / "q.csv"
    q.write_text("theta1_rad,theta2_rad\n0,0.7\n")
    cal = _cal(tmp_path, {"stages": {"top": {"dd1": -30}}})
    assert main(["fk", "--stage", "top", "--in", str(q), "--params", cal]) == 2
    assert capsys.readouterr().out == ""


# ----------------------------------------------------------------- item 7
def test_fk_marks_rows_outside_the_limits_and_exits_3(tmp_path, capsys):
    q = tmp_path / "q.csv"
    q.write_text(f"theta1_rad,theta2_rad\n0,0\n0,{math.radians(68.8)}\n0,0.7\n")
    assert main(["fk", "--stage", "top", "--in", str(q)]) == 3
    out = capsys.readouterr()
    rows = _rows(out.out)
    assert [r["status"] for r in rows] == ["delta_below_limit", "delta_above_limit", "ok"]
    assert rows[0]["x_mm"] == "" and rows[1]["x_mm"] == "" and rows[2]["x_mm"] != ""
    assert "2 of 3 rows are outside the joint limits" in out.err


def test_fk_in_degrees_is_refused(tmp_path, capsys):
    q = tmp_path / "q.csv"
    q.write_text("theta1_rad,theta2_rad\n10,45\n")
    assert main(["fk", "--stage", "top", "--in", str(q)]) == 2
    assert "line 2, column 'theta2_rad'" in capsys.readouterr().err


# ----------------------------------------------------------------- item 8
def test_verify_with_only_the_top_stage_warns_and_says_so_in_json(tmp_path, capsys, ideal):
    data = tmp_path / "v.csv"
    write_assembly_csv(data, ideal.verification)
    cal = _cal(tmp_path, {"stages": {"top": ideal.truth.top.as_dict()}})
    # the top stage alone corrects the needle line worse than no calibration: said, exit 2
    assert main(["verify", str(data), "--params", cal, "--json"]) == 2
    out = capsys.readouterr()
    assert "warning" in out.err and "has no stages.bottom, assembly" in out.err
    assert "the calibrated model is worse than the original" in out.err
    doc = json.loads(out.out)
    assert doc["calibration"]["path"] == cal
    assert doc["calibration"]["missing_needed"] == ["stages.bottom", "assembly"]
    assert doc["calibration"]["present"] == ["stages.top"]


def test_plan_names_its_calibration(tmp_path, capsys):
    assert main(["plan", "--target", "3", "4", "-200"]) == 0
    assert "calibration       nominal model" in capsys.readouterr().out
    assert main(["plan", "--target", "3", "4", "-200", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["calibration"]["nominal"] is True
    cal = _cal(tmp_path, {"stages": {"top": {"dr": 1.0}}})
    assert main(["plan", "--target", "3", "4", "-200", "--params", cal, "--json"]) == 0
    out = capsys.readouterr()
    assert json.loads(out.out)["calibration"]["missing_needed"] == ["stages.top", "stages.bottom", "assembly", "needle"]
    assert "warning" in out.err


def test_calibrate_assembly_refuses_params_without_both_stages(tmp_path, capsys, ideal):
    # it used to fit, write --out and exit 0, warning only afterwards
    data = tmp_path / "a.csv"
    write_assembly_csv(data, ideal.assembly)
    cal = _cal(tmp_path, {"stages": {"top": ideal.truth.top.as_dict()}})
    out_file = tmp_path / "out.json"
    assert main(["calibrate", "assembly", str(data), "--params", cal, "--method", "lm",
                 "--out", str(out_file), "--json"]) == 2
    out = capsys.readouterr()
    assert "has no stages.bottom" in out.err and "Traceback" not in out.err
    assert out.out == "" and not out_file.exists()


# ----------------------------------------------------------------- item 9
def test_a_bottom_stage_file_is_refused_for_the_top_stage(tmp_path, capsys, ideal):
    out = tmp_path / "bottom.csv"
    assert main(["simulate", "stage", "--stage", "bottom", "--scenario", "ideal", "--out", str(out)]) == 0
    capsys.readouterr()
    assert main(["calibrate", "stage", str(out), "--stage", "top", "--method", "lm"]) == 2
    assert "holds measurements of the bottom stage" in capsys.readouterr().err
    assert main(["calibrate", "stage", str(out), "--stage", "bottom", "--method", "lm"]) == 0
    # a tracker's own export (no tag line) is taken for the stage given
    plain = tmp_path / "plain.csv"
    write_stage_csv(plain, ideal.top)
    capsys.readouterr()
    assert main(["calibrate", "stage", str(plain), "--stage", "top", "--method", "lm", "--json"]) == 0


# ----------------------------------------------------------------- item 10
def test_plan_units_match_the_names_and_changes_are_explained(capsys):
    assert main(["plan", "--sagittal", "45", "52", "--probe-translation-mm", "40"]) == 0
    out = capsys.readouterr().out
    assert "_rad" not in out.replace("probe_translation_mm:", "")
    assert "theta_t1" in out and "deg" in out
    line = next(x for x in out.splitlines() if x.strip().startswith("probe_translation "))
    assert line.split()[-2:] == ["30.0000", "mm"]
    assert "taken at 40.000 mm" in out and "30.000 mm" in out and "transverse image plane" in out


def test_calibrate_prints_units(tmp_path, capsys, ideal):
    data = tmp_path / "s.csv"
    write_stage_csv(data, ideal.top)
    assert main(["calibrate", "stage", str(data), "--stage", "top", "--method", "map"]) == 0
    out = capsys.readouterr().out
    lines = {x.split()[0]: x for x in out.splitlines() if x.startswith("  ")}
    assert lines["dtheta1"].count("rad") == 2 and "±" in lines["dtheta1"]
    assert lines["dr"].count("mm") == 2


# ----------------------------------------------------------------- item 12
def test_one_absurd_measurement_is_refused_with_its_line(tmp_path, capsys, ideal):
    import numpy as np

    from trusbot.io import StageData
    xy = ideal.top.xy_mm.copy()
    xy[10, 1] = 1e308
    data = tmp_path / "s.csv"
    write_stage_csv(data, StageData(ideal.top.joints, xy))
    for method in ("lm", "pso"):
        assert main(["calibrate", "stage", str(data), "--stage", "top", "--method", method]) == 2
        out = capsys.readouterr()
        assert "line 12, column 'y_mm'" in out.err and "inf" not in out.out
    assert np.isfinite(xy[:10]).all()


# ----------------------------------------------------------------- item 13
def test_workspace_and_plan_agree_on_an_annulus(tmp_path, capsys):
    cfg = tmp_path / "g.toml"
    cfg.write_text("[top]\ndelta_max_deg = 40\n[bottom]\ndelta_max_deg = 40\n")
    assert main(["--config", str(cfg), "workspace", "--json"]) == 0
    circle = json.loads(capsys.readouterr().out)["requirements"][0]
    assert circle["met"] is False and circle["reach_inner_radius_mm"] == pytest.approx(17.019, abs=1e-3)
    assert main(["--config", str(cfg), "plan", "--target", "0", "0", "-200"]) == 3
    assert "inside by 17.019 mm" in capsys.readouterr().err


def test_impossible_geometry_is_refused(tmp_path, capsys):
    cfg = tmp_path / "g.toml"
    cfg.write_text("[top]\nr_mm = 5\n")
    assert main(["--config", str(cfg), "workspace"]) == 2
    assert "does not increase" in capsys.readouterr().err
    cfg.write_text("[top]\ndelta_max_deg = 60\n")
    assert main(["--config", str(cfg), "workspace"]) == 2
    assert "singular" in capsys.readouterr().err


def test_workspace_figure_of_an_annulus(tmp_path, capsys):
    cfg = tmp_path / "g.toml"
    cfg.write_text("[top]\ndelta_max_deg = 40\n[bottom]\ndelta_max_deg = 40\n")
    fig = tmp_path / "w.png"
    assert main(["--config", str(cfg), "workspace", "--figure", str(fig)]) == 0
    assert fig.stat().st_size > 0
    assert "an annulus 17.019–34.896 mm" in capsys.readouterr().out


def test_informative_prints_units(capsys):
    assert main(["informative"]) == 0
    lines = {x.split()[0]: x.split() for x in capsys.readouterr().out.splitlines()}
    assert lines["dtheta1"][1] == "mm/rad" and lines["dr"][1] == "mm/mm"


def test_verify_after_calibrating_only_the_top_stage_warns(tmp_path, capsys, ideal):
    """The issue's path: calibrate stage top --out F, then verify --params F."""
    top, ver, cal = tmp_path / "top.csv", tmp_path / "v.csv", tmp_path / "top.json"
    write_stage_csv(top, ideal.top)
    write_assembly_csv(ver, ideal.verification)
    assert main(["calibrate", "stage", str(top), "--stage", "top", "--method", "lm", "--out", str(cal)]) == 0
    doc = json.loads(cal.read_text())
    assert list(doc["stages"]) == ["top"] and "assembly" not in doc
    capsys.readouterr()
    assert main(["verify", str(ver), "--params", str(cal), "--json"]) == 2  # worse than nominal: said
    out = capsys.readouterr()
    assert "has no stages.bottom, assembly" in out.err
    assert "worse than the original at z = -140, -200 mm" in out.err and "lacks stages.bottom, assembly" in out.err
    assert json.loads(out.out)["calibration"]["missing_needed"] == ["stages.bottom", "assembly"]


def test_plan_warns_about_uncalibrated_serial_parts_and_its_budget_says_what_it_includes(tmp_path, capsys):
    # a positioner-only calibration on a robot whose needle driver and probe have errors
    from trusbot.io.calibration_file import calibration_to_dict
    from trusbot.params import Calibration
    positioner = {k: v for k, v in calibration_to_dict(Calibration.paper_table5()).items() if k != "schema"}
    cal = _cal(tmp_path, positioner)
    assert main(["plan", "--sagittal", "45", "52", "--probe-rotation-deg", "0", "--probe-translation-mm", "40",
                 "--params", cal, "--json"]) == 0
    out = capsys.readouterr()
    assert "has no needle, probe" in out.err
    doc = json.loads(out.out)
    assert doc["calibration"]["missing_needed"] == ["needle", "probe"]
    assert doc["sources"]["needle"] == "tolerances" and doc["sources"]["probe"] == "tolerances"
    assert {"needle_driver", "probe_manipulator"} <= set(doc["contributions_95_mm"])
    assert any("needle part is not calibrated" in a for a in doc["assumptions"])
    # a base-frame target needs no probe
    assert main(["plan", "--target", "3", "4", "-200", "--params", cal]) == 0
    out = capsys.readouterr()
    assert "has no needle:" in out.err and "probe" not in out.err
    assert "includes: top (tolerances)" in out.out and "needle (tolerances)" in out.out
    assert "probe" not in out.out.split("includes:")[1].split("\n")[0]
    # a calibration with the needle part and its covariance: no warning about it
    needle = {"ds0": 0.5, "dscale": 0.0, "dtilt_a": 0.0, "dtilt_b": 0.0, "ecc_a": 0.1, "ecc_b": 0.0}
    full = _cal(tmp_path, {**positioner, "needle": needle,
                           "covariance": {"needle": (0.01 * np.eye(6)).tolist()}}, "full.json")
    assert main(["plan", "--target", "3", "4", "-200", "--params", full, "--json"]) == 0
    out = capsys.readouterr()
    assert "needle" not in out.err
    assert json.loads(out.out)["sources"]["needle"] == "covariance"

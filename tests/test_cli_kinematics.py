import csv
import io
import json
import subprocess
import sys

import numpy as np
import pytest

from trusbot.cli import main
from trusbot.kinematics import stage_fk, stage_ik


def _rows(text):
    return list(csv.DictReader(io.StringIO(text)))


def test_fk_adds_columns_and_keeps_extra(tmp_path, capsys):
    path = tmp_path / "q.csv"
    path.write_text("theta1_rad,theta2_rad,label\n0.0,0.7,a\n1.0,1.8,b\n")
    assert main(["fk", "--stage", "top", "--in", str(path)]) == 0
    rows = _rows(capsys.readouterr().out)
    assert [r["label"] for r in rows] == ["a", "b"]
    np.testing.assert_allclose([float(rows[1]["x_mm"]), float(rows[1]["y_mm"])], stage_fk(np.array([1.0, 1.8])))


def test_fk_refuses_to_overwrite_a_column(tmp_path, capsys):
    path = tmp_path / "q.csv"
    path.write_text("theta1_rad,theta2_rad,x_mm\n0.0,0.7,3\n")
    assert main(["fk", "--stage", "top", "--in", str(path)]) == 2
    assert "already has a column 'x_mm'" in capsys.readouterr().err


def test_ik_exit_3_and_status_column_when_a_row_is_unreachable(tmp_path, capsys):
    path = tmp_path / "p.csv"
    path.write_text("x_mm,y_mm\n10,5\n50,0\n")
    assert main(["ik", "--stage", "bottom", "--in", str(path)]) == 3
    out = capsys.readouterr()
    rows = _rows(out.out)
    assert [r["status"] for r in rows] == ["ok", "unreachable"]
    assert rows[1]["theta1_rad"] == ""
    assert "1 of 2 targets are unreachable" in out.err
    q = stage_ik(np.array([10.0, 5.0])).joints
    assert float(rows[0]["theta1_rad"]) == pytest.approx(q[0], abs=1e-12)


def test_ik_with_params_inverts_calibrated_model(tmp_path, capsys):
    from trusbot import Calibration
    from trusbot.io import write_calibration
    cal = tmp_path / "c.json"
    write_calibration(cal, Calibration.paper_table5())
    path = tmp_path / "p.csv"
    path.write_text("x_mm,y_mm\n10,5\n")
    assert main(["ik", "--stage", "top", "--in", str(path), "--params", str(cal)]) == 0
    r = _rows(capsys.readouterr().out)[0]
    q = np.array([float(r["theta1_rad"]), float(r["theta2_rad"])])
    np.testing.assert_allclose(stage_fk(q, errors=Calibration.paper_table5().top), [10, 5], atol=1e-9)


def test_plan_json_fields(capsys):
    assert main(["plan", "--target", "5", "3", "-200", "--entry", "0", "0", "-140", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert set(doc["joints"]) == {"probe_rotation_rad", "probe_translation_mm", "theta_t1_rad", "theta_t2_rad",
                                  "theta_b1_rad", "theta_b2_rad", "needle_rotation_rad", "needle_insertion_mm"}
    np.testing.assert_allclose(doc["insertion_point_mm"], [0, 0, -140], atol=1e-9)
    assert doc["tilt_deg"] == pytest.approx(5.5507, abs=1e-4)


@pytest.mark.parametrize("argv,code,message", [
    (["plan", "--target", "30", "30", "-200"], 3, "unreachable: top stage target"),
    (["plan", "--target", "0", "0", "-120"], 3, "not beyond the bottom stage"),
    (["plan", "--target", "0", "0", "nan"], 2, "argument --target: nan is outside [-10000, 10000] mm"),
    (["plan", "--target", "0", "0"], 2, "expected 3 arguments"),
    (["plan", "--target", "0", "0", "-200", "--params", "/nonexistent.json"], 2, "cannot read"),
    (["plan"], 2, "exactly one of --target"),
    (["fk", "--stage", "middle", "--in", "x.csv"], 2, "invalid choice"),
    (["fk", "--stage", "top", "--in", "/nonexistent.csv"], 2, "cannot read"),
])
def test_cli_errors_have_exit_codes_and_messages_without_traceback(argv, code, message, capsys):
    assert main(argv) == code
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_workspace_json_and_figure(tmp_path, capsys):
    fig = tmp_path / "ws.png"
    assert main(["workspace", "--json", "--figure", str(fig)]) == 0
    doc = json.loads(capsys.readouterr().out)
    names = [r["name"] for r in doc["requirements"]]
    assert names == ["insertion_circle", "insertion_depth", "insertion_cone"]
    cone = doc["requirements"][2]
    assert cone["met"] is False and cone["achieved_apex_deg_at_center"] == pytest.approx(33.76, abs=5e-3)
    assert fig.stat().st_size > 10_000


def test_config_toml_changes_geometry(tmp_path, capsys):
    cfg = tmp_path / "g.toml"
    cfg.write_text("[top]\nr_mm = 70.0\n[planning]\nmax_tilt_deg = 20\n")
    assert main(["--config", str(cfg), "workspace", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    from trusbot import StageGeometry
    from trusbot.kinematics import stage_reach_mm
    # with r = 70 the top stage's ρ > 0 branch reaches 43.5 mm (not |ρ(Δ_min)| = 28.0 mm),
    # so the bottom stage (34.896 mm) limits the circle
    expected = 2 * min(stage_reach_mm(StageGeometry(r_mm=70.0))[0], stage_reach_mm()[0])
    assert doc["requirements"][0]["achieved_diameter_mm"] == pytest.approx(expected)
    cfg.write_text("[top]\nr_mm = 70.0\n[bottom]\nr_mm = 70.0\n")
    assert main(["--config", str(cfg), "workspace", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["requirements"][0]["achieved_diameter_mm"] == pytest.approx(87.020, abs=1e-3)
    cfg.write_text("[top]\nr_mm = 'big'\n")
    assert main(["--config", str(cfg), "workspace"]) == 2
    assert "r_mm = 'big' is not a number" in capsys.readouterr().err


def test_python_dash_m_entry_point():
    out = subprocess.run([sys.executable, "-m", "trusbot", "plan", "--target", "0", "0", "-200", "--json"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and json.loads(out.stdout)["joints"]["needle_insertion_mm"] == pytest.approx(70.0)


def test_ik_of_a_huge_coordinate_is_unreachable_without_a_numpy_warning(tmp_path, capsys):
    import warnings
    path = tmp_path / "p.csv"
    path.write_text("x_mm,y_mm\n1e308,0\n10,20\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # an overflow in the IK kernel fails here
        assert main(["ik", "--stage", "top", "--in", str(path)]) == 3
    out = capsys.readouterr()
    assert [r["status"] for r in _rows(out.out)] == ["unreachable", "ok"]
    assert "Warning" not in out.err

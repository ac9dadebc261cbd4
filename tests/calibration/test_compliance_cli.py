"""calibrate stage|assembly --model, and every command that uses a compliance calibration."""

import json

import pytest

from trusbot.cli import main


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("load")
    for stage in ("top", "bottom"):
        assert main(["simulate", "stage", "--stage", stage, "--scenario", "paper-load", "--seed", "4",
                     "--out", str(d / f"{stage}.csv")]) == 0
    for protocol, name in (("calibration", "asm.csv"), ("verification", "ver.csv")):
        assert main(["simulate", "assembly", "--protocol", protocol, "--scenario", "paper-load", "--seed", "4",
                     "--out", str(d / name)]) == 0
    assert main(["calibrate", "stage", str(d / "top.csv"), "--stage", "top", "--method", "map",
                 "--model", "auto", "--out", str(d / "top.json")]) == 0
    assert main(["calibrate", "stage", str(d / "bottom.csv"), "--stage", "bottom", "--method", "map",
                 "--model", "auto", "--params", str(d / "top.json"), "--out", str(d / "stages.json")]) == 0
    return d


def test_stage_auto_json_says_model_cross_validation_and_lack_of_fit(files, capsys):
    capsys.readouterr()
    assert main(["calibrate", "stage", str(files / "top.csv"), "--stage", "top", "--method", "map",
                 "--model", "auto", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["model"] == "compliance" and "predicts held-out poses" in doc["model_reason"]
    cv = doc["cross_validation"]
    assert cv["grouped_by"] == "commanded pose" and cv["chosen"] == "compliance"
    assert cv["held_out_rms_mm"]["compliance"] < 0.5 * cv["held_out_rms_mm"]["kinematic"]
    assert set(cv["spread_mm"]) == {"kinematic", "compliance"}
    assert set(doc["compliance"]["parameters"]) == {"cf_x", "cf_y", "c_asym"}
    assert len(doc["pure_error_mm"]) == 2 and len(doc["lack_of_fit"]["lack_of_fit_mm_per_axis"]) == 2
    assert doc["lack_of_fit_mm"] >= 0  # rms per axis: the tip-error budget's model-error term
    assert 0 <= doc["lack_of_fit_p"] <= 1


def test_kinematic_default_prints_the_lack_of_fit_in_words(files, capsys):
    capsys.readouterr()
    assert main(["calibrate", "stage", str(files / "top.csv"), "--stage", "top", "--method", "map"]) == 0
    out = capsys.readouterr()
    assert "mm left is repeatability" in out.out and "is systematic (p < 1e-6)" in out.out
    assert "warning: lack of fit" in out.err


def test_compliance_with_infopso_exits_2_before_any_work(files, capsys, tmp_path):
    out = tmp_path / "never.json"
    code = main(["calibrate", "stage", str(files / "top.csv"), "--stage", "top", "--model", "compliance",
                 "--out", str(out)])
    assert code == 2 and not out.exists()
    assert "infopso stays kinematic" in capsys.readouterr().err


def test_assembly_compliance_needs_compliant_stages(files, capsys, tmp_path):
    assert main(["calibrate", "stage", str(files / "top.csv"), "--stage", "top", "--method", "map",
                 "--out", str(tmp_path / "k-top.json")]) == 0
    assert main(["calibrate", "stage", str(files / "bottom.csv"), "--stage", "bottom", "--method", "map",
                 "--params", str(tmp_path / "k-top.json"), "--out", str(tmp_path / "k.json")]) == 0
    capsys.readouterr()
    code = main(["calibrate", "assembly", str(files / "asm.csv"), "--params", str(tmp_path / "k.json"),
                 "--method", "map", "--model", "compliance"])
    assert code == 2 and "needs stage calibrations with the load's compliance" in capsys.readouterr().err


def test_assembly_auto_then_verify_and_plan_use_the_deflected_model(files, capsys, tmp_path):
    cal = tmp_path / "cal.json"
    assert main(["calibrate", "assembly", str(files / "asm.csv"), "--params", str(files / "stages.json"),
                 "--method", "map", "--model", "auto", "--json", "--out", str(cal)]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["model"] == "compliance" and doc["lack_of_fit_p"] is None  # no repeated assembly poses
    assert main(["verify", str(files / "ver.csv"), "--params", str(cal), "--json"]) == 0
    ver = json.loads(capsys.readouterr().out)
    assert ver["modified_error_mm"][1] < 0.5  # z = -200: the kinematic model leaves ~1.5 mm here
    assert main(["plan", "--target", "3", "4", "-200", "--entry", "0", "0", "-140", "--params", str(cal),
                 "--json"]) == 0
    assert "joints" in json.loads(capsys.readouterr().out)


def test_fk_applies_the_stage_compliance(files, capsys, tmp_path):
    import numpy as np

    from trusbot.io import read_calibration
    from trusbot.kinematics.compliance import compliance_of, deflected_stage_fk
    joints = tmp_path / "joints.csv"
    joints.write_text("theta1_rad,theta2_rad\n-0.3,0.4\n1.0,1.7\n")
    capsys.readouterr()
    assert main(["fk", "--stage", "top", "--in", str(joints), "--params", str(files / "stages.json")]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    header = lines[0].split(",")
    got = np.array([[float(row.split(",")[header.index(c)]) for c in ("x_mm", "y_mm")] for row in lines[1:]])
    cal = read_calibration(files / "stages.json")
    want = deflected_stage_fk(np.array([[-0.3, 0.4], [1.0, 1.7]]), errors=cal.top,
                              compliance=compliance_of(cal, "top"))
    np.testing.assert_allclose(got, want, atol=1e-6)


def test_assembly_kinematic_on_compliant_stages_says_it_sets_the_compliance_aside(files, capsys, tmp_path):
    out = tmp_path / "k.json"
    capsys.readouterr()
    assert main(["calibrate", "assembly", str(files / "asm.csv"), "--params", str(files / "stages.json"),
                 "--method", "map", "--out", str(out)]) == 0
    assert "the stages' compliance was set aside" in capsys.readouterr().err
    from trusbot.io import read_calibration
    from trusbot.kinematics.compliance import compliance_of
    assert compliance_of(read_calibration(out), "top") is None

"""``trusbot simulate fiducials``, ``register`` and ``plan --image`` with the tip error (95 %)."""

import json

import numpy as np
import pytest

from trusbot.cli import main
from trusbot.io.fiducials import read_fiducials_csv, write_fiducials_csv
from trusbot.calibration.registration_file import read_registration


@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    """A MAP-calibrated twin (ideal scenario) and fiducials collected with that calibration."""
    d = tmp_path_factory.mktemp("chain")
    cal = d / "cal.json"
    for stage in ("top", "bottom"):
        assert main(["simulate", "stage", "--stage", stage, "--scenario", "ideal",
                     "--out", str(d / f"{stage}.csv")]) == 0
        args = ["calibrate", "stage", str(d / f"{stage}.csv"), "--stage", stage, "--method", "map",
                "--out", str(d / f"cal_{stage}.json")]
        assert main(args + (["--params", str(d / "cal_top.json")] if stage == "bottom" else [])) == 0
    assert main(["simulate", "assembly", "--scenario", "ideal", "--out", str(d / "asm.csv")]) == 0
    assert main(["calibrate", "assembly", str(d / "asm.csv"), "--params", str(d / "cal_bottom.json"),
                 "--method", "map", "--out", str(cal)]) == 0
    assert main(["simulate", "fiducials", "--scenario", "ideal", "--params", str(cal),
                 "--out", str(d / "fid.csv")]) == 0
    return d


def test_register_json_and_file(chain, capsys):
    capsys.readouterr()
    reg_file = chain / "reg.json"
    assert main(["register", str(chain / "fid.csv"), "--out", str(reg_file), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    T = np.array(doc["base_from_image"])
    assert T.shape == (4, 4) and np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3))
    assert np.allclose(np.array(doc["image_from_base"]) @ T, np.eye(4))
    assert 0 < doc["fre_mm"] < 1.0 and doc["outlier_lines"] == [] and doc["warning"] is None
    reg = read_registration(reg_file)
    assert np.allclose(reg.base_from_image, T)


def test_register_names_the_bad_fiducial(chain, tmp_path, capsys):
    data = read_fiducials_csv(chain / "fid.csv")
    data.image_mm[5] += [4.0, 0.0, -3.0]
    bad = tmp_path / "bad.csv"
    write_fiducials_csv(bad, data)
    capsys.readouterr()
    assert main(["register", str(bad)]) == 0
    out = capsys.readouterr()
    assert "fiducial on line 7 does not fit" in out.err
    assert "DOES NOT FIT" in out.out


def test_register_bad_input_exits_2(chain, tmp_path, capsys):
    f = tmp_path / "f.csv"
    f.write_text("image_x_mm,image_y_mm,image_z_mm,base_x_mm,base_y_mm,base_z_mm\n1,2,3,4,5,6\n"
                 "1,2,3,4,5,oops\n1,2,3,4,5,6\n")
    assert main(["register", str(f)]) == 2
    assert "line 3, column 'base_z_mm'" in capsys.readouterr().err
    assert main(["register", str(chain / "fid.csv"), "--out", str(chain / "fid.csv")]) == 2
    f.write_text("image_x_mm,image_y_mm,image_z_mm,base_x_mm,base_y_mm,base_z_mm\n"
                 + "".join(f"{k},{2 * k},{3 * k},{k},{2 * k},{3 * k}\n" for k in range(5)))
    assert main(["register", str(f)]) == 2
    assert "collinear" in capsys.readouterr().err


def test_plan_from_the_image_prints_the_tip_error(chain, capsys):
    reg = chain / "reg.json"
    if not reg.exists():
        assert main(["register", str(chain / "fid.csv"), "--out", str(reg)]) == 0
    capsys.readouterr()
    args = ["plan", "--image", "-2", "48", "-55", "--registration", str(reg), "--params",
            str(chain / "cal.json")]
    assert main(args + ["--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert 0 < doc["tip_error_95_mm"] < 2.0
    assert np.array(doc["tip_covariance_mm2"]).shape == (3, 3)
    assert doc["contributions_95_mm"]["registration"] > 0
    # the MAP file carries the positioner's covariances and residual σ; its needle driver is
    # not calibrated (its tolerances stand in, said), and the fiducials were its own tip
    assert [a.split(":")[0] for a in doc["assumptions"]] == ["needle"]
    assert doc["sources"]["registration"] == "needle-tip fiducials, jointly"
    assert main(args) == 0
    assert "tip error (95 %)" in capsys.readouterr().out
    assert main(["plan", "--image", "0", "45", "-50"]) == 2
    assert "--registration" in capsys.readouterr().err


def test_plan_without_covariance_says_what_it_assumed(capsys):
    assert main(["plan", "--target", "5", "3", "-200"]) == 0
    out = capsys.readouterr().out
    assert "manufacturing tolerances" in out and "no registration error" in out


def test_register_with_the_robot_model_of_its_calibration(chain, capsys):
    capsys.readouterr()
    assert main(["register", str(chain / "fid.csv"), "--params", str(chain / "cal.json"), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["sigma_source"].startswith("estimated (image part")
    assert len(doc["base_covariance_mm2"]) == 10


def test_register_params_needs_joint_columns(chain, tmp_path, capsys):
    data = read_fiducials_csv(chain / "fid.csv")
    bare = tmp_path / "bare.csv"
    write_fiducials_csv(bare, type(data)(data.image_mm, data.base_mm, data.lines))
    assert main(["register", str(bare), "--params", str(chain / "cal.json")]) == 2
    assert "joint columns" in capsys.readouterr().err


def test_register_takes_an_fle_per_image_axis(chain, tmp_path, capsys):
    capsys.readouterr()
    reg_file = tmp_path / "reg.json"
    assert main(["register", str(chain / "fid.csv"), "--fle-mm", "0.15", "0.15", "0.6", "--out", str(reg_file)]) == 0
    out = capsys.readouterr().out
    assert "given (per image axis), σ along the image's x, y, z 0.150 0.150 0.600 mm" in out
    reg = read_registration(reg_file)  # the file keeps the per-axis FLE
    assert reg.sigma_source == "given (per image axis)" and np.allclose(reg.image_sigma_axes_mm, [0.15, 0.15, 0.6])
    assert main(["register", str(chain / "fid.csv"), "--json"]) == 0  # default: estimated per image axis
    assert json.loads(capsys.readouterr().out)["sigma_source"] == "estimated (per image axis)"
    assert main(["register", str(chain / "fid.csv"), "--fle-mm", "0.1", "0.2"]) == 2
    assert "--fle-mm takes one value" in capsys.readouterr().err
    assert main(["register", str(chain / "fid.csv"), "--fle-mm", "0.1", "-0.2", "0.3"]) == 2
    assert "argument --fle-mm: -0.2 is outside (0, 20] mm" in capsys.readouterr().err


@pytest.mark.parametrize("cell,message", [
    ("1e308", "1e+308 mm is more than 1000 mm from the origin"),
    ("-2500", "-2500 mm is more than 1000 mm from the origin"),
    ("1_0", "'1_0' is not a number"),
])
def test_a_fiducial_far_away_or_oddly_written_is_refused_with_exit_2(tmp_path, capsys, cell, message):
    # 1e308 ended in an internal error (exit 1) or an endless SVD before
    rows = ["image_x_mm,image_y_mm,image_z_mm,base_x_mm,base_y_mm,base_z_mm"]
    rows += [f"{i},{2 * i},{i % 3},{i},{2 * i - 45},{i % 3 - 150}" for i in range(6)]
    rows[3] = rows[3].replace("2,4,", f"{cell},4,", 1)
    path = tmp_path / "F.csv"
    path.write_text("\n".join(rows) + "\n")
    assert main(["register", str(path)]) == 2
    err = capsys.readouterr().err
    assert message in err and "line 4, column 'image_x_mm'" in err and "internal error" not in err


@pytest.mark.parametrize("argv,message", [
    (["register", "F.csv", "--fle-mm", "1e300"], "argument --fle-mm: 1e300 is outside (0, 20] mm"),
    (["simulate", "fiducials", "--out", "f.csv", "--image-noise-mm", "1e12"],
     "argument --image-noise-mm: 1e12 is outside [0, 20] mm"),
])
def test_absurd_noise_flags_are_refused(tmp_path, monkeypatch, capsys, argv, message):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "F.csv").write_text("x\n")
    assert main(argv) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "f.csv").exists()

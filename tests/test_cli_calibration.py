import json

import pytest

from trusbot.cli import main
from trusbot.io import read_calibration


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("twin")
    for stage in ("top", "bottom"):
        assert main(["simulate", "stage", "--stage", stage, "--out", str(d / f"{stage}.csv")]) == 0
    assert main(["simulate", "assembly", "--out", str(d / "asm.csv")]) == 0
    assert main(["simulate", "assembly", "--protocol", "verification", "--out", str(d / "ver.csv")]) == 0
    return d


def test_informative_json(capsys):
    assert main(["informative", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["max_informative"]["dd1"] == pytest.approx(9.10, abs=0.005)
    assert doc["groups"] == [["dtheta1", "dtheta2"], ["dd1", "dr"], ["dd2", "dx", "dy"]]


@pytest.mark.parametrize("method", ["infopso", "pso", "lm", "map"])
def test_calibrate_stage_json_fields(files, capsys, method):
    assert main(["calibrate", "stage", str(files / "top.csv"), "--stage", "top", "--method", method,
                 "--json"]) == 0
    out = capsys.readouterr()
    doc = json.loads(out.out)
    assert set(doc["parameters"]) == {"dtheta1", "dtheta2", "dr", "dd1", "dd2", "dx", "dy"}
    assert doc["average_error_mm"] < doc["initial_error_mm"]
    assert doc["seconds"] > 0
    assert ("std" in doc) == (method in ("lm", "map"))
    assert "\r" not in out.err  # no progress bar with --json


def test_full_cli_journey_writes_a_usable_calibration(files, tmp_path, capsys):
    top, stages, cal = (tmp_path / n for n in ("cal-top.json", "cal-stages.json", "cal.json"))
    assert main(["calibrate", "stage", str(files / "top.csv"), "--stage", "top", "--method", "map",
                 "--out", str(top)]) == 0
    assert main(["calibrate", "stage", str(files / "bottom.csv"), "--stage", "bottom", "--method", "map",
                 "--params", str(top), "--out", str(stages)]) == 0
    both = read_calibration(stages)
    assert both.top.dx != 0 and both.bottom.dx != 0 and set(both.meta["std"]) == {"top", "bottom"}
    assert "wrote" in capsys.readouterr().out
    assert main(["calibrate", "assembly", str(files / "asm.csv"), "--params", str(stages),
                 "--method", "map", "--out", str(cal), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["parameters"]["dz_b"] == pytest.approx(-4.85, abs=0.3)
    assert read_calibration(cal).assembly.dz_b == pytest.approx(doc["parameters"]["dz_b"])
    assert main(["verify", str(files / "ver.csv"), "--params", str(cal), "--json"]) == 0
    ver = json.loads(capsys.readouterr().out)
    assert ver["z_mm"] == [-140.0, -200.0]
    assert all(m < o for m, o in zip(ver["modified_error_mm"], ver["original_error_mm"]))
    assert main(["plan", "--target", "3", "4", "-200", "--params", str(cal)]) == 0


def test_same_seed_same_calibration(files, capsys):
    argv = ["calibrate", "stage", str(files / "bottom.csv"), "--stage", "bottom", "--method", "pso",
            "--seed", "3", "--json"]
    assert main(argv) == 0
    a = json.loads(capsys.readouterr().out)["parameters"]
    assert main(argv) == 0
    assert json.loads(capsys.readouterr().out)["parameters"] == a


@pytest.mark.parametrize("argv,message", [
    (["calibrate", "stage", "{asm}", "--method", "lm"], "carries no stage tag"),
    (["calibrate", "stage", "{top}", "--stage", "bottom"], "measurements of the top stage"),
    (["calibrate", "assembly", "{asm}"], "needs --params"),
    (["calibrate", "stage", "{asm}", "--stage", "top"], "missing column 'theta1_rad'"),
    (["calibrate", "stage", "{top}", "--stage", "top", "--method", "ga"], "invalid choice"),
    (["verify", "{ver}"], "needs --params"),
    (["verify", "{top}", "--params", "{top}"], "missing column 'theta_t1_rad'"),
])
def test_calibration_cli_bad_input_exit_2(files, capsys, argv, message):
    argv = [a.format(top=files / "top.csv", asm=files / "asm.csv", ver=files / "ver.csv") for a in argv]
    assert main(argv) == 2
    assert message in capsys.readouterr().err


def test_failed_calibration_does_not_touch_existing_output(files, tmp_path):
    cal = tmp_path / "cal.json"
    cal.write_text("keep me")
    bad = tmp_path / "bad.csv"
    bad.write_text((files / "top.csv").read_text().replace("\n0", "\nx", 1))
    assert main(["calibrate", "stage", str(bad), "--stage", "top", "--out", str(cal)]) == 2
    assert cal.read_text() == "keep me"

"""Every calibration file says where it came from, and another robot's calibration is refused."""

import hashlib
import json

import pytest

from trusbot import __version__
from trusbot.cli import main
from trusbot.io import geometry_sha256, load_calibration
from trusbot.params import Calibration, RobotGeometry


@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    """Two stages, the assembly and the needle calibrated as the README does, robot 'trus-1'."""
    d = tmp_path_factory.mktemp("prov")
    (d / "robot.toml").write_text('[robot]\nid = "trus-1"\n')
    for stage in ("top", "bottom"):
        assert main(["simulate", "stage", "--stage", stage, "--scenario", "ideal",
                     "--out", str(d / f"{stage}.csv")]) == 0
    assert main(["simulate", "assembly", "--scenario", "ideal", "--out", str(d / "asm.csv")]) == 0
    assert main(["simulate", "assembly", "--scenario", "ideal", "--protocol", "verification",
                 "--out", str(d / "ver.csv")]) == 0
    cfg = ["--config", str(d / "robot.toml")]
    assert main(["calibrate", "stage", str(d / "top.csv"), "--stage", "top", "--method", "map",
                 "--out", str(d / "cal-top.json"), *cfg]) == 0
    # --robot-id names the robot without a config file; it agrees with the config's here
    assert main(["calibrate", "stage", str(d / "bottom.csv"), "--stage", "bottom", "--method", "map",
                 "--params", str(d / "cal-top.json"), "--out", str(d / "cal-stages.json"),
                 "--robot-id", "trus-1"]) == 0
    assert main(["calibrate", "assembly", str(d / "asm.csv"), "--params", str(d / "cal-stages.json"),
                 "--method", "map", "--out", str(d / "cal.json"), *cfg]) == 0
    return d


def _provenance(path):
    return json.loads(path.read_text())["provenance"]


def test_a_calibration_records_robot_date_version_geometry_data_and_chain(chain):
    p = _provenance(chain / "cal.json")
    assert p["robot_id"] == "trus-1"
    assert p["trusbot_version"] == __version__
    assert p["created"].endswith("Z") and p["created"][:2] == "20"
    assert p["geometry_sha256"] == geometry_sha256(RobotGeometry())
    [data] = p["data"]
    raw = (chain / "asm.csv").read_bytes()
    assert data["path"] == str(chain / "asm.csv")
    assert data["sha256"] == hashlib.sha256(raw).hexdigest()  # computed here from the bytes
    assert data["tag"] == raw.decode().splitlines()[0] and data["tag"].startswith("# trusbot: kind=assembly")
    # the chain: cal-stages.json (made from bottom.csv), then cal-top.json (from top.csv), flat
    assert [c["path"] for c in p["chain"]] == [str(chain / "cal-stages.json"), str(chain / "cal-top.json")]
    assert p["chain"][0]["sha256"] == hashlib.sha256((chain / "cal-stages.json").read_bytes()).hexdigest()
    assert [c["data"][0]["path"] for c in p["chain"]] == [str(chain / "bottom.csv"), str(chain / "top.csv")]
    assert "stage=bottom" in p["chain"][0]["data"][0]["tag"]
    assert all(c["robot_id"] == "trus-1" for c in p["chain"])


def test_commands_say_which_robot_and_calibration_they_use(chain, capsys):
    cal = str(chain / "cal.json")
    assert main(["plan", "--target", "3", "4", "-200", "--params", cal]) == 0
    assert "robot trus-1" in capsys.readouterr().out
    assert main(["plan", "--target", "3", "4", "-200", "--params", cal, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["calibration"]["robot_id"] == "trus-1"
    assert main(["verify", str(chain / "ver.csv"), "--params", cal]) == 0
    assert f"calibration: {cal} (robot trus-1, made " in capsys.readouterr().out
    (chain / "joints.csv").write_text("theta1_rad,theta2_rad\n0.0,0.7\n")
    assert main(["fk", "--stage", "top", "--in", str(chain / "joints.csv"), "--params", cal]) == 0
    assert "robot trus-1" in capsys.readouterr().err


@pytest.mark.parametrize("command", [
    ["plan", "--target", "3", "4", "-200"],
    ["verify", "ver.csv"],
    ["fk", "--stage", "top", "--in", "joints.csv"],
    ["serve", "--port", "0"],
    ["calibrate", "assembly", "asm.csv", "--out", "other.json"],
    ["register", "fid.csv", "--out", "other.json"],
])
def test_another_robots_calibration_is_refused_naming_both(chain, capsys, monkeypatch, command):
    monkeypatch.chdir(chain)
    (chain / "joints.csv").write_text("theta1_rad,theta2_rad\n0.0,0.7\n")
    if command[0] == "register" and not (chain / "fid.csv").exists():
        assert main(["simulate", "fiducials", "--scenario", "ideal", "--out", "fid.csv"]) == 0
        capsys.readouterr()
    argv = [*command, "--params", "cal.json", "--robot-id", "trus-2"]
    assert main(argv) == 2
    out = capsys.readouterr()
    assert "cal.json is a calibration of robot trus-1, not of robot trus-2" in out.err
    assert "--allow-other-robot" in out.err and "Traceback" not in out.err and out.out == ""
    assert not (chain / "other.json").exists()


def test_allow_other_robot_uses_it_and_says_whose_it_is(chain, capsys):
    assert main(["plan", "--target", "3", "4", "-200", "--params", str(chain / "cal.json"),
                 "--robot-id", "trus-2", "--allow-other-robot"]) == 0
    assert "robot trus-1" in capsys.readouterr().out


def test_a_bad_robot_id_is_bad_input(chain, capsys, tmp_path):
    assert main(["plan", "--target", "3", "4", "-200", "--params", str(chain / "cal.json"),
                 "--robot-id", "two words"]) == 2
    assert "is not a robot id" in capsys.readouterr().err
    bad = tmp_path / "g.toml"
    bad.write_text("[robot]\nid = 7\n")
    assert main(["plan", "--target", "3", "4", "-200", "--config", str(bad)]) == 2
    assert "[robot] id 7 is not a robot id" in capsys.readouterr().err


def test_a_file_without_provenance_loads_as_unknown_robot(tmp_path, capsys):
    old = tmp_path / "old.json"
    old.write_text(json.dumps({"schema": "trusbot/calibration-1",
                               "stages": {"top": Calibration.paper_table5().top.as_dict()}}))
    loaded = load_calibration(old)
    assert loaded.source.provenance is None and loaded.source.robot_id is None
    assert main(["plan", "--target", "3", "4", "-200", "--params", str(old), "--robot-id", "trus-1"]) == 0
    assert "unknown robot" in capsys.readouterr().out


def test_verify_of_a_worse_calibration_exits_2_saying_so(chain, tmp_path, capsys):
    # the case: a calibration of another robot (here Table 5 doubled and sign-flipped)
    # made verify print a negative "reduction" and exit 0
    other = tmp_path / "other.json"
    t5 = Calibration.paper_table5()
    doc = {"schema": "trusbot/calibration-1",
           "stages": {s: {k: -v for k, v in t5.stage(s).as_dict().items()} for s in ("top", "bottom")},
           "assembly": {k: -v for k, v in t5.assembly.as_dict().items()}}
    other.write_text(json.dumps(doc))
    assert main(["verify", str(chain / "ver.csv"), "--params", str(other)]) == 2
    out = capsys.readouterr()
    assert "the calibrated model is worse than the original at z = -140, -200 mm" in out.err
    assert "-" in out.out.splitlines()[-1]  # the table (with its negative reduction) is still shown
    assert main(["verify", str(chain / "ver.csv"), "--params", str(other), "--json"]) == 2
    assert json.loads(capsys.readouterr().out)["worse_z_mm"] == [-140.0, -200.0]


def test_the_serial_calibrations_carry_the_chain(chain, tmp_path, capsys):
    needle = tmp_path / "needle.csv"
    assert main(["simulate", "needle", "--scenario", "ideal", "--out", str(needle)]) == 0
    out = tmp_path / "cal-serial.json"
    assert main(["calibrate", "needle", str(needle), "--params", str(chain / "cal.json"),
                 "--out", str(out)]) == 0
    p = _provenance(out)
    assert p["robot_id"] == "trus-1"  # taken from the calibration it started from
    assert p["data"][0]["tag"].startswith("# trusbot: kind=needle")
    assert [c["path"] for c in p["chain"]] == [str(chain / n) for n in ("cal.json", "cal-stages.json", "cal-top.json")]

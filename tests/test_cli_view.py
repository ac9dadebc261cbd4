"""``trusbot view`` and ``plan --figure``: drawings from joints, plans and logs; bad input refused."""

import json

import numpy as np
import pytest
from PIL import Image

from trusbot.cli import main
from trusbot.params import JOINT_NAMES

Q = ["0", "0", "-0.2618", "0.2618", "-0.2618", "0.2618", "0", "50"]
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def plan_json(tmp_path_factory):
    folder = tmp_path_factory.mktemp("plan")
    path = folder / "plan.json"
    import contextlib
    import io
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["plan", "--target", "5", "-3", "-200", "--entry", "2", "3", "-140", "--json"]) == 0
    path.write_text(buf.getvalue())
    return path


def test_view_joints_png(tmp_path, capsys):
    out = tmp_path / "robot.png"
    assert main(["view", "--joints", *Q, "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == PNG
    assert [p.name for p in tmp_path.iterdir()] == ["robot.png"]


def test_view_two_poses_and_workspace(tmp_path):
    out = tmp_path / "two.svg"
    home = ["0", "0", "1.2217", "1.9199", "1.2217", "1.9199", "0", "0"]
    assert main(["view", "--joints", *home, "--joints", *Q, "--workspace", "--out", str(out)]) == 0
    assert b"<svg" in out.read_bytes()[:400]


def test_view_plan_json_png_and_gif(tmp_path, plan_json, capsys):
    png, gif = tmp_path / "plan.png", tmp_path / "plan.gif"
    assert main(["view", "--plan-json", str(plan_json), "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == PNG
    assert main(["view", "--plan-json", str(plan_json), "--out", str(gif), "--max-frames", "12"]) == 0
    assert "frames" in capsys.readouterr().out
    with Image.open(gif) as im:
        assert 7 <= im.n_frames <= 12


def test_plan_figure(tmp_path, capsys):
    out = tmp_path / "p.png"
    assert main(["plan", "--target", "5", "-3", "-200", "--figure", str(out)]) == 0
    assert out.read_bytes()[:8] == PNG
    assert main(["plan", "--target", "5", "-3", "-200", "--figure", str(tmp_path / "p.gif")]) == 2
    assert "'.gif' is not a supported format" in capsys.readouterr().err
    # unreachable: nothing written
    assert main(["plan", "--target", "80", "0", "-200", "--figure", str(tmp_path / "u.png")]) == 3
    assert not (tmp_path / "u.png").exists()


@pytest.mark.parametrize("args, code, message", [
    (["--joints", *Q[:7]], 2, "needs 8 values, got 7"),
    (["--joints", *Q, "1"], 2, "needs 8 values, got 9"),
    (["--joints", *Q[:5], "0.8", *Q[6:]], 3, "delta_bottom_rad"),
    (["--joints", *Q[:7], "150"], 3, "needle_insertion_mm"),
    (["--joints", *Q[:7], "nan"], 2, "argument --joints: nan is outside"),
    (["--joints", *Q, "--max-frames", "3"], 2, "argument --max-frames: 3 is outside [7, 600]"),
])
def test_view_bad_joints(tmp_path, capsys, args, code, message):
    out = tmp_path / "x.png"
    assert main(["view", *args, "--out", str(out)]) == code
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("name", ["x.jpg", "x", "missing/x.png"])
def test_view_bad_out(tmp_path, capsys, name):
    assert main(["view", "--joints", *Q, "--out", str(tmp_path / name)]) == 2
    assert "Traceback" not in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("doc, message", [
    ({"joints": {}}, "missing keys target_mm, t1_mm, insertion_point_mm"),
    ({"joints": {"probe_rotation_rad": 0}, "target_mm": [0, 0, -200], "t1_mm": [0, 0, -25],
      "insertion_point_mm": [0, 0, -140]}, "'joints' lacks probe_translation_mm"),
    ({"joints": dict.fromkeys(JOINT_NAMES, 0.0), "target_mm": [0, 0], "t1_mm": [0, 0, -25],
      "insertion_point_mm": [0, 0, -140]}, "target_mm must be three numbers"),
    ({"joints": dict.fromkeys(JOINT_NAMES, "x"), "target_mm": [0, 0, -200], "t1_mm": [0, 0, -25],
      "insertion_point_mm": [0, 0, -140]}, "joints.probe_rotation_rad = 'x' is not a finite number"),
    ([1, 2], "expected the JSON object"),
])
def test_view_bad_plan_json(tmp_path, capsys, doc, message):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc))
    assert main(["view", "--plan-json", str(path), "--out", str(tmp_path / "x.png")]) == 2
    assert message in capsys.readouterr().err
    assert [p.name for p in tmp_path.iterdir()] == ["bad.json"]


def test_view_never_overwrites_its_input(tmp_path, plan_json, capsys):
    copy = tmp_path / "plan.png"
    copy.write_bytes(plan_json.read_bytes())
    assert main(["view", "--plan-json", str(copy), "--out", str(copy)]) == 2
    assert "never overwrites its own input" in capsys.readouterr().err


def test_view_plays_back_a_joint_log(tmp_path):
    from trusbot.params import Calibration
    from trusbot.planning import plan
    from trusbot.twin import VirtualRobot
    from trusbot.viz import record_insertion
    robot = VirtualRobot(truth=Calibration(), scenario="ideal")
    robot.home()
    m = record_insertion(robot, plan([0.0, 0.0, -190.0]).joints, max_frames=9)
    log = tmp_path / "log.json"
    log.write_text(json.dumps(m.to_dict()))
    assert main(["view", "--log", str(log), "--out", str(tmp_path / "l.gif")]) == 0
    with Image.open(tmp_path / "l.gif") as im:
        assert im.n_frames == len(m)
    assert main(["view", "--log", str(log), "--out", str(tmp_path / "l.png")]) == 0
    doc = m.to_dict()
    doc["joints"][3][7] = 500.0
    log.write_text(json.dumps(doc))
    assert main(["view", "--log", str(log), "--out", str(tmp_path / "bad.png")]) == 3
    assert not np.any([p.name == "bad.png" for p in tmp_path.iterdir()])

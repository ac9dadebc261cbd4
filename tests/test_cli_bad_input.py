"""User mistakes on the CLI: exit 2 with a message naming the problem, no file changed.

Each case is one of issue 10 items 14–16, as reproduced there.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from trusbot.cli import main
from trusbot.io import write_calibration
from trusbot.params import Calibration


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("inputs")
    assert main(["simulate", "stage", "--out", str(folder / "top.csv"), "--seed", "1"]) == 0
    assert main(["simulate", "assembly", "--out", str(folder / "asm.csv"), "--protocol",
                 "verification"]) == 0
    write_calibration(folder / "cal.json", Calibration.paper_table5())
    (folder / "g.toml").write_text("[planning]\nmax_tilt_deg = 25.0\n")
    assert main(["design-poses", "--stage", "top", "--n", "8", "--out", str(folder / "P.csv")]) == 0
    return folder


def _run(argv, capsys, folder: Path):
    before = {p: (p.stat().st_mtime_ns, p.read_bytes()) for p in folder.rglob("*") if p.is_file()}
    code = main([str(a) for a in argv])
    err = capsys.readouterr().err
    after = {p: (p.stat().st_mtime_ns, p.read_bytes()) for p in folder.rglob("*") if p.is_file()}
    assert after == before, "a command that failed changed or created a file"
    return code, err


@pytest.mark.parametrize("argv,inp", [
    (["calibrate", "stage", "{top.csv}", "--stage", "top", "--method", "lm", "--out", "{top.csv}"],
     "CSV"),
    (["calibrate", "assembly", "{asm.csv}", "--params", "{cal.json}", "--method", "lm",
      "--out", "{cal.json}"], "--params"),
    (["calibrate", "assembly", "{asm.csv}", "--params", "{cal.json}", "--out", "{asm.csv}"], "CSV"),
    (["simulate", "stage", "--truth", "{cal.json}", "--out", "{cal.json}"], "--truth"),
    (["simulate", "stage", "--poses", "{P.csv}", "--out", "{P.csv}"], "--poses"),
    (["simulate", "assembly", "--params", "{cal.json}", "--out", "{cal.json}"], "--params"),
    (["design-poses", "--stage", "top", "--n", "8", "--config", "{g.toml}", "--out", "{g.toml}"],
     "--config"),
    (["verify", "{asm.csv}", "--params", "{cal.json}", "--figure", "{cal.json}"], "--params"),
    (["calibrate", "stage", "{top.csv}", "--stage", "top", "--method", "lm", "--log-file",
      "{top.csv}"], "CSV"),
])
@pytest.mark.parametrize("via", ["name", "symlink", "hard link"])
def test_output_that_is_an_input_is_refused(files, tmp_path, capsys, argv, inp, via):
    out_word = argv[-1]
    target = files / out_word.strip("{}")
    if via == "name":
        out = target
    else:
        out = tmp_path / ("link-" + target.name)
        (out.symlink_to if via == "symlink" else lambda t: os.link(t, out))(target)
    argv = [str(files / w.strip("{}")) if w.startswith("{") else w for w in argv[:-1]] + [str(out)]
    code, err = _run(argv, capsys, files)
    assert code == 2
    assert f"is the input {inp}" in err and "never overwrites its own input" in err
    assert (via == "name") != ("through a link" in err)


@pytest.mark.parametrize("argv,message", [
    (["simulate", "stage", "--out", "{new}/s.csv", "--seed", "-1"],
     "argument --seed: -1 is outside [0, 4294967295]"),
    (["calibrate", "stage", "{top.csv}", "--stage", "top", "--seed", "1" * 400], "--seed"),
    (["serve", "--port", "70000"], "argument --port: 70000 is outside [0, 65535]"),
    (["serve", "--speed", "0"], "argument --speed: 0 is outside (0, 1e+06]"),
    (["design-poses", "--stage", "top", "--n", "5", "--joint-sigma-rad", "1e308"],
     "--joint-sigma-rad = 1e+308 rad is outside [0, 0.1] rad"),
    (["design-poses", "--stage", "top", "--n", "5", "--sigma-mm", "1e-10"],
     "--sigma-mm = 1e-10 mm is outside [0.0001, 10] mm"),
    (["design-poses", "--stage", "top", "--n", "10000000"],
     "design-poses needs --n N in [1, 1000] (or --evaluate CSV), not 10000000"),
    (["design-poses", "--stage", "top", "--evaluate", "{neg.csv}"],
     "pose 1 (of 8): Δ = θ2 − θ1 = -28.648° is outside the stage's limits [30.000°, 50.000°] by "
     "58.648°"),
    (["design-poses", "--stage", "top", "--evaluate", "{P.csv}", "--out", "{new}/x.csv"],
     "with --evaluate nothing is written"),
    (["simulate", "stage", "--out", "{new}/s.csv", "--noise-mm", "1e308"],
     "argument --noise-mm: 1e308 is outside [0, 10] mm"),
    (["workspace", "--figure", "{new}/w.xyz"], "'.xyz' is not a supported format; use one of"),
    (["workspace", "--figure", "{new}/nofolder/w.png"], "nofolder does not exist"),
    (["informative", "--figure", "{new}/w"], "--figure needs a file name ending in one of"),
    (["verify", "{asm.csv}", "--params", "{cal.json}", "--figure", "{new}/f.pgf"],
     "'.pgf' is not a supported format"),
    (["simulate", "stage", "--out", "/proc/trusbot-s.csv"], "cannot write in folder /proc"),
    (["demo", "--out", "{top.csv}", "--quick"], "--out names a file; demo writes a folder"),
    (["fk", "--stage", "top", "--in", "/dev/zero"], "/dev/zero: is a device, not a regular file"),
    (["fk", "--stage", "top", "--in", "{new}"], "is a folder, not a regular file"),
    (["--config", "", "workspace"], "--config: an empty path names no file"),
    (["simulate", "stage", "--poses", "", "--out", "{new}/s.csv"], "--poses: an empty path"),
    (["view", "--joints", "0.1", "0.8", "0.1", "0.8", "0.1", "0.8", "0", "0", "--params", "",
      "--out", "{new}/v.png"], "--params: an empty path"),
    (["collect", "stage", "--stage", "top", "--out", "{new}/c.csv", "--seed", "-1"],
     "argument --seed: -1 is outside [0, 4294967295]"),
    (["collect", "stage", "--stage", "top", "--out", "{new}/c.csv", "--samples", "100000000"],
     "argument --samples: 100000000 is outside [1, 1000]"),
    (["collect", "stage", "--stage", "top", "--out", "{new}/c.csv", "--settle-s", "1e308"],
     "argument --settle-s: 1e308 is outside [0, 60] s"),
    (["collect", "stage", "--stage", "top", "--protocol", "{neg.csv}", "--out", "{new}/c.csv"],
     "pose 1 of 8 of the protocol cannot be commanded (delta_below_limit"),
    (["collect", "stage", "--stage", "top", "--protocol", "{P.csv}", "--out", "{P.csv}"],
     "--out is the input --protocol"),
    (["sim", "--ads-port", "70000"], "argument --ads-port: 70000 is outside [0, 65535]"),
    (["sim", "--seed", "-1"], "argument --seed: -1 is outside"),
])
def test_user_mistakes_exit_2_with_a_message(files, tmp_path, capsys, argv, message):
    (files / "neg.csv").write_text("theta1_rad,theta2_rad\n" + "".join(
        f"{0.3 * i},{0.3 * i - 0.5}\n" for i in range(8)))
    argv = [str(tmp_path) + w[5:] if w.startswith("{new}") else
            str(files / w.strip("{}")) if w.startswith("{") else w for w in argv]
    code, err = _run(argv, capsys, files)
    assert code == 2, err
    assert message in err
    assert "Traceback" not in err and "internal error" not in err
    assert list(tmp_path.iterdir()) == []


def test_fifo_input_does_not_block(files, tmp_path, capsys):
    fifo = tmp_path / "poses.csv"
    os.mkfifo(fifo)
    code, err = _run(["simulate", "stage", "--poses", fifo, "--out", tmp_path / "s.csv"], capsys, files)
    assert code == 2 and "is a FIFO (named pipe), not a regular file" in err


def test_design_poses_writes_nothing_when_evaluation_fails(files, tmp_path, capsys, monkeypatch):
    import trusbot.calibration.design as design

    def broken(*_, **__):
        raise design.ConfigError("evaluation refused")
    monkeypatch.setattr(design, "evaluate_poses", broken)
    code, err = _run(["design-poses", "--stage", "top", "--n", "8", "--out", tmp_path / "p.csv"],
                     capsys, files)
    assert code == 2 and "evaluation refused" in err
    assert not (tmp_path / "p.csv").exists()


def test_csv_outputs_get_umask_permissions(files, tmp_path):
    old = os.umask(0o022)
    try:
        assert main(["simulate", "stage", "--out", str(tmp_path / "s.csv")]) == 0
        assert main(["calibrate", "stage", str(files / "top.csv"), "--stage", "top", "--method",
                     "map", "--out", str(tmp_path / "c.json")]) == 0
    finally:
        os.umask(old)
    assert (tmp_path / "s.csv").stat().st_mode & 0o777 == 0o644
    assert (tmp_path / "c.json").stat().st_mode & 0o777 == 0o644


def test_demo_force_flag_is_offered(files, tmp_path, capsys):
    (tmp_path / "report.html").write_text("old")
    code, err = _run(["demo", "--out", tmp_path, "--quick"], capsys, files)
    assert code == 2 and "give --force to replace it" in err
    assert (tmp_path / "report.html").read_text() == "old"


@pytest.mark.parametrize("text,match", [
    ("[" * 100_000 + "]" * 100_000, "nested deeper than 64 levels"),
    ("# caf\xe9\n1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n", "line 1: byte 0xe9 at column 6 is not UTF-8"),
])
def test_registration_file_mistakes_are_data_file_errors(tmp_path, text, match):
    from trusbot.errors import DataFileError
    from trusbot.trackers.registration import read_registration
    path = tmp_path / "reg.txt"
    path.write_bytes(text.encode("latin-1"))
    with pytest.raises(DataFileError, match=match):
        read_registration(path)

"""No command overwrites one of its inputs (DESIGN.md §9), by one check every command gets.

Every file argument of every sub-command is declared (trusbot.cli._files); the one check in
``main`` compares each output, and each file an output folder will hold, with each input by
resolved path and inode. The tests walk the parser, so that a new command or flag is covered
without being listed here; the four cases issue 19 item 9 found are spelled out as well.
"""

from __future__ import annotations

import argparse
import os
import re
from pathlib import Path

import pytest

from trusbot import cli
from trusbot.cli import main
from trusbot.cli._files import file_role
from trusbot.io import write_calibration
from trusbot.params import Calibration

from cli_parsers import leaf_parsers, required_argv

PARSER = cli._parser()
LEAVES = dict(leaf_parsers(PARSER))
#: A metavar that names a file or folder.
FILE_METAVAR = re.compile(r"CSV|CAL|FILE|DIR|PNG|JSON|TOML|\.csv|\.json|\.toml|REG")


def test_every_file_argument_of_every_command_is_declared():
    undeclared = []
    for path, parser in LEAVES.items():
        for action in parser._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            metavar = action.metavar if isinstance(action.metavar, str) else " ".join(action.metavar or ())
            looks_like_file = bool(FILE_METAVAR.search(metavar)) or not action.option_strings
            if looks_like_file and file_role(action) is None:
                undeclared.append(f"{' '.join(path)} {action.option_strings or action.dest}")
    assert not undeclared, f"file arguments not declared with input_file/output_file/output_folder: {undeclared}"
    outputs = sum(file_role(a) is not None and file_role(a).kind != "input"
                  for p in LEAVES.values() for a in p._actions)
    assert len(LEAVES) >= 23 and outputs >= 23


def _word(action: argparse.Action, value: str) -> list[str]:
    return [action.option_strings[0], value] if action.option_strings else [value]


def _cases():
    for path, parser in LEAVES.items():
        actions = [a for a in parser._actions if file_role(a) is not None
                   and not getattr(a, "alias_of", None)]
        outs = [a for a in actions if file_role(a).kind != "input"]
        ins = [a for a in actions if file_role(a).kind == "input"]
        for out in outs:
            for inp in ins:
                for via in ("name", "symlink", "hardlink"):
                    yield pytest.param(path, out.dest, inp.dest, via,
                                       id=f"{'-'.join(path)}:{out.dest}={inp.dest}:{via}")


def _action(path, dest) -> argparse.Action:
    return next(a for a in LEAVES[path]._actions if a.dest == dest)


@pytest.mark.parametrize("path,out_dest,in_dest,via", list(_cases()))
def test_no_output_of_any_command_is_one_of_its_inputs(tmp_path, monkeypatch, capsys, path, out_dest,
                                                      in_dest, via):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(cli, "_parser", lambda: PARSER)  # built once: the walk is the point
    out, inp = _action(path, out_dest), _action(path, in_dest)
    Path("input.dat").write_text("the input, to keep\n")
    Path("other.dat").write_text("another input\n")
    role = file_role(out)
    if role.kind == "folder":
        Path("folder").mkdir()
        held = list(role.holds())
        target = Path("folder") / held[-1]  # the last: for demo, a file in its data/ folder
        target.parent.mkdir(parents=True, exist_ok=True)
        out_value = "folder"
    else:
        target = Path("output.dat")
        out_value = str(target)
    if via == "name" and role.kind != "folder":
        out_value = "input.dat"
    elif via == "name":
        target.symlink_to(Path("input.dat").resolve())  # a folder's file can only be a link
    elif via == "symlink":
        target.symlink_to(Path("input.dat").resolve())
    else:
        os.link("input.dat", target)
    argv = [*path, *_word(out, out_value), *_word(inp, "input.dat")]
    argv += required_argv(LEAVES[path], {out.dest, inp.dest},
                           {"out": "elsewhere.out", "other": "other.dat"})
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2, f"{argv}: exit {code}, {err}"
    assert "never overwrites its own input" in err and "Traceback" not in err, err
    assert Path("input.dat").read_text() == "the input, to keep\n"
    assert not Path("elsewhere.out").exists()


# ---------------------------------------------------------------- the cases of issue 19 item 9
@pytest.fixture
def cal(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    write_calibration("cal.json", Calibration.paper_table5())
    return Path("cal.json").read_bytes()


def _fiducials():
    import numpy as np

    from trusbot.io import write_table
    image = np.random.default_rng(0).uniform(-20, 20, (8, 3))
    base = image + [0.0, -45.0, -150.0]
    write_table("F.csv", {**{f"image_{a}_mm": image[:, i] for i, a in enumerate("xyz")},
                          **{f"base_{a}_mm": base[:, i] for i, a in enumerate("xyz")}})


@pytest.mark.parametrize("via", ["name", "symlink"])
def test_register_does_not_overwrite_its_calibration(cal, capsys, via):
    _fiducials()
    out = "cal.json"
    if via == "symlink":
        os.symlink("cal.json", "reg.json")
        out = "reg.json"
    assert main(["register", "F.csv", "--params", "cal.json", "--out", out]) == 2
    assert "--out is the input --params" in capsys.readouterr().err
    assert Path("cal.json").read_bytes() == cal


def test_simulate_fiducials_does_not_overwrite_its_calibration(cal, capsys):
    assert main(["simulate", "fiducials", "--params", "cal.json", "--out", "cal.json"]) == 2
    assert "--out is the input --params" in capsys.readouterr().err
    assert Path("cal.json").read_bytes() == cal


def test_plan_figure_is_not_the_registration(cal, capsys):
    _fiducials()
    assert main(["register", "F.csv", "--out", "reg.json"]) == 0
    registration = Path("reg.json").read_bytes()
    os.symlink("reg.json", "r.png")
    assert main(["plan", "--image", "1", "2", "-50", "--registration", "reg.json", "--figure", "r.png"]) == 2
    assert "--figure is the input --registration" in capsys.readouterr().err
    assert Path("reg.json").read_bytes() == registration


def test_serve_record_folder_does_not_hold_the_calibration(cal, capsys):
    Path("rec").mkdir()
    os.symlink(Path("cal.json").resolve(), "rec/joint_log.json")
    assert main(["serve", "--port", "0", "--params", "cal.json", "--record", "rec"]) == 2
    err = capsys.readouterr().err
    assert "--record (rec/joint_log.json) is the input --params" in err
    assert Path("cal.json").read_bytes() == cal


def test_demo_folder_does_not_hold_the_geometry(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    Path("geometry.toml").write_text("[planning]\nmax_tilt_deg = 25.0\n")
    Path("report").mkdir()
    os.link("geometry.toml", "report/results.json")
    assert main(["demo", "--out", "report", "--config", "geometry.toml", "--force"]) == 2
    assert "--out (report/results.json) is the input --config" in capsys.readouterr().err
    assert Path("geometry.toml").read_text() == "[planning]\nmax_tilt_deg = 25.0\n"


def test_an_empty_folder_name_is_refused(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["demo", "--out", ""]) == 2
    assert "an empty path names no folder" in capsys.readouterr().err


def test_every_command_is_added_by_add_command_so_that_main_checks_its_files():
    assert all(parser.get_default("command_parser") is parser for parser in LEAVES.values())

"""The command line as a whole: parser structure, options every command shares, exit codes."""

import argparse
import logging

import pytest

import trusbot
from trusbot import cli
from trusbot.cli import EXIT_INTERRUPTED, main

from cli_parsers import leaf_parsers as _leaf_parsers


def test_every_flag_of_every_command_has_help():
    missing = [f"{' '.join(path)} {a.option_strings or a.dest}"
               for path, p in _leaf_parsers(cli._parser())
               for a in p._actions if not a.help and not isinstance(a, argparse._HelpAction)]
    assert missing == []


def test_truth_help_names_the_twins_real_default_with_its_assumed_serial_errors():
    # the default truth is Table 5 plus the probe and needle errors trusbot assumes (twin_truth)
    helps = {" ".join(path): a.help for path, p in _leaf_parsers(cli._parser())
             for a in p._actions if "--truth" in a.option_strings}
    assert {"simulate stage", "simulate needle", "sim"} <= set(helps)
    for path, text in helps.items():
        assert "Table 5" in text and "twin_truth" in text, (path, text)


def test_version(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"trusbot {trusbot.__version__}"


@pytest.mark.parametrize("argv", [
    ["simulate", "stage", "--protocol", "verification"],    # an assembly flag
    ["simulate", "assembly", "--poses", "p.csv"],           # a stage flag
    ["simulate", "assembly", "--stage", "top"],
    ["calibrate", "assembly", "x.csv", "--stage", "top"],
    ["calibrate", "tool", "x.csv"],
])
def test_flags_of_the_other_kind_are_refused(tmp_path, capsys, argv):
    assert main([*argv, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "unrecognized arguments" in err or "invalid choice" in err
    assert not (tmp_path / "o").exists()


def test_config_after_the_command_and_before_it(tmp_path, capsys):
    cfg = tmp_path / "g.toml"
    cfg.write_text("[top]\nr_mm = 'big'\n")
    assert main(["workspace", "--config", str(cfg)]) == 2
    assert "r_mm = 'big' is not a number" in capsys.readouterr().err
    assert main(["simulate", "--config", str(cfg), "stage", "--out", str(tmp_path / "s.csv")]) == 2
    assert "r_mm = 'big' is not a number" in capsys.readouterr().err
    # the one after the command wins
    assert main(["--config", str(cfg), "workspace", "--config", str(tmp_path / "none.toml")]) == 2
    assert "none.toml" in capsys.readouterr().err


def test_ctrl_c_exits_130(monkeypatch, capsys):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt
    monkeypatch.setattr("trusbot.workspace.analyse_workspace", interrupted)
    assert main(["workspace"]) == EXIT_INTERRUPTED == 130
    assert "interrupted" in capsys.readouterr().err


def test_log_file_gets_the_command_log_and_is_detached_afterwards(tmp_path, monkeypatch):
    log = tmp_path / "run.log"

    def informative(*args, **kwargs):
        logging.getLogger("trusbot.test").debug("a debug line")
        raise trusbot.TrusbotError("stop here")
    monkeypatch.setattr("trusbot.calibration.calibrate_stage", informative)
    data = tmp_path / "s.csv"
    assert main(["simulate", "stage", "--out", str(data), "--scenario", "ideal"]) == 0
    before = list(logging.getLogger().handlers)
    assert main(["calibrate", "stage", str(data), "--stage", "top", "--log-file", str(log)]) == 2
    assert "a debug line" in log.read_text()
    assert logging.getLogger().handlers == before


def test_log_file_that_cannot_be_opened_exit_2(tmp_path, capsys):
    assert main(["demo", "--log-file", str(tmp_path / "no" / "x.log"), "--out", str(tmp_path)]) == 2
    assert "--log-file" in capsys.readouterr().err

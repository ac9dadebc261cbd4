"""What a user meets when a command line is mistyped (issue 21 item 5): the command's own usage,
a suggestion, case-insensitive choices, --stage from the file's tag, one name per kind of file
(old names kept, hidden)."""

from __future__ import annotations

import json

import pytest

from trusbot.cli import main


@pytest.fixture(scope="module")
def top_csv(tmp_path_factory):
    d = tmp_path_factory.mktemp("stage")
    assert main(["simulate", "stage", "--stage", "top", "--out", str(d / "top.csv")]) == 0
    return d / "top.csv"


@pytest.mark.parametrize("argv,usage,hint", [
    (["plan", "--targt", "0", "0", "-200"], "usage: trusbot plan ", "did you mean '--target'?"),
    (["plan", "--target", "0", "0", "-200", "--figur=x.png"], "usage: trusbot plan ", "did you mean '--figure'?"),
    (["plan", "--targ", "0", "0", "-200"], "usage: trusbot plan ", "did you mean '--target'?"),
    (["calibrate", "stage", "x.csv", "--metod", "map"], "usage: trusbot calibrate stage ",
     "did you mean '--method'?"),
    (["simulat", "stage"], "usage: trusbot [-h]", "did you mean 'simulate'?"),
    (["simulate", "stag"], "usage: trusbot simulate ", "did you mean 'stage'?"),
    (["calibrate", "stage", "x.csv", "--method", "infopsoo"], "usage: trusbot calibrate stage ",
     "did you mean 'infopso'?"),
    (["serve", "--seed", "abc"], "usage: trusbot serve ", "'abc' is not an integer"),
])
def test_a_mistyped_flag_or_command_gets_its_commands_usage_and_a_suggestion(capsys, argv, usage, hint):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(usage), err
    assert hint in err and "Traceback" not in err


def test_a_word_close_to_nothing_gets_no_suggestion(capsys):
    assert main(["plan", "--zzzzzz"]) == 2
    err = capsys.readouterr().err
    assert "unrecognized arguments: --zzzzzz" in err and "did you mean" not in err


def test_choices_are_case_insensitive(top_csv, capsys):
    assert main(["calibrate", "stage", str(top_csv), "--stage", "TOP", "--method", "MAP", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["method"] == "map"


def test_stage_is_taken_from_the_files_tag_and_refused_when_they_disagree(top_csv, capsys):
    assert main(["calibrate", "stage", str(top_csv), "--method", "lm", "--json"]) == 0
    out = capsys.readouterr()
    assert "--stage top, from the stage= tag" in out.err
    assert main(["calibrate", "stage", str(top_csv), "--stage", "bottom", "--method", "lm"]) == 2
    assert "holds measurements of the top stage" in capsys.readouterr().err
    joints = top_csv.parent / "joints.csv"  # a pose file tagged with its stage
    joints.write_text("# trusbot: kind=stage stage=bottom\ntheta1_rad,theta2_rad\n0.1,0.8\n")
    assert main(["fk", str(joints)]) == 0
    assert "fk bottom stage" in capsys.readouterr().err


def test_a_file_without_a_stage_tag_needs_stage(tmp_path, capsys):
    rows = tmp_path / "joints.csv"
    rows.write_text("theta1_rad,theta2_rad\n0.1,0.8\n")
    assert main(["fk", str(rows)]) == 2
    assert "carries no stage tag" in capsys.readouterr().err
    assert main(["fk", str(rows), "--stage", "top"]) == 0


def test_fk_and_ik_take_their_rows_by_place_and_by_the_old_hidden_in(tmp_path, capsys):
    rows = tmp_path / "points.csv"
    rows.write_text("x_mm,y_mm\n0,5\n")
    assert main(["ik", str(rows), "--stage", "top"]) == 0
    by_place = capsys.readouterr().out
    assert main(["ik", "--in", str(rows), "--stage", "top"]) == 0
    assert capsys.readouterr().out == by_place
    assert main(["ik", str(rows), "--in", str(rows), "--stage", "top"]) == 2
    assert "CSV and --in are two names of one argument" in capsys.readouterr().err
    assert main(["ik", "--stage", "top"]) == 2
    assert "the following arguments are required: CSV" in capsys.readouterr().err
    assert main(["ik", "--help"]) == 0
    assert "--in" not in capsys.readouterr().out  # hidden


def test_view_takes_figure_as_well_as_out(tmp_path, capsys):
    q = ["0", "0", "-0.2618", "0.2618", "-0.2618", "0.2618", "0", "0"]
    assert main(["view", "--joints", *q, "--figure", str(tmp_path / "a.png")]) == 0
    assert (tmp_path / "a.png").stat().st_size > 0
    assert main(["view", "--joints", *q]) == 2
    assert "the following arguments are required: --out" in capsys.readouterr().err


def test_every_command_names_its_files_the_same_way():
    """The main data file by its place, --params the calibration, --config the geometry, --out the
    file (or folder) the command makes, --figure a drawing beside a printed result."""
    import argparse

    from trusbot import cli
    from trusbot.cli._files import file_role

    from cli_parsers import leaf_parsers
    for path, parser in leaf_parsers(cli._parser()):
        for action in parser._actions:
            role = file_role(action)
            if role is None or action.help is argparse.SUPPRESS:
                continue
            names = set(action.option_strings)
            if "--params" in names or "--truth" in names:
                assert action.metavar == "CAL", (path, names)
            if role.kind == "output" and not names & {"--out", "--figure", "--log-file"}:
                pytest.fail(f"{' '.join(path)} {names}: an output is --out, --figure or --log-file")
            if names == {"--figure"}:
                assert role.suffixes is not None, path

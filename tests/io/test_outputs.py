"""An output is never one of the command's inputs, and is checked before any work."""

import os

import pytest

from trusbot.errors import OutputFileError
from trusbot.io.outputs import check_output, check_outputs, same_file


@pytest.fixture
def top(tmp_path):
    path = tmp_path / "top.csv"
    path.write_text("theta1_rad,theta2_rad,x_mm,y_mm\n")
    return path


def test_same_name(top):
    with pytest.raises(OutputFileError, match="--out is the input CSV; a command never overwrites"):
        check_outputs({"--out": top}, {"CSV": top})


def test_other_spelling_of_the_same_name(top, monkeypatch):
    monkeypatch.chdir(top.parent)
    with pytest.raises(OutputFileError, match="--out is the input --truth"):
        check_outputs({"--out": "./sub/../top.csv"}, {"--truth": "top.csv"})


def test_through_a_symbolic_link(top):
    link = top.parent / "link.csv"
    link.symlink_to(top)
    with pytest.raises(OutputFileError, match=r"--out is the input --poses \(.*top.csv, through a link\)"):
        check_outputs({"--out": link}, {"--poses": top})


def test_through_a_hard_link(top):
    hard = top.parent / "hard.csv"
    os.link(top, hard)
    assert same_file(hard, top)
    with pytest.raises(OutputFileError, match="through a link"):
        check_outputs({"--out": hard}, {"--evaluate": top})


def test_two_outputs_naming_one_file(tmp_path):
    with pytest.raises(OutputFileError, match="--figure and --out name the same file"):
        check_outputs({"--out": tmp_path / "a.png", "--figure": tmp_path / "a.png"})


def test_distinct_files_pass_and_none_is_skipped(top, tmp_path):
    check_outputs({"--out": tmp_path / "cal.json", "--figure": None}, {"CSV": top, "--params": None})


def test_output_checks(tmp_path):
    with pytest.raises(OutputFileError, match="folder .*missing does not exist"):
        check_output(tmp_path / "missing" / "a.csv")
    with pytest.raises(OutputFileError, match="is a folder"):
        check_output(tmp_path)
    with pytest.raises(OutputFileError, match=r"--figure: '.xyz' is not a supported format; use one of .pdf, .png"):
        check_output(tmp_path / "w.xyz", label="--figure", suffixes={".png", ".pdf"})
    with pytest.raises(OutputFileError, match="--figure needs a file name ending in one of"):
        check_output(tmp_path / "w", label="--figure", suffixes={".png"})
    assert check_output(tmp_path / "W.PNG", suffixes={".png"}) == tmp_path / "W.PNG"

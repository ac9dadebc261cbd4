"""Figures: the path is checked before drawing, and written atomically."""

import pytest

from trusbot.errors import OutputFileError
from trusbot.report.figures import FIGURE_SUFFIXES, check_figure_path, save


def _figure():
    import matplotlib.pyplot as plt
    fig = plt.figure()
    fig.gca().plot([0, 1])
    return fig


@pytest.mark.parametrize("name,match", [
    ("w.xyz", r"'.xyz' is not a supported format; use one of .*\.png"),
    ("w", "needs a file name ending in one of"),
    ("w.pgf", "not a supported format"),
    ("missing/w.png", "folder missing does not exist"),
])
def test_bad_figure_paths_are_output_errors(tmp_path, monkeypatch, name, match):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(OutputFileError, match=match):
        check_figure_path(name)
    with pytest.raises(OutputFileError, match=match):
        save(_figure(), name)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("suffix", [".png", ".pdf", ".svg"])
def test_figure_written_in_the_format_of_its_name(tmp_path, suffix):
    path = save(_figure(), tmp_path / f"f{suffix}")
    head = path.read_bytes()[:5]
    assert head == {".png": b"\x89PNG\r", ".pdf": b"%PDF-", ".svg": b"<?xml"}[suffix]
    assert {".png", ".pdf", ".svg", ".jpg"} <= FIGURE_SUFFIXES
    assert [p.name for p in tmp_path.iterdir()] == [path.name]

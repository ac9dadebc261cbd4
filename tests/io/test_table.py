"""The generic CSV tables (io/table.py): what any table file gets, whatever it holds."""

import numpy as np
import pytest

from trusbot import DataFileError
from trusbot.io.table import TAG_PREFIX, format_table, parse_table, read_table, write_table


def test_a_table_round_trips_numbers_exactly_text_columns_and_tags(tmp_path):
    x = np.array([0.1, 1 / 3, -2e-17])
    path = tmp_path / "t.csv"
    write_table(path, {"a_mm": x, "note": ["one", "two, with a comma", ""]}, tags={"kind": "test", "who": "a b"})
    assert path.read_text().splitlines()[0] == f"{TAG_PREFIX} kind=test who=a_b"
    t = read_table(path, ["a_mm"])
    np.testing.assert_array_equal(t.numbers["a_mm"], x)
    assert t.extra_columns() == {"note": ["one", "two, with a comma", ""]}
    assert t.tags == {"kind": "test", "who": "a_b"} and len(t) == 3 and t.lines == (3, 4, 5)


def test_nan_is_written_empty_and_read_back_refused_with_its_line_and_column():
    text = format_table({"a_mm": np.array([1.0, np.nan]), "b_mm": np.array([2.0, 3.0])})
    assert text.splitlines() == ["a_mm,b_mm", "1.0,2.0", ",3.0"]
    with pytest.raises(DataFileError, match="'' is not a number") as info:
        parse_table(text, ["a_mm"], source="s.csv")
    assert "line 3" in str(info.value)


@pytest.mark.parametrize("raw,match", [
    ("a_mm,a_mm\n1,2\n", "column 'a_mm' appears twice"),
    ("b\n1\n", "missing column 'a_mm'"),
    ("# only a comment\n", "the file is empty"),
    ("a_mm\n1,2\n", "row has 2 fields, the header has 1"),
    ("a_rad\n13\n", "more than two turns"),
    (f"{TAG_PREFIX} kind\na_mm\n1\n", "is not key=value"),
])
def test_malformed_tables_are_refused(raw, match):
    with pytest.raises(DataFileError, match=match):
        parse_table(raw, ["a_rad" if "a_rad" in raw else "a_mm"], source="s.csv")


def test_too_few_rows_say_what_was_expected():
    with pytest.raises(DataFileError, match="1 rows of poses; at least 2 are needed"):
        parse_table("a_mm\n1\n", ["a_mm"], source="s.csv", min_rows=2, what="poses")

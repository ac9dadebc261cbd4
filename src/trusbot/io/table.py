"""CSV tables: read with validation (sizes, fields, finite numbers, tag line), written atomically.

The generic part of every CSV file trusbot reads and writes (the measurement files of
:mod:`.measurements`, pose files, fiducials): a header on the first line that is not a comment,
one row a line, the required columns finite numbers (``_rad`` ones within two turns), extra
columns kept as text. Lines before the header that start with ``#`` are comments; one starting
with :data:`TAG_PREFIX` holds ``key=value`` tags naming what the file holds. Line numbers in
messages are the file's own lines.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from ..errors import DataFileError
from .atomic import write_text_atomic
from .measurement_checks import MAX_ANGLE_RAD
from .reading import MAX_CSV_BYTES, MAX_CSV_ROWS, parse_number, read_text

__all__ = ["TAG_PREFIX", "Column", "Table", "read_table", "parse_table", "format_table", "write_table"]

#: The comment that starts a tag line: ``# trusbot: kind=stage stage=top protocol=radial``.
TAG_PREFIX = "# trusbot:"

#: One column of a table to write: an array or a list of values (numbers or text).
Column = np.ndarray | Sequence[Any]


@dataclass(frozen=True)
class Table:
    """A validated CSV table: the required columns as floats, every column as text."""

    path: str
    header: tuple[str, ...]
    numbers: dict[str, np.ndarray]
    text: dict[str, list[str]]
    lines: tuple[int, ...] = ()
    tags: dict[str, str] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(next(iter(self.text.values()))) if self.text else 0

    def extra_columns(self) -> dict[str, list[str]]:
        return {k: v for k, v in self.text.items() if k not in self.numbers}


def read_table(path: str | Path, required: Sequence[str], *, min_rows: int = 1,
               what: str = "measurements", max_angle_rad: float | None = MAX_ANGLE_RAD) -> Table:
    """Read a CSV table whose ``required`` columns must be finite numbers.

    Raises
    ------
    DataFileError
        Missing, unreadable or non-regular file, larger than
        :data:`~trusbot.io.reading.MAX_CSV_BYTES` or with more than
        :data:`~trusbot.io.reading.MAX_CSV_ROWS` rows, not UTF-8, not CSV; empty
        file, missing column (line 1), a row with another number of fields, a
        non-number, NaN or inf (its line and column), a ``_rad`` value more than two
        turns (4π) from zero, a malformed tag line, too few rows.
    """
    path = Path(path)
    raw = read_text(path, max_bytes=MAX_CSV_BYTES, what="CSV file")
    return parse_table(raw, required, source=str(path), min_rows=min_rows, what=what,
                       max_angle_rad=max_angle_rad)


def parse_table(raw: str, required: Sequence[str], *, source: str, min_rows: int = 1,
                what: str = "measurements", max_angle_rad: float | None = MAX_ANGLE_RAD) -> Table:
    """:func:`read_table` on text already read.

    ``max_angle_rad`` bounds every ``_rad`` column (None: the caller checks angles itself,
    as the measurement readers do, which judge Δ first).
    """
    rows = _csv_rows(raw, source)
    # Blank lines keep their numbers; they are skipped, not errors.
    numbered = [(i + 1, r) for i, r in enumerate(rows) if any(c.strip() for c in r)]
    tags: dict[str, str] = {}
    while numbered and numbered[0][1][0].lstrip().startswith("#"):
        line, cells = numbered.pop(0)
        comment = ",".join(cells).strip()
        if comment.startswith(TAG_PREFIX):
            tags.update(_parse_tags(comment, source, line))
    if not numbered:
        raise DataFileError(source, "the file is empty: expected a header row with "
                            f"{', '.join(required)}", line=1)
    header_line, header_cells = numbered[0]
    header = tuple(h.strip() for h in header_cells)
    for name in required:
        if name not in header:
            raise DataFileError(source, f"missing column '{name}'; the header has "
                                f"{', '.join(header) or 'nothing'}", line=header_line, column=name)
    if len(set(header)) != len(header):
        dup = next(h for h in header if header.count(h) > 1)
        raise DataFileError(source, f"column '{dup}' appears twice", line=header_line, column=dup)
    body = numbered[1:]
    text: dict[str, list[str]] = {h: [] for h in header}
    numbers = {name: np.empty(len(body)) for name in required}
    index = {name: header.index(name) for name in required}
    for k, (line, row) in enumerate(body):
        if len(row) != len(header):
            raise DataFileError(source, f"row has {len(row)} fields, the header has {len(header)}",
                                line=line)
        for h, cell in zip(header, row):
            text[h].append(cell)
        for name, j in index.items():
            cell = row[j].strip()
            try:
                value = parse_number(cell)
            except ValueError:
                raise DataFileError(source, f"'{cell}' is not a number", line=line, column=name) from None
            if not math.isfinite(value):
                raise DataFileError(source, f"{cell} is not a finite number", line=line, column=name)
            if max_angle_rad is not None and name.endswith("_rad") and abs(value) > max_angle_rad:
                raise DataFileError(
                    source, f"{value:g} rad is more than two turns (4π) from zero: not a joint angle "
                    "of this robot (degrees? columns ending in _rad take radians)", line=line,
                    column=name)
            numbers[name][k] = value
    if len(body) < min_rows:
        raise DataFileError(source, f"{len(body)} rows of {what}; at least {min_rows} are needed")
    return Table(path=source, header=header, numbers=numbers, text=text,
                 lines=tuple(line for line, _ in body), tags=tags)


def _parse_tags(comment: str, source: str, line: int) -> dict[str, str]:
    tags = {}
    for token in comment[len(TAG_PREFIX):].split():
        key, sep, value = token.partition("=")
        if not sep or not key or not value:
            raise DataFileError(source, f"tag line: '{token}' is not key=value (e.g. "
                                f"'{TAG_PREFIX} kind=stage stage=top protocol=radial')", line=line)
        tags[key] = value
    return tags


def _csv_rows(raw: str, source: str) -> list[list[str]]:
    """The rows of CSV text, at most :data:`~trusbot.io.reading.MAX_CSV_ROWS` of data."""
    reader = csv.reader(io.StringIO(raw))
    rows: list[list[str]] = []
    filled = 0  # header and data rows (blank lines are kept for their numbers, not counted)
    try:
        for row in reader:
            rows.append(row)
            filled += any(c.strip() for c in row)
            if filled > MAX_CSV_ROWS + 1:
                raise DataFileError(source, f"more than {MAX_CSV_ROWS} rows, the most trusbot "
                                    "reads from a CSV file", line=reader.line_num)
    except csv.Error as exc:
        reason = str(exc)
        if "field larger than field limit" in reason:
            reason = (f"a field is longer than {csv.field_size_limit()} characters, the most a "
                      "CSV field may hold")
        raise DataFileError(source, f"not a valid CSV file: {reason}", line=reader.line_num) from None
    return rows


def format_table(columns: Mapping[str, Column], tags: Mapping[str, str] | None = None) -> str:
    """CSV text of ``{column: values}``; floats in their shortest exact form.

    With ``tags``, the first line is ``# trusbot: key=value ...`` (see :func:`measurement_tags`).
    """
    names = list(columns)
    n = len(columns[names[0]]) if names else 0
    out = io.StringIO()
    if tags:
        out.write(TAG_PREFIX + " " + " ".join(f"{k}={'_'.join(str(v).split()) or '_'}"
                                              for k, v in tags.items()) + "\n")
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(names)
    for i in range(n):
        writer.writerow([_cell(columns[name][i]) for name in names])
    return out.getvalue()


def _cell(value) -> str:
    if isinstance(value, (float, np.floating)):
        return "" if math.isnan(value) else repr(float(value))
    if isinstance(value, (np.integer,)):
        return str(int(value))
    return str(value)


def write_table(path: str | Path, columns: Mapping[str, Column],
                tags: Mapping[str, str] | None = None) -> None:
    """Write ``{column: values}`` (after a tag line, with ``tags``) as CSV atomically."""
    write_text_atomic(path, format_table(columns, tags))

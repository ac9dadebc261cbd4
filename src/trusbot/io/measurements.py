"""Measurement CSV files (DESIGN.md §7): read with validation, written atomically.

Stage file: ``theta1_rad,theta2_rad,x_mm,y_mm``. Assembly file:
``theta_t1_rad,theta_t2_rad,theta_b1_rad,theta_b2_rad,ins_x_mm,ins_y_mm,ins_z_mm,
tip_x_mm,tip_y_mm,tip_z_mm``. One measurement a row, header on line 1. Extra
columns are allowed and kept (as text) so that a rewritten file loses nothing.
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
from .reading import MAX_CSV_BYTES, MAX_CSV_ROWS, read_text

__all__ = [
    "STAGE_COLUMNS", "ASSEMBLY_COLUMNS", "Table", "read_table", "parse_table", "format_table",
    "write_table", "StageData", "AssemblyData", "read_stage_csv", "read_assembly_csv",
    "write_stage_csv", "write_assembly_csv", "Column",
]

#: One column of a table to write: an array or a list of values (numbers or text).
Column = np.ndarray | Sequence[Any]

STAGE_COLUMNS = ("theta1_rad", "theta2_rad", "x_mm", "y_mm")
ASSEMBLY_COLUMNS = ("theta_t1_rad", "theta_t2_rad", "theta_b1_rad", "theta_b2_rad",
                    "ins_x_mm", "ins_y_mm", "ins_z_mm", "tip_x_mm", "tip_y_mm", "tip_z_mm")


@dataclass(frozen=True)
class Table:
    """A validated CSV table: the required columns as floats, every column as text."""

    path: str
    header: tuple[str, ...]
    numbers: dict[str, np.ndarray]
    text: dict[str, list[str]]

    def __len__(self) -> int:
        return len(next(iter(self.text.values()))) if self.text else 0

    def extra_columns(self) -> dict[str, list[str]]:
        return {k: v for k, v in self.text.items() if k not in self.numbers}


def read_table(path: str | Path, required: Sequence[str], *, min_rows: int = 1,
               what: str = "measurements") -> Table:
    """Read a CSV table whose ``required`` columns must be finite numbers.

    Raises
    ------
    DataFileError
        Missing, unreadable or non-regular file, larger than
        :data:`~trusbot.io.reading.MAX_CSV_BYTES` or with more than
        :data:`~trusbot.io.reading.MAX_CSV_ROWS` rows, not UTF-8, not CSV; empty
        file, missing column (line 1), a row with another number of fields, a
        non-number, NaN or inf (its line and column), a ``_rad`` value beyond ±2π (looks like degrees), too few rows.
    """
    path = Path(path)
    raw = read_text(path, max_bytes=MAX_CSV_BYTES, what="CSV file")
    return parse_table(raw, required, source=str(path), min_rows=min_rows, what=what)


def parse_table(raw: str, required: Sequence[str], *, source: str, min_rows: int = 1,
                what: str = "measurements") -> Table:
    """:func:`read_table` on text already read."""
    rows = _csv_rows(raw, source)
    # Blank lines keep their numbers; they are skipped, not errors.
    numbered = [(i + 1, r) for i, r in enumerate(rows) if any(c.strip() for c in r)]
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
                value = float(cell)
            except ValueError:
                raise DataFileError(source, f"'{cell}' is not a number", line=line, column=name) from None
            if not math.isfinite(value):
                raise DataFileError(source, f"{cell} is not a finite number", line=line, column=name)
            if name.endswith("_rad") and abs(value) > 2.0 * math.pi:
                raise DataFileError(
                    source, f"{value:g} looks like degrees (beyond ±2π); columns ending in _rad "
                    "take radians", line=line, column=name)
            numbers[name][k] = value
    if len(body) < min_rows:
        raise DataFileError(source, f"{len(body)} rows of {what}; at least {min_rows} are needed")
    return Table(path=source, header=header, numbers=numbers, text=text)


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


def format_table(columns: Mapping[str, Column]) -> str:
    """CSV text of ``{column: values}``; floats in their shortest exact form."""
    names = list(columns)
    n = len(columns[names[0]]) if names else 0
    out = io.StringIO()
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


def write_table(path: str | Path, columns: Mapping[str, Column]) -> None:
    """Write ``{column: values}`` as CSV atomically."""
    write_text_atomic(path, format_table(columns))


@dataclass(frozen=True)
class StageData:
    """Single-stage measurements: commanded joints and the tracked end position.

    Attributes
    ----------
    joints : ndarray, shape (M, 2), rad
    xy_mm : ndarray, shape (M, 2), mm
    extra : dict of column name to list of str
    """

    joints: np.ndarray
    xy_mm: np.ndarray
    extra: dict[str, list[str]] = field(default_factory=dict)

    def __len__(self) -> int:
        return self.joints.shape[0]

    def columns(self) -> dict[str, Column]:
        cols: dict[str, Column] = {
            "theta1_rad": self.joints[:, 0], "theta2_rad": self.joints[:, 1],
            "x_mm": self.xy_mm[:, 0], "y_mm": self.xy_mm[:, 1]}
        cols.update(self.extra)
        return cols

    def subset(self, rows: np.ndarray) -> StageData:
        rows = np.asarray(rows)
        return StageData(self.joints[rows], self.xy_mm[rows],
                         {k: [v[i] for i in np.arange(len(self))[rows]] for k, v in self.extra.items()})


@dataclass(frozen=True)
class AssemblyData:
    """Assembly measurements: positioner joints, tracked T2 (ins) and needle tip point.

    Attributes
    ----------
    joints : ndarray, shape (N, 4), rad
    ins_mm, tip_mm : ndarray, shape (N, 3), mm
    extra : dict of column name to list of str
    """

    joints: np.ndarray
    ins_mm: np.ndarray
    tip_mm: np.ndarray
    extra: dict[str, list[str]] = field(default_factory=dict)

    def __len__(self) -> int:
        return self.joints.shape[0]

    def columns(self) -> dict[str, Column]:
        cols: dict[str, Column] = {name: self.joints[:, i] for i, name in enumerate(ASSEMBLY_COLUMNS[:4])}
        for i, axis in enumerate("xyz"):
            cols[f"ins_{axis}_mm"] = self.ins_mm[:, i]
        for i, axis in enumerate("xyz"):
            cols[f"tip_{axis}_mm"] = self.tip_mm[:, i]
        cols.update(self.extra)
        return cols


def read_stage_csv(path: str | Path, *, min_rows: int = 7) -> StageData:
    """Read a single-stage measurement file (at least ``min_rows`` rows: 7 parameters)."""
    t = read_table(path, STAGE_COLUMNS, min_rows=min_rows, what="stage measurements")
    n = t.numbers
    return StageData(np.column_stack([n["theta1_rad"], n["theta2_rad"]]),
                     np.column_stack([n["x_mm"], n["y_mm"]]), t.extra_columns())


def read_assembly_csv(path: str | Path, *, min_rows: int = 6) -> AssemblyData:
    """Read an assembly (or verification) measurement file (at least ``min_rows`` rows)."""
    t = read_table(path, ASSEMBLY_COLUMNS, min_rows=min_rows, what="assembly measurements")
    n = t.numbers
    return AssemblyData(np.column_stack([n[c] for c in ASSEMBLY_COLUMNS[:4]]),
                        np.column_stack([n[c] for c in ASSEMBLY_COLUMNS[4:7]]),
                        np.column_stack([n[c] for c in ASSEMBLY_COLUMNS[7:10]]),
                        t.extra_columns())


def write_stage_csv(path: str | Path, data: StageData) -> None:
    write_table(path, data.columns())


def write_assembly_csv(path: str | Path, data: AssemblyData) -> None:
    write_table(path, data.columns())

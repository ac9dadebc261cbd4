"""Fiducial files for image-to-robot registration (``trusbot register``).

CSV, header on line 1, one fiducial a row, the same point in both frames:
``image_x_mm,image_y_mm,image_z_mm,base_x_mm,base_y_mm,base_z_mm`` (mm). Extra
columns (a label) are allowed and kept; the eight joint columns of ``JOINT_NAMES``, when
present, say where the robot was (``trusbot register --params`` then models its error).
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import DataFileError
from ..params import JOINT_NAMES
from .table import Column, parse_table, write_table
from .reading import MAX_CSV_BYTES, read_text

__all__ = ["FIDUCIAL_COLUMNS", "MAX_FIDUCIAL_MM", "FiducialData", "read_fiducials_csv", "write_fiducials_csv"]

FIDUCIAL_COLUMNS = ("image_x_mm", "image_y_mm", "image_z_mm", "base_x_mm", "base_y_mm", "base_z_mm")
#: Largest |coordinate| of a fiducial, mm, in the image and in the base frame: the fiducials lie
#: at the prostate, within the robot's reach (a larger number is a unit slip or a corrupt file).
MAX_FIDUCIAL_MM = 1000.0


@dataclass(frozen=True)
class FiducialData:
    """Paired fiducials.

    Attributes
    ----------
    image_mm, base_mm : ndarray, shape (N, 3), mm
    lines : ndarray of int, shape (N,)
        File line of each fiducial (header = line 1); 0 when not from a file.
    extra : dict of column name to list of str
    """

    image_mm: np.ndarray
    base_mm: np.ndarray
    lines: np.ndarray
    extra: dict[str, list[str]] = field(default_factory=dict)

    def __len__(self) -> int:
        return self.image_mm.shape[0]

    def joints(self, source: str = "<fiducials>") -> np.ndarray | None:
        """The robot joints of each fiducial, (N, 8), if the file has all eight joint columns.

        Raises
        ------
        DataFileError
            A joint cell that is not a finite number (its line and column).
        """
        if not all(name in self.extra for name in JOINT_NAMES):
            return None
        out = np.empty((len(self), 8))
        for j, name in enumerate(JOINT_NAMES):
            for i, cell in enumerate(self.extra[name]):
                try:
                    out[i, j] = float(cell)
                except ValueError:
                    out[i, j] = math.nan
                if not math.isfinite(out[i, j]):
                    raise DataFileError(source, f"'{cell}' is not a finite number",
                                        line=int(self.lines[i]), column=name)
        return out

    def columns(self) -> dict[str, Column]:
        cols: dict[str, Column] = {}
        for i, axis in enumerate("xyz"):
            cols[f"image_{axis}_mm"] = self.image_mm[:, i]
        for i, axis in enumerate("xyz"):
            cols[f"base_{axis}_mm"] = self.base_mm[:, i]
        cols.update(self.extra)
        return cols


def read_fiducials_csv(path: str | Path, *, min_rows: int = 3) -> FiducialData:
    """Read a fiducial file; at least ``min_rows`` (3) fiducials.

    Raises
    ------
    DataFileError
        As :func:`trusbot.io.read_table` (missing column, non-number, NaN, its line and
        column), a coordinate beyond :data:`MAX_FIDUCIAL_MM`, and fewer than 3 rows.
    """
    path = Path(path)
    raw = read_text(path, max_bytes=MAX_CSV_BYTES, what="fiducial file")  # bounded: not /dev/zero
    t = parse_table(raw, FIDUCIAL_COLUMNS, source=str(path), min_rows=min_rows, what="fiducials")
    # the same rule as parse_table: blank lines keep their numbers and are skipped
    numbered = [i + 1 for i, r in enumerate(csv.reader(io.StringIO(raw))) if any(c.strip() for c in r)]
    n = t.numbers
    for column in FIDUCIAL_COLUMNS:
        far = np.flatnonzero(np.abs(n[column]) > MAX_FIDUCIAL_MM)
        if far.size:
            k = int(far[0])
            raise DataFileError(path, f"{n[column][k]:g} mm is more than {MAX_FIDUCIAL_MM:g} mm from "
                                "the origin: no fiducial of this robot lies there (a unit slip?)",
                                line=t.lines[k], column=column)
    return FiducialData(np.column_stack([n[c] for c in FIDUCIAL_COLUMNS[:3]]),
                        np.column_stack([n[c] for c in FIDUCIAL_COLUMNS[3:]]),
                        np.asarray(numbered[1:], int), t.extra_columns())


def write_fiducials_csv(path: str | Path, data: FiducialData) -> None:
    """Write a fiducial file atomically."""
    write_table(path, data.columns())

"""Pose files: the CSV a stage protocol is read from and ``design-poses`` writes (DESIGN.md §7).

One pose a row, either commanded joints ``theta1_rad,theta2_rad`` (with an optional
``approach_rad`` column, one value for all rows) or target points ``x_mm,y_mm`` for the
controller's IK. :func:`trusbot.protocols.read_stage_protocol` turns the poses into a protocol.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import DataFileError
from .table import Column, read_table

__all__ = ["StagePoses", "read_stage_poses", "stage_pose_columns"]


@dataclass(frozen=True)
class StagePoses:
    """The poses of a pose file.

    Attributes
    ----------
    joints : ndarray, shape (M, 2), rad, or None
        Commanded joints, when the file has ``theta1_rad,theta2_rad``.
    points : ndarray, shape (M, 2), mm, or None
        Target points in the stage frame, when the file has only ``x_mm,y_mm``.
    approach_rad : float
        Unidirectional approach distance on both discs (0: move straight there).
    """

    joints: np.ndarray | None
    points: np.ndarray | None
    approach_rad: float = 0.0

    def __len__(self) -> int:
        rows = self.joints if self.joints is not None else self.points
        return 0 if rows is None else int(rows.shape[0])


def read_stage_poses(path: str | Path) -> StagePoses:
    """Read a pose file: joints if it has them, else target points.

    Raises
    ------
    DataFileError
        As :func:`trusbot.io.read_table`, or an ``approach_rad`` that is negative or
        not the same on every row.
    """
    try:
        t = read_table(path, ("theta1_rad", "theta2_rad"), what="poses")
    except DataFileError as exc:
        if exc.column not in ("theta1_rad", "theta2_rad") or "missing column" not in exc.reason:
            raise
        t = read_table(path, ("x_mm", "y_mm"), what="poses")
        return StagePoses(None, np.column_stack([t.numbers["x_mm"], t.numbers["y_mm"]]))
    joints = np.column_stack([t.numbers["theta1_rad"], t.numbers["theta2_rad"]])
    approach = 0.0
    if "approach_rad" in t.header:
        values = read_table(path, ("approach_rad",), what="poses").numbers["approach_rad"]
        if np.ptp(values) > 0 or values[0] < 0:
            raise DataFileError(path, "approach_rad must be one value >= 0 for all poses",
                                column="approach_rad")
        approach = float(values[0])
    return StagePoses(joints, None, approach)


def stage_pose_columns(joints: np.ndarray, points: np.ndarray,
                       approach_rad: float = 0.0) -> dict[str, Column]:
    """The CSV columns of a joint-space pose file (what :func:`read_stage_poses` reads).

    ``joints`` (M, 2) rad, ``points`` (M, 2) mm (their FK, for a reader), ``approach_rad`` rad.
    """
    return {"theta1_rad": joints[:, 0], "theta2_rad": joints[:, 1], "x_mm": points[:, 0],
            "y_mm": points[:, 1], "approach_rad": [float(approach_rad)] * len(joints)}

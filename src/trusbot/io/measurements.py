"""Measurement CSV files (DESIGN.md §7): read with validation, written atomically.

Stage file: ``theta1_rad,theta2_rad,x_mm,y_mm``. Assembly file:
``theta_t1_rad,theta_t2_rad,theta_b1_rad,theta_b2_rad,ins_x_mm,ins_y_mm,ins_z_mm,
tip_x_mm,tip_y_mm,tip_z_mm``. Probe file (serial calibration of the probe manipulator):
``probe_rotation_rad,probe_translation_mm,marker_x_mm,marker_y_mm,marker_z_mm`` (the tracker
marker on the probe, base frame). Needle file (the needle driver):
``theta_t1_rad,theta_t2_rad,theta_b1_rad,theta_b2_rad,needle_rotation_rad,needle_insertion_mm,
tip_x_mm,tip_y_mm,tip_z_mm`` (the needle tip, base frame), optionally with the measured guide line
of each positioner pose ``ins_x_mm,ins_y_mm,ins_z_mm,guide_x_mm,guide_y_mm,guide_z_mm`` (T2 and the
guide-line point ``tip_distance_mm`` beyond it, needle retracted, repeated on each row of the pose:
:data:`NEEDLE_GUIDE_COLUMNS`). One measurement a row, in the tables of :mod:`.table` (extra
columns kept as text, so that a rewritten file loses nothing).

Files trusbot writes start with a tag line naming what they hold,
``# trusbot: kind=stage stage=top protocol=radial`` (``kind=assembly`` for the
assembly files, ``kind=probe``/``kind=needle`` for the serial parts): reading a stage file
for another stage, or a file of another kind, is refused; a file without the tag (a
tracker's own export with the columns above) is read as before.

Values are checked for what the robot can do (:mod:`trusbot.io.measurement_checks`):
Δ = θ2 − θ1 within the Δ limits (which also tells radians from degrees), positions
within the reach plus a margin.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import numpy as np

from ..errors import ConfigError, DataFileError
from ..params import Calibration, RobotGeometry, StageGeometry
from .measurement_checks import (check_angles, check_assembly_points,
                                 check_delta, check_guide_points, check_needle_points, check_probe_points,
                                 check_serial_joint, check_stage_points)
from .reading import MAX_CSV_BYTES, read_text
from .table import TAG_PREFIX, Column, parse_table, read_table, write_table

__all__ = [
    "STAGE_COLUMNS", "ASSEMBLY_COLUMNS", "StageData", "AssemblyData", "read_stage_csv", "read_assembly_csv",
    "write_stage_csv", "write_assembly_csv", "measurement_tags",
    "check_stage_tag", "PROBE_COLUMNS", "NEEDLE_COLUMNS", "ProbeData", "NeedleData",
    "read_probe_csv", "read_needle_csv", "write_probe_csv", "write_needle_csv", "MEASUREMENT_KINDS",
    "NEEDLE_GUIDE_COLUMNS",
]

STAGE_COLUMNS = ("theta1_rad", "theta2_rad", "x_mm", "y_mm")
ASSEMBLY_COLUMNS = ("theta_t1_rad", "theta_t2_rad", "theta_b1_rad", "theta_b2_rad",
                    "ins_x_mm", "ins_y_mm", "ins_z_mm", "tip_x_mm", "tip_y_mm", "tip_z_mm")
PROBE_COLUMNS = ("probe_rotation_rad", "probe_translation_mm", "marker_x_mm", "marker_y_mm",
                 "marker_z_mm")
NEEDLE_COLUMNS = ("theta_t1_rad", "theta_t2_rad", "theta_b1_rad", "theta_b2_rad",
                  "needle_rotation_rad", "needle_insertion_mm", "tip_x_mm", "tip_y_mm", "tip_z_mm")
#: Optional needle-file columns, all or none: the measured guide line of each row's positioner pose
#: (T2 and the guide-line point, base frame, mm), which the needle calibration then uses instead
#: of the positioner model.
NEEDLE_GUIDE_COLUMNS = ("ins_x_mm", "ins_y_mm", "ins_z_mm", "guide_x_mm", "guide_y_mm", "guide_z_mm")
#: What a measurement file may hold (its tag's ``kind``).
MEASUREMENT_KINDS = ("stage", "assembly", "probe", "needle")


def measurement_tags(kind: str, *, stage: str | None = None, protocol: str | None = None,
                     **more: str) -> dict[str, str]:
    """The tags a measurement file written by trusbot carries (``simulate``, ``collect``).

    Parameters
    ----------
    kind : {"stage", "assembly", "probe", "needle"}
    stage : str, optional
        ``"top"`` or ``"bottom"``, for a stage file (required there).
    protocol : str, optional
        ``radial``, ``pairs``, ``verification`` or the name of a pose file.
    **more : str
        Further ``key=value`` pairs (whitespace in values becomes ``_``).

    Examples
    --------
    >>> measurement_tags("stage", stage="top", protocol="radial")
    {'kind': 'stage', 'stage': 'top', 'protocol': 'radial'}
    """
    if kind not in MEASUREMENT_KINDS:
        raise ConfigError(f"kind must be one of {', '.join(MEASUREMENT_KINDS)}, not {kind!r}")
    if kind == "stage" and stage not in ("top", "bottom"):
        raise ConfigError(f"a stage file needs stage='top' or 'bottom', not {stage!r}")
    tags = {"kind": kind}
    if stage is not None:
        tags["stage"] = stage
    if protocol is not None:
        tags["protocol"] = protocol
    tags.update(more)
    return {k: "_".join(str(v).split()) or "_" for k, v in tags.items()}


def check_stage_tag(tags: Mapping[str, str], stage: str, source: str) -> None:
    """Refuse a file whose tag names another stage (or an assembly file); no tag: accepted."""
    if tags.get("kind", "stage") != "stage":
        raise DataFileError(source, f"this file holds {tags['kind']} measurements (its "
                            f"'{TAG_PREFIX} kind={tags['kind']}' line), not stage measurements",
                            column="kind")
    tagged = tags.get("stage")
    if tagged is not None and tagged != stage:
        raise DataFileError(source, f"this file holds measurements of the {tagged} stage (its "
                            f"'{TAG_PREFIX} ... stage={tagged}' line), not of the {stage} stage",
                            column="stage")


@dataclass(frozen=True)
class StageData:
    """Single-stage measurements: commanded joints and the tracked end position.

    Attributes
    ----------
    joints : ndarray, shape (M, 2), rad
    xy_mm : ndarray, shape (M, 2), mm
    extra : dict of column name to list of str
    tags : dict of str to str
        The file's tag line (``kind``, ``stage``, ``protocol``); empty for an untagged file.
    """

    joints: np.ndarray
    xy_mm: np.ndarray
    extra: dict[str, list[str]] = field(default_factory=dict)
    tags: dict[str, str] = field(default_factory=dict)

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
                         {k: [v[i] for i in np.arange(len(self))[rows]] for k, v in self.extra.items()},
                         dict(self.tags))


@dataclass(frozen=True)
class AssemblyData:
    """Assembly measurements: positioner joints, tracked T2 (ins) and needle tip point.

    Attributes
    ----------
    joints : ndarray, shape (N, 4), rad
    ins_mm, tip_mm : ndarray, shape (N, 3), mm
    extra : dict of column name to list of str
    tags : dict of str to str
        The file's tag line; empty for an untagged file.
    """

    joints: np.ndarray
    ins_mm: np.ndarray
    tip_mm: np.ndarray
    extra: dict[str, list[str]] = field(default_factory=dict)
    tags: dict[str, str] = field(default_factory=dict)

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


def read_stage_csv(path: str | Path, *, min_rows: int = 7, geometry: StageGeometry = StageGeometry(),
                   stage: str | None = None) -> StageData:
    """Read a single-stage measurement file (at least ``min_rows`` rows: 7 parameters).

    Parameters
    ----------
    path : str or Path
    min_rows : int
    geometry : StageGeometry
        The stage measured (design by default): its Δ limits judge the angles, its reach
        the positions.
    stage : {"top", "bottom"}, optional
        The stage the caller means; a file tagged with another stage is refused.

    Raises
    ------
    DataFileError
        As :func:`read_table`; a tag naming another stage; a row whose Δ = θ2 − θ1 is in
        degrees or outside the Δ limits; a position beyond the reach plus the margin.
    """
    t = read_table(path, STAGE_COLUMNS, min_rows=min_rows, what="stage measurements",
                   max_angle_rad=None)
    if stage is not None:
        check_stage_tag(t.tags, stage, t.path)
    g = geometry
    n = t.numbers
    check_delta(n["theta1_rad"], n["theta2_rad"], g.delta_limits_rad, source=t.path, lines=t.lines,
                stage=f"{stage} stage" if stage else "stage")
    check_angles(t.numbers, STAGE_COLUMNS[:2], source=t.path, lines=t.lines)
    xy = np.column_stack([n["x_mm"], n["y_mm"]])
    check_stage_points(xy, g, source=t.path, lines=t.lines)
    return StageData(np.column_stack([n["theta1_rad"], n["theta2_rad"]]), xy, t.extra_columns(),
                     dict(t.tags))


def read_assembly_csv(path: str | Path, *, min_rows: int = 6,
                      geometry: RobotGeometry = RobotGeometry()) -> AssemblyData:
    """Read an assembly (or verification) measurement file (at least ``min_rows`` rows).

    Raises
    ------
    DataFileError
        As :func:`read_table`; a tag naming a stage file; a row whose Δ of either stage is in
        degrees or outside its limits; T2 or the needle point where the positioner cannot put
        them (:func:`~trusbot.io.measurement_checks.check_assembly_points`).
    """
    t = read_table(path, ASSEMBLY_COLUMNS, min_rows=min_rows, what="assembly measurements",
                   max_angle_rad=None)
    if t.tags.get("kind", "assembly") != "assembly":
        raise DataFileError(t.path, f"this file holds {t.tags['kind']} measurements (its "
                            f"'{TAG_PREFIX} kind={t.tags['kind']}' line), not assembly measurements",
                            column="kind")
    g = geometry
    n = t.numbers
    check_delta(n["theta_t1_rad"], n["theta_t2_rad"], g.top.delta_limits_rad, source=t.path,
                lines=t.lines, columns=("theta_t1_rad", "theta_t2_rad"), stage="top stage")
    check_delta(n["theta_b1_rad"], n["theta_b2_rad"], g.bottom.delta_limits_rad, source=t.path,
                lines=t.lines, columns=("theta_b1_rad", "theta_b2_rad"), stage="bottom stage")
    check_angles(t.numbers, ASSEMBLY_COLUMNS[:4], source=t.path, lines=t.lines)
    ins = np.column_stack([n[c] for c in ASSEMBLY_COLUMNS[4:7]])
    tip = np.column_stack([n[c] for c in ASSEMBLY_COLUMNS[7:10]])
    check_assembly_points(ins, tip, g, source=t.path, lines=t.lines)
    return AssemblyData(np.column_stack([n[c] for c in ASSEMBLY_COLUMNS[:4]]), ins, tip,
                        t.extra_columns(), dict(t.tags))


def write_stage_csv(path: str | Path, data: StageData, *, tags: Mapping[str, str] | None = None) -> None:
    """Write stage measurements; ``tags`` (see :func:`measurement_tags`), else ``data.tags``."""
    write_table(path, data.columns(), tags if tags is not None else (data.tags or None))


def write_assembly_csv(path: str | Path, data: AssemblyData, *,
                       tags: Mapping[str, str] | None = None) -> None:
    """Write assembly measurements; ``tags`` (see :func:`measurement_tags`), else ``data.tags``."""
    write_table(path, data.columns(), tags if tags is not None else (data.tags or None))


def _check_kind(tags: Mapping[str, str], kind: str, source: str) -> None:
    """Refuse a file whose tag names another kind of measurements; no tag: accepted."""
    tagged = tags.get("kind", kind)
    if tagged != kind:
        raise DataFileError(source, f"this file holds {tagged} measurements (its "
                            f"'{TAG_PREFIX} kind={tagged}' line), not {kind} measurements",
                            column="kind")


@dataclass(frozen=True)
class ProbeData:
    """Probe-manipulator measurements: probe joints and the tracked marker on the probe.

    Attributes
    ----------
    joints : ndarray, shape (M, 2)
        (``probe_rotation_rad``, ``probe_translation_mm``), rad and mm (encoders).
    marker_mm : ndarray, shape (M, 3), mm
        Tracker readings of the marker fixed on the probe, base frame.
    extra : dict of column name to list of str
    tags : dict of str to str
        The file's tag line; empty for an untagged file.
    """

    joints: np.ndarray
    marker_mm: np.ndarray
    extra: dict[str, list[str]] = field(default_factory=dict)
    tags: dict[str, str] = field(default_factory=dict)

    def __len__(self) -> int:
        return self.joints.shape[0]

    def columns(self) -> dict[str, Column]:
        cols: dict[str, Column] = {"probe_rotation_rad": self.joints[:, 0],
                                   "probe_translation_mm": self.joints[:, 1]}
        for i, axis in enumerate("xyz"):
            cols[f"marker_{axis}_mm"] = self.marker_mm[:, i]
        cols.update(self.extra)
        return cols


@dataclass(frozen=True)
class NeedleData:
    """Needle-driver measurements: positioner and needle joints, the tracked needle tip.

    Attributes
    ----------
    positioner : ndarray, shape (N, 4), rad
        (θt1, θt2, θb1, θb2) from the encoders.
    needle : ndarray, shape (N, 2)
        (``needle_rotation_rad``, ``needle_insertion_mm``), rad and mm.
    tip_mm : ndarray, shape (N, 3), mm
        Tracker readings of the needle tip, base frame.
    extra : dict of column name to list of str
    tags : dict of str to str
    ins_mm, guide_mm : ndarray, shape (N, 3), mm, or None
        The measured guide line of each row's positioner pose (needle retracted): T2 and the
        guide-line point ``tip_distance_mm`` beyond it, base frame; the same values on every
        row of a pose. None (both) for a file without them.
    """

    positioner: np.ndarray
    needle: np.ndarray
    tip_mm: np.ndarray
    extra: dict[str, list[str]] = field(default_factory=dict)
    tags: dict[str, str] = field(default_factory=dict)
    ins_mm: np.ndarray | None = None
    guide_mm: np.ndarray | None = None

    def __post_init__(self) -> None:
        if (self.ins_mm is None) != (self.guide_mm is None):
            raise ConfigError("NeedleData needs both ins_mm and guide_mm (the measured guide line) or neither")

    @property
    def has_guide(self) -> bool:
        """Whether the rows carry the measured guide line (T2 and the guide point)."""
        return self.ins_mm is not None

    def subset(self, rows: np.ndarray) -> NeedleData:
        """The rows ``rows`` (an index array or mask) of these measurements."""
        idx = np.arange(len(self))[np.asarray(rows)]
        return NeedleData(self.positioner[idx], self.needle[idx], self.tip_mm[idx],
                          {k: [v[i] for i in idx] for k, v in self.extra.items()}, dict(self.tags),
                          None if self.ins_mm is None else self.ins_mm[idx],
                          None if self.guide_mm is None else self.guide_mm[idx])

    def __len__(self) -> int:
        return self.positioner.shape[0]

    def columns(self) -> dict[str, Column]:
        cols: dict[str, Column] = {name: self.positioner[:, i] for i, name in enumerate(NEEDLE_COLUMNS[:4])}
        cols["needle_rotation_rad"] = self.needle[:, 0]
        cols["needle_insertion_mm"] = self.needle[:, 1]
        for i, axis in enumerate("xyz"):
            cols[f"tip_{axis}_mm"] = self.tip_mm[:, i]
        if self.ins_mm is not None and self.guide_mm is not None:
            for name, values in zip(NEEDLE_GUIDE_COLUMNS, np.column_stack([self.ins_mm, self.guide_mm]).T):
                cols[name] = values
        cols.update(self.extra)
        return cols


def read_probe_csv(path: str | Path, *, min_rows: int = 4,
                   geometry: RobotGeometry = RobotGeometry()) -> ProbeData:
    """Read a probe-manipulator measurement file (at least ``min_rows`` rows).

    Four rows of three coordinates are the fewest that can determine the ten parameters
    the probe calibration fits (seven errors and the marker's three coordinates).

    Raises
    ------
    DataFileError
        As :func:`read_table`; a tag naming another kind of file; a probe joint outside its
        limits (or a rotation in degrees); a marker farther from the probe tip than
        :data:`~trusbot.io.measurement_checks.MAX_MARKER_DISTANCE_MM`.
    """
    t = read_table(path, PROBE_COLUMNS, min_rows=min_rows, what="probe measurements",
                   max_angle_rad=None)
    _check_kind(t.tags, "probe", t.path)
    g = geometry
    n = t.numbers
    check_serial_joint(n["probe_rotation_rad"], g.probe.rotation_limits_rad, source=t.path,
                       lines=t.lines, column="probe_rotation_rad")
    check_serial_joint(n["probe_translation_mm"], g.probe.translation_limits_mm, source=t.path,
                       lines=t.lines, column="probe_translation_mm")
    joints = np.column_stack([n["probe_rotation_rad"], n["probe_translation_mm"]])
    marker = np.column_stack([n[c] for c in PROBE_COLUMNS[2:5]])
    check_probe_points(joints, marker, g.probe, source=t.path, lines=t.lines)
    return ProbeData(joints, marker, t.extra_columns(), dict(t.tags))


def read_needle_csv(path: str | Path, *, min_rows: int = 3,
                    geometry: RobotGeometry = RobotGeometry(),
                    calibration: Calibration | None = None) -> NeedleData:
    """Read a needle-driver measurement file (at least ``min_rows`` rows: six errors).

    The tips (and measured guide lines) are judged against the positioner of ``calibration``
    when given (the calibration the needle driver's is added to), else against the design.

    Raises
    ------
    DataFileError
        As :func:`read_table`; a tag naming another kind of file; a stage Δ in degrees or
        outside its limits; a needle joint outside its limits; a tip farther than
        :data:`~trusbot.io.measurement_checks.MEASUREMENT_MARGIN_MM` from where the model
        (``calibration``'s positioner, else the design) puts it. With any of the guide columns
        (:data:`NEEDLE_GUIDE_COLUMNS`): a missing one, a non-number or NaN, a guide line the
        positioner cannot hold or whose point is not ``tip_distance_mm`` beyond T2
        (:func:`~trusbot.io.measurement_checks.check_guide_points`).
    """
    path = Path(path)
    raw = read_text(path, max_bytes=MAX_CSV_BYTES, what="CSV file")
    t = parse_table(raw, NEEDLE_COLUMNS, source=str(path), min_rows=min_rows, what="needle measurements",
                    max_angle_rad=None)
    with_guide = any(c in t.header for c in NEEDLE_GUIDE_COLUMNS)
    if with_guide:  # all six, each a finite number (the same messages as the required columns)
        t = parse_table(raw, NEEDLE_COLUMNS + NEEDLE_GUIDE_COLUMNS, source=str(path), min_rows=min_rows,
                        what="needle measurements", max_angle_rad=None)
    _check_kind(t.tags, "needle", t.path)
    g = geometry
    n = t.numbers
    check_delta(n["theta_t1_rad"], n["theta_t2_rad"], g.top.delta_limits_rad, source=t.path,
                lines=t.lines, columns=("theta_t1_rad", "theta_t2_rad"), stage="top stage")
    check_delta(n["theta_b1_rad"], n["theta_b2_rad"], g.bottom.delta_limits_rad, source=t.path,
                lines=t.lines, columns=("theta_b1_rad", "theta_b2_rad"), stage="bottom stage")
    check_angles(t.numbers, NEEDLE_COLUMNS[:4], source=t.path, lines=t.lines)
    check_serial_joint(n["needle_rotation_rad"], g.needle.rotation_limits_rad, source=t.path,
                       lines=t.lines, column="needle_rotation_rad")
    check_serial_joint(n["needle_insertion_mm"], g.needle.insertion_limits_mm, source=t.path,
                       lines=t.lines, column="needle_insertion_mm")
    positioner = np.column_stack([n[c] for c in NEEDLE_COLUMNS[:4]])
    needle = np.column_stack([n["needle_rotation_rad"], n["needle_insertion_mm"]])
    tip = np.column_stack([n[c] for c in NEEDLE_COLUMNS[6:9]])
    check_needle_points(positioner, needle[:, 1], tip, g, source=t.path, lines=t.lines, calibration=calibration)
    if not with_guide:
        return NeedleData(positioner, needle, tip, t.extra_columns(), dict(t.tags))
    ins = np.column_stack([n[c] for c in NEEDLE_GUIDE_COLUMNS[0:3]])
    guide = np.column_stack([n[c] for c in NEEDLE_GUIDE_COLUMNS[3:6]])
    check_guide_points(positioner, ins, guide, g, source=t.path, lines=t.lines, calibration=calibration)
    return NeedleData(positioner, needle, tip, t.extra_columns(), dict(t.tags), ins, guide)


def write_probe_csv(path: str | Path, data: ProbeData, *, tags: Mapping[str, str] | None = None) -> None:
    """Write probe measurements; ``tags`` (see :func:`measurement_tags`), else ``data.tags``."""
    write_table(path, data.columns(), tags if tags is not None else (data.tags or None))


def write_needle_csv(path: str | Path, data: NeedleData, *, tags: Mapping[str, str] | None = None) -> None:
    """Write needle measurements; ``tags`` (see :func:`measurement_tags`), else ``data.tags``."""
    write_table(path, data.columns(), tags if tags is not None else (data.tags or None))

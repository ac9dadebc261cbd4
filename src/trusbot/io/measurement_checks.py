"""Physical checks of measurement files: units judged by Δ, values within the workspace.

A stage's joint angles are judged by what the robot can do, not by a bound on
each value: Δ = θ2 − θ1 must lie within the Δ limits (30°–50° by design, i.e.
0.524–0.873 rad). A row whose Δ is outside them in radians but inside them read
as degrees (30–50) is "in degrees"; any other Δ outside the limits is its own
error. A disc homed near 2π logs θ1 = 5.6, θ2 = 6.285 rad: Δ = 0.685 rad, valid.
Measured Δ may exceed a limit by :data:`MEASURED_DELTA_TOLERANCE_RAD` (encoder
quantisation and backlash at a commanded limit).

Positions must lie where the mechanism can put them: a stage end no farther from
the disc centre than its reach plus :data:`MEASUREMENT_MARGIN_MM`, an assembly's
T2 near the bottom stage plane, its needle point below T2 within the stroke and at
a tilt the stages allow. Anything else (``1e308`` in ``y_mm``) is not a measurement
of this robot and is refused with its line.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from ..errors import DataFileError
from ..kinematics.assembly import needle_axis, stage_end_points
from ..kinematics.stage_fk import stage_reach
from ..params import Calibration, ProbeGeometry, RobotGeometry, StageGeometry

__all__ = ["MEASURED_DELTA_TOLERANCE_RAD", "MEASUREMENT_MARGIN_MM", "MAX_ANGLE_RAD",
           "delta_in_degrees", "check_delta", "check_angles", "check_stage_points", "check_assembly_points",
           "SERIAL_JOINT_TOLERANCE", "MAX_MARKER_DISTANCE_MM", "check_serial_joint", "check_probe_points",
           "check_needle_points", "GUIDE_DISTANCE_TOLERANCE_MM", "check_guide_points"]

#: A measured Δ may lie this far outside its limits, rad (0.1°: encoder counts, backlash).
MEASURED_DELTA_TOLERANCE_RAD = math.radians(0.1)
#: A measured point may lie this far beyond the designed reach, mm. The plausibility
#: bounds of a calibration (10 tolerances) allow a disc-centre offset of up to 28 mm, and
#: the stage planes' heights ±50 mm; nothing a working robot measures is farther.
MEASUREMENT_MARGIN_MM = 50.0
#: No joint angle of this robot is more than two turns from zero (IK keeps θ1 in [−π, π);
#: a disc homed near 2π reads up to about 3π).
MAX_ANGLE_RAD = 4.0 * math.pi
#: A measured serial joint (probe rotation and translation, needle rotation and insertion) may
#: lie this far outside its limits: encoder counts and a drive stopped at a limit (rad, mm).
SERIAL_JOINT_TOLERANCE = {"rad": math.radians(0.1), "mm": 0.1}
#: The tracker marker on the probe is no farther than this from the probe tip, mm (it sits on
#: the probe's body or its holder).
MAX_MARKER_DISTANCE_MM = 150.0
#: A measured guide-line point lies ``tip_distance_mm`` beyond T2 (a marker at a fixed place on
#: the guide, read with T2 by the tracker): farther off than this, mm, the two readings are not of
#: one guide line (a swapped column, another marker, another pose).
GUIDE_DISTANCE_TOLERANCE_MM = 1.0


def delta_in_degrees(delta: np.ndarray, limits_rad: tuple[float, float],
                     tolerance_rad: float = MEASURED_DELTA_TOLERANCE_RAD) -> np.ndarray:
    """Mask of the Δ values outside the limits in radians but inside them read as degrees."""
    lo, hi = limits_rad
    d = np.asarray(delta, float)
    in_rad = (d >= lo - tolerance_rad) & (d <= hi + tolerance_rad)
    tol_deg = math.degrees(tolerance_rad)
    in_deg = (d >= math.degrees(lo) - tol_deg) & (d <= math.degrees(hi) + tol_deg)
    return ~in_rad & in_deg


def check_delta(theta1: np.ndarray, theta2: np.ndarray, limits_rad: tuple[float, float], *,
                source: str, lines: Sequence[int], columns: tuple[str, str] = ("theta1_rad", "theta2_rad"),
                stage: str = "stage", tolerance_rad: float = MEASURED_DELTA_TOLERANCE_RAD) -> None:
    """Refuse the first row whose Δ = θ2 − θ1 is in degrees or outside the Δ limits.

    Raises
    ------
    DataFileError
        Naming the file line, the two columns, Δ, the limits and the excess.
    """
    delta = np.asarray(theta2, float) - np.asarray(theta1, float)
    lo, hi = limits_rad
    bad = (delta < lo - tolerance_rad) | (delta > hi + tolerance_rad)
    if not np.any(bad):
        return
    k = int(np.argmax(bad))
    d = float(delta[k])
    pair = f"{columns[1]} − {columns[0]}"
    limits = f"[{math.degrees(lo):.1f}°, {math.degrees(hi):.1f}°] = [{lo:.3f}, {hi:.3f}] rad"
    if delta_in_degrees(delta[k:k + 1], limits_rad, tolerance_rad)[0]:
        raise DataFileError(
            source, f"the {stage} Δ = {pair} = {d:g} looks like degrees: it lies within the Δ limits "
            f"read as degrees ({math.degrees(lo):g}–{math.degrees(hi):g}) but not in radians "
            f"({lo:.3f}–{hi:.3f}); columns ending in _rad take radians",
            line=int(lines[k]), column=columns[1])
    allowed = lo if d < lo else hi
    raise DataFileError(
        source, f"the {stage} Δ = {pair} = {d:.6g} rad ({math.degrees(d):.3f}°) is outside the Δ limits "
        f"{limits} by {math.degrees(abs(d - allowed)):.3f}°: not a pose this stage can take",
        line=int(lines[k]), column=columns[1])


def check_angles(numbers: dict, columns: Sequence[str], *, source: str, lines: Sequence[int],
                 max_angle_rad: float = MAX_ANGLE_RAD) -> None:
    """Refuse a joint angle more than two turns (:data:`MAX_ANGLE_RAD`) from zero."""
    for name in columns:
        values = np.asarray(numbers[name], float)
        bad = np.abs(values) > max_angle_rad
        if np.any(bad):
            k = int(np.argmax(bad))
            raise DataFileError(
                source, f"{float(values[k]):g} rad is more than two turns (4π) from zero: not a "
                "joint angle of this robot", line=int(lines[k]), column=name)


def _refuse_far(distance: np.ndarray, allowed: float, what: str, *, source: str,
                lines: Sequence[int], column: str) -> None:
    bad = ~(np.asarray(distance) <= allowed)
    if np.any(bad):
        k = int(np.argmax(bad))
        raise DataFileError(
            source, f"{what} is {float(distance[k]):.6g} mm; this robot can measure at most "
            f"{allowed:.3f} mm (its reach plus a {MEASUREMENT_MARGIN_MM:g} mm margin): beyond by "
            f"{float(distance[k]) - allowed:.6g} mm, not a measurement of this robot",
            line=int(lines[k]), column=column)


def check_stage_points(xy_mm: np.ndarray, geometry: StageGeometry, *, source: str,
                       lines: Sequence[int]) -> None:
    """Refuse a stage end farther from the disc centre than the reach plus the margin."""
    xy = np.asarray(xy_mm, float)
    with np.errstate(over="ignore"):
        dist = np.hypot(xy[:, 0], xy[:, 1])
    allowed = stage_reach(geometry).outer_mm + MEASUREMENT_MARGIN_MM
    far = ~(dist <= allowed)
    k = int(np.argmax(far))
    column = "x_mm" if abs(xy[k, 0]) >= abs(xy[k, 1]) else "y_mm"
    _refuse_far(dist, allowed, "the distance of (x_mm, y_mm) from the disc centre", source=source,
                lines=lines, column=column)


def check_assembly_points(ins_mm: np.ndarray, tip_mm: np.ndarray, geometry: RobotGeometry, *,
                          source: str, lines: Sequence[int]) -> None:
    """Refuse T2 (ins) and needle points (tip) the positioner cannot produce.

    T2 must lie within the bottom stage's reach (plus the margin) of the z axis and within
    the margin of the bottom stage plane; the needle point must lie below T2, no farther
    than the stroke plus the margin, at a tilt the two stages allow (plus the margin).
    """
    ins = np.asarray(ins_mm, float)
    tip = np.asarray(tip_mm, float)
    with np.errstate(over="ignore", invalid="ignore"):
        reach_b = stage_reach(geometry.bottom).outer_mm
        _refuse_far(np.hypot(ins[:, 0], ins[:, 1]), reach_b + MEASUREMENT_MARGIN_MM,
                    "the distance of T2 (ins_x_mm, ins_y_mm) from the z axis", source=source,
                    lines=lines, column="ins_x_mm")
        _refuse_far(np.abs(ins[:, 2] - geometry.z_b_mm), MEASUREMENT_MARGIN_MM,
                    f"the distance of ins_z_mm from the bottom stage plane z = {geometry.z_b_mm:g} mm",
                    source=source, lines=lines, column="ins_z_mm")
        rel = tip - ins
        length = np.linalg.norm(rel, axis=1)
        _refuse_far(length, geometry.needle.insertion_limits_mm[1] + MEASUREMENT_MARGIN_MM,
                    "the distance from T2 to the needle point", source=source, lines=lines,
                    column="tip_z_mm")
        up = ~(rel[:, 2] < 0)
        if np.any(up):
            k = int(np.argmax(up))
            raise DataFileError(
                source, f"the needle point (tip_z_mm = {tip[k, 2]:.6g}) is not below T2 "
                f"(ins_z_mm = {ins[k, 2]:.6g}): the needle advances towards −z",
                line=int(lines[k]), column="tip_z_mm")
        reach_t = stage_reach(geometry.top).outer_mm
        spread = reach_t + reach_b + 2.0 * MEASUREMENT_MARGIN_MM
        max_tilt = math.atan2(spread, geometry.z_t_mm - geometry.z_b_mm)
        tilt = np.arccos(np.clip(-rel[:, 2] / length, -1.0, 1.0))
        bad = ~(tilt <= max_tilt)
        if np.any(bad):
            k = int(np.argmax(bad))
            raise DataFileError(
                source, f"the measured needle line is tilted {math.degrees(float(tilt[k])):.3f}° from −z; "
                f"the stages (with the {MEASUREMENT_MARGIN_MM:g} mm margin) allow at most "
                f"{math.degrees(max_tilt):.3f}°", line=int(lines[k]), column="tip_x_mm")


def check_serial_joint(values: np.ndarray, limits: tuple[float, float], *, source: str,
                       lines: Sequence[int], column: str) -> None:
    """Refuse the first value of a serial joint outside its limits (plus one count's slack).

    An angle more than a turn (2π) from zero that lies inside the limits read as degrees is
    reported as degrees (nearer ones are simply outside the limits).

    Raises
    ------
    DataFileError
        Naming the line, the column, the value, the limits and the excess.
    """
    unit = "rad" if column.endswith("_rad") else "mm"
    tol = SERIAL_JOINT_TOLERANCE[unit]
    v = np.asarray(values, float)
    lo, hi = limits
    bad = (v < lo - tol) | (v > hi + tol)
    if not np.any(bad):
        return
    k = int(np.argmax(bad))
    x = float(v[k])
    if unit == "rad" and abs(x) > 2.0 * math.pi and math.degrees(lo) <= x <= math.degrees(hi):
        raise DataFileError(
            source, f"{column} = {x:g} looks like degrees: it lies within the limits read as degrees "
            f"({math.degrees(lo):g}–{math.degrees(hi):g}) but not in radians ({lo:.4f}–{hi:.4f}); "
            "columns ending in _rad take radians", line=int(lines[k]), column=column)
    allowed = lo if x < lo else hi
    raise DataFileError(
        source, f"{column} = {x:.6g} {unit} is outside its limits [{lo:.6g}, {hi:.6g}] {unit} by "
        f"{abs(x - allowed):.6g} {unit}: not a pose this robot can take", line=int(lines[k]),
        column=column)


def _refuse_off(found: np.ndarray, expected: np.ndarray, limit_mm: float, *, source: str,
                lines: Sequence[int], column: str, describe) -> None:
    """Refuse the first row of ``found`` (N, 3) farther than ``limit_mm`` from ``expected`` (N, 3).

    ``describe(distance_mm)`` says what is off; the message adds the bound and the excess, the
    line, and the column ``{column}_x|y|z_mm`` of the axis that is off most. NaN is refused too.
    """
    with np.errstate(over="ignore", invalid="ignore"):
        dist = np.linalg.norm(found - expected, axis=1)
        bad = ~(dist <= limit_mm)
        if not np.any(bad):
            return
        k = int(np.argmax(bad))
        off = np.abs(found[k] - expected[k])
        axis = int(np.argmax(np.where(np.isfinite(off), off, np.inf)))
    raise DataFileError(
        source, f"{describe(float(dist[k]))}; at most {limit_mm:g} mm is plausible: beyond by "
        f"{float(dist[k]) - limit_mm:.6g} mm, not a measurement of this robot",
        line=int(lines[k]), column=f"{column}_{'xyz'[axis]}_mm")


def check_probe_points(joints: np.ndarray, marker_mm: np.ndarray, probe: ProbeGeometry, *,
                       source: str, lines: Sequence[int]) -> None:
    """Refuse a marker reading farther than :data:`MAX_MARKER_DISTANCE_MM` from the probe tip.

    ``joints`` (M, 2) are (rotation rad, translation mm); the tip is the nominal one
    (on the axis at ``probe.tip_z_mm`` − translation).
    """
    q = np.asarray(joints, float)
    tip = np.column_stack([np.full(len(q), probe.axis_xy_mm[0]), np.full(len(q), probe.axis_xy_mm[1]),
                           probe.tip_z_mm - q[:, 1]])
    _refuse_off(np.asarray(marker_mm, float), tip, MAX_MARKER_DISTANCE_MM, source=source, lines=lines,
                column="marker", describe=lambda d: f"the marker is {d:.6g} mm from the probe tip (a marker "
                "on the probe is near it)")


def check_needle_points(positioner: np.ndarray, insertion_mm: np.ndarray, tip_mm: np.ndarray,
                        geometry: RobotGeometry, *, source: str, lines: Sequence[int],
                        calibration: Calibration | None = None) -> None:
    """Refuse a needle tip farther than :data:`MEASUREMENT_MARGIN_MM` from the model's.

    The model's tip is T2 + u·insertion (eq. 2) of the positioner of ``calibration`` (the one
    the robot was calibrated to, ``calibrate needle --params``), else of the design: a robot
    built to its tolerances is up to some 50 mm off the design at full insertion, a few mm off
    its calibration, so a reading 50 mm from the calibrated tip is not of this robot (or of
    another pose).
    """
    t1, t2 = stage_end_points(np.asarray(positioner, float), geometry, calibration)
    nominal = t2 + needle_axis(t1, t2) * np.asarray(insertion_mm, float)[:, None]
    model = _model_words(calibration)
    _refuse_off(np.asarray(tip_mm, float), nominal, MEASUREMENT_MARGIN_MM, source=source, lines=lines,
                column="tip", describe=lambda d: f"the needle tip is {d:.6g} mm from where {model} "
                "puts it at these joints")


def _model_words(calibration: Calibration | None) -> str:
    return "the design model" if calibration is None else "the calibrated positioner (--params)"


def check_guide_points(positioner: np.ndarray, ins_mm: np.ndarray, guide_mm: np.ndarray,
                       geometry: RobotGeometry, *, source: str, lines: Sequence[int],
                       calibration: Calibration | None = None) -> None:
    """Refuse a measured guide line (T2 = ins, guide point) that is not one of this robot's.

    T2 must lie within :data:`MEASUREMENT_MARGIN_MM` of the model's T2 (``calibration``'s
    positioner, else the design's, as :func:`check_needle_points`) at the row's
    joints; the guide point must lie below T2 (the needle advances towards −z) and
    ``geometry.needle.tip_distance_mm`` from it within :data:`GUIDE_DISTANCE_TOLERANCE_MM`.

    Raises
    ------
    DataFileError
        Naming the line, the column, the value and by how much it is off.
    """
    _, t2 = stage_end_points(np.asarray(positioner, float), geometry, calibration)
    ins = np.asarray(ins_mm, float)
    guide = np.asarray(guide_mm, float)
    model = _model_words(calibration)
    _refuse_off(ins, t2, MEASUREMENT_MARGIN_MM, source=source, lines=lines, column="ins",
                describe=lambda d: f"the measured T2 (ins) is {d:.6g} mm from where {model} puts it "
                "at these joints")
    with np.errstate(over="ignore", invalid="ignore"):
        up = ~(guide[:, 2] < ins[:, 2])
        if np.any(up):
            k = int(np.argmax(up))
            raise DataFileError(
                source, f"the guide point (guide_z_mm = {guide[k, 2]:.6g}) is not below T2 (ins_z_mm = "
                f"{ins[k, 2]:.6g}): the guide line points towards −z", line=int(lines[k]), column="guide_z_mm")
        expected = geometry.needle.tip_distance_mm
        distance = np.linalg.norm(guide - ins, axis=1)
        bad = ~(np.abs(distance - expected) <= GUIDE_DISTANCE_TOLERANCE_MM)
        if np.any(bad):
            k = int(np.argmax(bad))
            axis = int(np.argmax(np.abs(guide[k] - ins[k])))
            raise DataFileError(
                source, f"the guide point is {float(distance[k]):.6g} mm from T2 (ins); the guide-line marker is "
                f"{expected:g} mm beyond T2 (tip_distance_mm), within {GUIDE_DISTANCE_TOLERANCE_MM:g} mm: off by "
                f"{abs(float(distance[k]) - expected):.6g} mm, T2 and the guide point are not of one guide line",
                line=int(lines[k]), column=f"guide_{'xyz'[axis]}_mm")

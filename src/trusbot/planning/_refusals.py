"""The refusal of a target, with its numbers: what plan() raises for one target, a batch row's reason."""

from __future__ import annotations

import math

import numpy as np

from ..errors import PlanCheckError, SingularityError, TrusbotError, UnreachableError
from ..kinematics.compliance import deflected_stage_ik
from ..kinematics.probe import probe_joints
from ..kinematics.robot import check_joint_limits
from ._checks import PLAN_CHECK_TOLERANCE_MM, PLAN_CHECKS, _Setup
from .result import (_BEYOND, _BOTTOM, _DEPTH, _FK, _INVALID, _LIMIT, _PROBE, _SINGULAR, _TILT, _TOP,
                     PLAN_STATUS)

def _xyz(values) -> list[float]:
    return [float(v) for v in values]


def _refusal(code: int, row: dict, s: _Setup, current, needle_rotation_rad: float) -> TrusbotError:
    """The exception of one refused target, from its row of :func:`_solve`'s columns."""
    g = s.geometry
    t = _xyz(row["t"])
    if code == _INVALID:
        entry, direction = row.get("entry"), row.get("direction") or []
        if not all(map(math.isfinite, t)):
            return TrusbotError(f"target must be three finite numbers (x, y, z in mm), got {t}")
        if entry is not None:
            if not all(map(math.isfinite, entry)):
                return TrusbotError(f"entry must be three finite numbers (x, y, z in mm), got {entry}")
            return TrusbotError(f"entry {entry} must lie above the target {t} (larger z), "
                                "since the needle advances towards −z")
        if not all(map(math.isfinite, direction)):
            return TrusbotError(f"direction must be three finite numbers (x, y, z), got {direction}")
        return TrusbotError(f"direction {direction} must point into the patient (negative z)")
    if code == _TILT:
        tilt = float(row["tilt"])
        return UnreachableError(
            f"needle tilt {math.degrees(tilt):.3f}° exceeds the {math.degrees(g.max_tilt_rad):.1f}° "
            f"limit by {math.degrees(tilt - g.max_tilt_rad):.3f}°",
            limit="tilt", value=math.degrees(tilt), allowed=math.degrees(g.max_tilt_rad))
    if code == _BEYOND:
        return UnreachableError(
            f"target z = {t[2]:.3f} mm is not beyond the bottom stage (z = {s.z2:.3f} mm) "
            f"by {t[2] - s.z2:.3f} mm: the needle can only reach below it",
            limit="target beyond bottom stage", value=t[2], allowed=s.z2)
    if code in (_TOP, _BOTTOM):
        name, sg, errors, comp, _, _, joints = s.stages[code - _TOP]
        aim = np.asarray(row["aims"][code - _TOP], float)
        try:  # the stage IK's own refusal, with its reach and by how much it is missed
            deflected_stage_ik(aim, sg, errors, comp, current=None if current is None else current[joints],
                               stage_name=f"{name} stage")
        except UnreachableError as exc:
            return exc
        return UnreachableError(f"{name} stage target {aim.tolist()} mm is out of reach", limit=f"{name} stage reach")
    if code == _SINGULAR:
        margins = [float(m) for m in row["margins"]]
        i = 0 if not margins[0] >= g.min_singularity_margin_rad else 1
        name, delta = ("top", "bottom")[i], row["deltas"][i]
        need = g.min_singularity_margin_rad
        return SingularityError(
            f"{name} stage pose Δ = {math.degrees(float(delta)):.2f}° is {math.degrees(margins[i]):.2f}° "
            "from this calibration's singular Δ; at least "
            f"{math.degrees(need):.1f}° is required: short by {math.degrees(need - margins[i]):.2f}°",
            limit="singularity", value=math.degrees(margins[i]), allowed=math.degrees(need))
    if code == _DEPTH:
        insertion = float(row["insertion"])
        lo, hi = s.stroke
        allowed = hi if insertion > hi else lo
        return UnreachableError(
            f"target needs a needle insertion of {insertion:.3f} mm beyond T2; the stroke is "
            f"[{lo:.1f}, {hi:.1f}] mm: beyond by {abs(insertion - allowed):.3f} mm",
            limit="depth", value=insertion, allowed=allowed)
    if code == _PROBE:
        try:
            probe_joints(np.array(t), g.probe, s.probe_errors)
        except TrusbotError as exc:
            return exc
    if code == _LIMIT:
        try:
            check_joint_limits(row["q"], g)
        except TrusbotError as exc:
            return exc
    if code == _FK:
        error = _fk_refusal(row["misses"], PLAN_CHECK_TOLERANCE_MM)
        if error is not None:
            return error
    return UnreachableError(f"target {t} refused by the {PLAN_STATUS[code]} check", limit=PLAN_STATUS[code])


def _fk_refusal(misses, tolerance_mm: float) -> PlanCheckError | None:
    """The refusal of the first of a plan's forward-kinematics misses (:data:`PLAN_CHECKS` order, mm)
    above ``tolerance_mm`` (NaN fails too), or None."""
    for what, miss in zip(PLAN_CHECKS, misses):
        miss = float(miss)
        if not miss <= tolerance_mm:
            return PlanCheckError(
                f"plan refused by its forward-kinematics check: {what} by {miss:.6g} mm "
                f"(tolerance {tolerance_mm:g} mm) with the same model; the calibration or "
                "geometry is inconsistent", limit="forward-kinematics check", value=miss, allowed=tolerance_mm)
    return None


def _pick(value, i: int):
    """Row ``i`` of one of :func:`_solve`'s columns (a tuple or list of them, an array, a constant)."""
    if isinstance(value, tuple):
        return tuple(_pick(x, i) for x in value)
    if isinstance(value, list):
        return [_pick(x, i) for x in value]
    if isinstance(value, np.ndarray) and value.ndim >= 1:
        return value[i]
    return value


class _Row(dict):
    """Row ``i`` of a batch's columns (what :func:`_refusal` reads), each column picked when first read."""

    def __init__(self, cols: dict, i: int) -> None:
        super().__init__()
        self.cols, self.i = cols, i

    def __missing__(self, key):
        value = self[key] = _pick(self.cols[key], self.i)
        return value

    def get(self, key, default=None):
        return self[key] if key in self or key in self.cols else default

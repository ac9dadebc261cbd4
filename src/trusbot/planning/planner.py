"""The planner: :func:`plan` of targets (..., 3), :func:`plan_from_image`, and the check of a given plan."""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

import numpy as np

from ..errors import ShapeError, TrusbotError
from ..kinematics.probe import sagittal_to_base, transverse_to_base
from ..params import Calibration, RobotGeometry
from ._checks import _DESIGN, PLAN_CHECK_TOLERANCE_MM, _misses, _setup, _solve, _Setup
from ._columns import _Arrays, _Floats
from ._refusals import _fk_refusal, _refusal, _Row, _xyz
from .result import _OK, PLAN_STATUS, Plan

__all__ = ["plan", "plan_from_image", "check_plan", "plan_misses"]

def _points(value, name: str) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise TrusbotError(f"{name} must be numbers (x, y, z in mm), got {value!r}") from None
    if a.ndim == 0 or a.shape[-1] != 3:
        name = name + "s" if name == "target" and a.ndim > 1 else name
        raise ShapeError(f"{name} must have shape (3,) or (..., 3) (x, y, z in mm), got shape {a.shape}")
    return a


def plan(targets, *, entry=None, direction=None, geometry: RobotGeometry = RobotGeometry(),
         calibration: Calibration | None = None, current: np.ndarray | None = None,
         needle_rotation_rad: float = 0.0, strict: bool | None = None) -> Plan:
    """Plan the eight joints that put the needle tip on each target.

    Parameters
    ----------
    targets : array_like, shape (3,) or (..., 3), mm
        Targets in the base frame.
    entry : array_like, shape (3,) or (..., 3), mm, optional
        Points the needle must pass through (above the targets), broadcast against them.
    direction : array_like, shape (3,) or (..., 3), optional
        Needle directions into the patient; default −z. Not with ``entry``.
    geometry : RobotGeometry
        The designed geometry: stages and planes, needle stroke, probe, ``max_tilt_rad``,
        ``insertion_plane_z_mm``, ``min_singularity_margin_rad``.
    calibration : Calibration, optional
        Identified errors; planning then inverts the modified model, and keeps each
        stage at least ``geometry.min_singularity_margin_rad`` from the singular Δ those
        errors imply.
    current : array_like, shape (8,) or (..., 8), optional
        Present joints: each stage takes the IK branch nearest to them.
    needle_rotation_rad : float
        Bevel angle to command, rad.
    strict : bool, optional
        Raise the refusal of the first refused target (C order) instead of returning it.
        Default (None): strict for one target of shape (3,) — the call every caller of a
        single plan relies on — and not for a batch, whose refused targets get NaN joints,
        their ``status`` and ``reason`` and never raise.

    Returns
    -------
    Plan
        Of the targets' leading shape (broadcast with ``entry``/``direction``/``current``);
        shape () for one target.

    Raises
    ------
    UnreachableError
        (When strict.) Tilt above ``geometry.max_tilt_rad``, a stage out of reach, the
        target not beyond the bottom stage, the depth beyond the needle stroke, or a probe
        joint out of its limits (:class:`~trusbot.errors.JointLimitError`), or a stage too
        near its singular Δ (:class:`~trusbot.errors.SingularityError`), or joints that
        fail the forward-kinematics check (:class:`~trusbot.errors.PlanCheckError`).
    TrusbotError
        (When strict.) A non-finite target, entry or direction, an entry point not above
        the target or a direction not into the patient. Always: malformed shapes, non-finite
        ``current`` joints, or both ``entry`` and ``direction``.

    Examples
    --------
    >>> p = plan([5.0, 3.0, -200.0])
    >>> round(p.depth_mm, 6), round(p.to_dict()["joints"]["needle_insertion_mm"], 6)
    (60.0, 70.0)
    >>> b = plan([[5.0, 3.0, -200.0], [0.0, 0.0, -100.0]])
    >>> b.status.tolist(), b.reachable.tolist()
    (['ok', 'target beyond bottom stage'], [True, False])
    """
    if entry is not None and direction is not None:
        raise TrusbotError("give an entry point or a direction, not both")
    t = _points(targets, "target")
    extra = None
    if entry is not None:
        extra = _points(entry, "entry")
    elif direction is not None:
        extra = _points(direction, "direction")
    cur = None if current is None else np.asarray(current, dtype=float)
    if cur is not None and (cur.ndim == 0 or cur.shape[-1] != 8):
        raise ShapeError(f"current joints must have shape (8,) or (..., 8), got shape {cur.shape}")
    if cur is not None and not np.all(np.isfinite(cur)):
        bad = np.argwhere(~np.isfinite(cur))[0]
        raise TrusbotError(f"current joints must be finite numbers (rad and mm); element {tuple(bad.tolist())} "
                           f"is {cur[tuple(bad)]}")
    try:
        shape = () if t.ndim == 1 and (extra is None or extra.ndim == 1) and (cur is None or cur.ndim == 1) else \
            np.broadcast_shapes(t.shape[:-1], () if extra is None else extra.shape[:-1],
                                () if cur is None else cur.shape[:-1])
    except ValueError:
        raise ShapeError(f"targets {t.shape}, {'entry' if entry is not None else 'direction'} "
                         f"{None if extra is None else extra.shape} and current "
                         f"{None if cur is None else cur.shape} do not broadcast together") from None
    s = _setup(geometry, calibration or _DESIGN)
    rotation = float(needle_rotation_rad)
    if shape == ():
        cols = _solve(_Floats, t, extra if entry is not None else None, extra if direction is not None else None,
                      cur, s, rotation)
        result = _one_plan(cols, t, s, cur, rotation, entry, direction)
        if (strict is None or strict) and result.refusals:
            raise result.refusals[0]
        return result
    n = math.prod(shape)
    flat_t = np.broadcast_to(t, shape + (3,)).reshape(n, 3)
    flat_extra = None if extra is None else np.broadcast_to(extra, shape + (3,)).reshape(n, 3)
    flat_cur = None if cur is None else np.broadcast_to(cur, shape + (8,)).reshape(n, 8)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        cols = _solve(_Arrays, flat_t, flat_extra if entry is not None else None,
                      flat_extra if direction is not None else None, flat_cur, s, rotation)
    result = _batch_plan(cols, flat_t, shape, s, flat_cur, rotation, entry, direction, flat_extra)
    if strict:
        result.raise_if_refused()
    return result


def _one_plan(cols: dict, t: np.ndarray, s: _Setup, cur, rotation: float, entry, direction) -> Plan:
    """The Plan of one target from its float columns."""
    code = cols["code"]
    if code != _OK:
        row = dict(cols)
        if entry is not None:
            row["entry"] = _xyz(np.asarray(entry, float))
        if direction is not None:
            row["direction"] = _xyz(np.asarray(direction, float))
        error = _refusal(code, row, s, cur, rotation)
        nan3 = np.full(3, np.nan)
        return Plan(joints=np.full(8, np.nan), target_mm=t.copy(), t1_mm=nan3, t2_mm=nan3.copy(),
                    insertion_point_mm=nan3.copy(), direction=nan3.copy(), tilt_rad=math.nan, depth_mm=math.nan,
                    status=PLAN_STATUS[code], reason=str(error), refusals={0: error})
    t1, t2, ins, u = np.array([cols["t1"], cols["t2"], cols["ins"], cols["u"]])  # one array: four rows
    return Plan(joints=cols["q"], target_mm=t.copy(), t1_mm=t1, t2_mm=t2, insertion_point_mm=ins, direction=u,
                tilt_rad=cols["tilt"], depth_mm=cols["depth"])


def _batch_plan(cols: dict, t: np.ndarray, shape: tuple, s: _Setup, cur, rotation: float, entry, direction,
                extra) -> Plan:
    """The Plan of a batch from its array columns: NaN and a refusal in every refused row."""
    n = t.shape[0]
    code = np.broadcast_to(cols["code"], (n,))
    ok = code == _OK

    def field_of(name, width):
        if name not in cols:
            return np.full((n, width) if width else (n,), np.nan)
        v = cols[name]
        a = np.stack(np.broadcast_arrays(*v), axis=-1) if isinstance(v, tuple) else np.array(v, dtype=float)
        a = np.broadcast_to(a, (n, width) if width else (n,)).copy()
        a[~ok] = np.nan
        return a

    q = cols["q"].copy() if "q" in cols else np.full((n, 8), np.nan)
    q[~ok] = np.nan
    status = np.asarray(PLAN_STATUS, dtype=object)[code]
    reason = np.full(n, "", dtype=object)
    refusals: dict[int, TrusbotError] = {}
    for i in np.flatnonzero(~ok):
        row = _Row(cols, int(i))
        if entry is not None:
            row["entry"] = _xyz(extra[i])
        if direction is not None:
            row["direction"] = _xyz(extra[i])
        refusals[int(i)] = error = _refusal(int(code[i]), row, s, None if cur is None else cur[i], rotation)
        reason[i] = str(error)
    return Plan(joints=q.reshape(shape + (8,)), target_mm=np.array(t).reshape(shape + (3,)),
                t1_mm=field_of("t1", 3).reshape(shape + (3,)), t2_mm=field_of("t2", 3).reshape(shape + (3,)),
                insertion_point_mm=field_of("ins", 3).reshape(shape + (3,)),
                direction=field_of("u", 3).reshape(shape + (3,)), tilt_rad=field_of("tilt", 0).reshape(shape),
                depth_mm=field_of("depth", 0).reshape(shape), status=status.reshape(shape),
                reason=reason.reshape(shape), refusals=refusals)


# ------------------------------------------------------------------ checking a given plan
def plan_misses(result: Plan, geometry: RobotGeometry = RobotGeometry(), calibration: Calibration | None = None,
                *, entry=None) -> np.ndarray:
    """The forward-kinematics check's misses of a plan's joints (same model), batch-first.

    Parameters
    ----------
    result : Plan
        Of any shape (...); its ``joints``, ``target_mm``, ``t1_mm``, ``t2_mm`` are checked.
    geometry : RobotGeometry
        The geometry it was planned with.
    calibration : Calibration, optional
        The model it was planned with (the design when omitted).
    entry : array_like, shape (3,) or (..., 3), mm, optional
        A point the needle's own line must pass through; its leading shape broadcasts to
        the plan's.

    Returns
    -------
    ndarray, shape (..., 5) or (..., 6) with ``entry``, mm
        In :data:`PLAN_CHECKS` order: the tip from the target, T1 from the needle line,
        T2 from the planned T2, the target from the sagittal and transverse planes, the
        entry point from the needle's line.
    """
    s = _setup(geometry, calibration or _DESIGN)
    q = np.asarray(result.joints, float)
    shape = q.shape[:-1]

    def flat(a, w: int) -> np.ndarray:
        return np.broadcast_to(np.asarray(a, float), shape + (w,)).reshape(-1, w)

    e = None if entry is None else _points(entry, "entry")
    if e is not None:
        if not np.all(np.isfinite(e)):
            raise TrusbotError(f"entry must be three finite numbers (x, y, z in mm), got {e.tolist()}")
        try:
            fits = np.broadcast_shapes(shape, e.shape[:-1]) == shape
        except ValueError:
            fits = False
        if not fits:
            raise ShapeError(f"entry {e.shape} and the plan's shape {shape} do not broadcast together "
                             "(the entry's leading shape must broadcast to the plan's)")
    if shape == () and (e is None or e.shape == (3,)):  # one plan: the float columns plan() checks it with
        cols = {k: tuple(np.asarray(getattr(result, name), float).tolist())
                for k, name in (("t", "target_mm"), ("t1", "t1_mm"), ("t2", "t2_mm"))}
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            return np.array(_misses(_Floats, q, cols, e, s))
    cols = {"t": tuple(flat(result.target_mm, 3).T), "t1": tuple(flat(result.t1_mm, 3).T),
            "t2": tuple(flat(result.t2_mm, 3).T)}
    with np.errstate(invalid="ignore", divide="ignore"):
        misses = _misses(_Arrays, q.reshape(-1, 8), cols, None if e is None else flat(e, 3), s)
    return np.stack(misses, axis=-1).reshape(shape + (len(misses),))


def check_plan(result: Plan, geometry: RobotGeometry = RobotGeometry(), calibration: Calibration | None = None,
               *, entry=None, tolerance_mm: float = PLAN_CHECK_TOLERANCE_MM) -> None:
    """Check a plan by forward kinematics of the same model (DESIGN.md §9).

    The joints' needle tip must be on the target, their guide line through T1, T2,
    the needle's own line through the entry point (when given), and the target in
    both TRUS image planes, each within ``tolerance_mm`` (:func:`plan_misses`).
    :func:`plan` makes the same check before it returns.

    Parameters
    ----------
    result : Plan
        Of any shape; every reachable target is checked.
    geometry : RobotGeometry
        The geometry it was planned with.
    calibration : Calibration, optional
        The model it was planned with (the design when omitted).
    entry : array_like, shape (3,) or (..., 3), mm, optional
        A point the needle's own line must pass through.
    tolerance_mm : float
        The largest miss allowed for each check, mm.

    Raises
    ------
    PlanCheckError
        Naming what is missed and by how much (the first failing target in C order).
    """
    misses = plan_misses(result, geometry, calibration, entry=entry)
    reachable = np.asarray(result.reachable)
    flat = misses.reshape(-1, misses.shape[-1])
    for i, row in enumerate(flat):
        error = _fk_refusal(row, tolerance_mm) if reachable.reshape(-1)[i] else None
        if error is not None:
            raise error


def _probe_errors(kwargs: dict):
    calibration = kwargs.get("calibration")
    return None if calibration is None else calibration.probe


def _finite_scalar(value, name: str, unit: str) -> float:
    """``value`` as a finite float, or a TrusbotError naming it."""
    try:
        a = np.asarray(value, dtype=float) if np.ndim(value) == 0 else None
    except (TypeError, ValueError):
        a = None
    if a is None or not np.isfinite(a):
        raise TrusbotError(f"{name} must be one finite number in {unit}, got {value!r}")
    return float(a)


def plan_from_image(point_mm, plane: Literal["sagittal", "transverse"], probe_rotation_rad: float,
                    probe_translation_mm: float, **kwargs) -> Plan:
    """Plan from a TRUS image point taken at the given probe joints.

    Parameters
    ----------
    point_mm : (float, float)
        (u, v) in the sagittal image or (a, b) in the transverse image, mm.
    plane : {"sagittal", "transverse"}
        Which image the point was picked in.
    probe_rotation_rad, probe_translation_mm : float
        Probe joints when the image was taken, rad and mm.
    **kwargs
        Passed to :func:`plan` (entry, direction, geometry, calibration, current).

    Returns
    -------
    Plan
        Of shape (), with a note for each probe joint it moves.
    """
    geometry = kwargs.get("geometry", RobotGeometry())
    pt = np.asarray(point_mm, float).reshape(-1)
    if pt.shape != (2,) or not np.all(np.isfinite(pt)):
        raise TrusbotError(f"image point must be two finite numbers in mm, got {point_mm!r}")
    probe_rotation_rad = _finite_scalar(probe_rotation_rad, "probe_rotation_rad", "rad")
    probe_translation_mm = _finite_scalar(probe_translation_mm, "probe_translation_mm", "mm")
    if plane == "sagittal":
        target = sagittal_to_base(pt, probe_rotation_rad, probe_translation_mm, geometry.probe,
                                  errors=_probe_errors(kwargs))
    elif plane == "transverse":
        target = transverse_to_base(pt, probe_rotation_rad, probe_translation_mm, geometry.probe,
                                    errors=_probe_errors(kwargs))
    else:
        raise TrusbotError(f"plane must be 'sagittal' or 'transverse', not {plane!r}")
    result = plan(target, **kwargs)
    notes = []
    rotation, translation = float(result.joints[0]), float(result.joints[1])
    if abs(translation - probe_translation_mm) > 1e-9:
        notes.append(f"probe_translation_mm: the image was taken at {probe_translation_mm:.3f} mm; the plan "
                     f"moves the probe to {translation:.3f} mm so that the target lies in the transverse "
                     "image plane")
    if abs(rotation - probe_rotation_rad) > 1e-9:
        notes.append(f"probe_rotation_rad: the image was taken at {math.degrees(probe_rotation_rad):.3f}°; "
                     f"the plan turns the probe to {math.degrees(rotation):.3f}° so that the target lies "
                     "in the sagittal image plane")
    return dataclasses.replace(result, notes=result.notes + tuple(notes))

"""The two stacked stages and the needle line: paper eqs. (2) and (4).

    P_T1 = (f*_top(θt1, θt2), z_t) + (δx_t, δy_t, δz_t)
    P_T2 = (f*_bottom(θb1, θb2), z_b) + (δx_b, δy_b, δz_b)
    u    = (P_T2 − P_T1) / |P_T2 − P_T1|        (points into the patient, −z)

A point at distance l beyond T2 is P_T2 + u·l (eq. 2). Positioner joints are
``(..., 4)`` = (θt1, θt2, θb1, θb2).
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import ShapeError
from ..params import AssemblyErrors, Calibration, RobotGeometry
from .compliance import compliance_of, deflected_stage_fk, drive_twist
from .stage_fk import stage_linkage_points

__all__ = ["stage_end_points", "positioner_linkage", "needle_axis", "needle_point",
           "line_plane_intersection"]


def _assembly_array(assembly: AssemblyErrors | np.ndarray | None) -> np.ndarray:
    if assembly is None:
        return np.zeros(6)
    if isinstance(assembly, AssemblyErrors):
        return assembly.as_array()
    return np.asarray(assembly, dtype=float)


def stage_end_points(positioner: np.ndarray, geometry: RobotGeometry = RobotGeometry(),
                     calibration: Calibration | None = None, *,
                     assembly: AssemblyErrors | np.ndarray | None = None
                     ) -> tuple[np.ndarray, np.ndarray]:
    """T1 and T2 in the base frame (eq. 4).

    Parameters
    ----------
    positioner : array_like, shape (..., 4), rad
        (θt1, θt2, θb1, θb2).
    geometry : RobotGeometry
        The two stages' geometry and their planes z_t, z_b (mm, base frame {B}).
    calibration : Calibration, optional
        Stage and assembly errors (zero when omitted: eq. 2); with a load compliance in it
        the stage ends are the deflected ones (eq. 3 plus the elastic deflection).
    assembly : AssemblyErrors or array_like (..., 6), optional
        Overrides ``calibration.assembly``; an array broadcasts, so a swarm
        ``(P, 1, 6)`` of assembly offsets is one call.

    Returns
    -------
    t1, t2 : ndarray, shape (..., 3), mm
        P_T1* and P_T2* of eq. (4) in the base frame {B}; the leading shape is the
        joints' broadcast with the assembly offsets'. The joints are not checked against
        the limits (NaN where a stage's geometry is impossible).
    """
    q = np.asarray(positioner, dtype=float)
    if q.shape[-1:] != (4,):
        raise ShapeError(f"positioner joints must have a last axis of 4, got shape {q.shape}")
    cal = calibration or Calibration()
    off = _assembly_array(cal.assembly if assembly is None else assembly)
    # a calibration with the load's compliance gives the deflected stage ends (eq. 3 + δT)
    top_xy = deflected_stage_fk(q[..., 0:2], geometry.top, cal.top, compliance_of(cal, "top"))
    bottom_xy = deflected_stage_fk(q[..., 2:4], geometry.bottom, cal.bottom, compliance_of(cal, "bottom"))
    shape = np.broadcast_shapes(top_xy.shape[:-1], off.shape[:-1])
    t1 = np.empty(shape + (3,))
    t2 = np.empty(shape + (3,))
    t1[..., :2] = top_xy + off[..., 0:2]
    t1[..., 2] = geometry.z_t_mm + off[..., 2]
    t2[..., :2] = bottom_xy + off[..., 3:5]
    t2[..., 2] = geometry.z_b_mm + off[..., 5]
    return t1, t2


def positioner_linkage(positioner: np.ndarray, geometry: RobotGeometry = RobotGeometry(),
                       calibration: Calibration | None = None) -> dict[str, dict[str, np.ndarray]]:
    """The linkage points of both stages in the base frame (eq. 4 applied to Fig. 10a).

    Each stage's points from :func:`~trusbot.kinematics.stage_fk.stage_linkage_points`
    (its modified model) are placed in the stage plane z_t or z_b and shifted by that
    stage's assembly offset (δx, δy, δz), so that ``T`` of the top stage is T1 and
    ``T`` of the bottom stage is T2 of :func:`stage_end_points`. With the load's compliance in
    the calibration each stage is drawn at its discs' elastic twist
    (:func:`~trusbot.kinematics.compliance.drive_twist`).

    Parameters
    ----------
    positioner : array_like, shape (..., 4), rad
        (θt1, θt2, θb1, θb2).
    geometry : RobotGeometry
        The two stages' geometry and their planes z_t, z_b (mm, base frame {B}).
    calibration : Calibration, optional
        Stage and assembly errors (zero when omitted).

    Returns
    -------
    dict
        ``{"top": {name: (..., 3)}, "bottom": {name: (..., 3)}}``, mm, names as in
        :data:`~trusbot.kinematics.stage_fk.LINKAGE_POINTS`.
    """
    q = np.asarray(positioner, dtype=float)
    if q.shape[-1:] != (4,):
        raise ShapeError(f"positioner joints must have a last axis of 4, got shape {q.shape}")
    cal = calibration or Calibration()
    out: dict[str, dict[str, np.ndarray]] = {}
    for name, joints, offset in (("top", q[..., 0:2], cal.assembly.top_offset()),
                                 ("bottom", q[..., 2:4], cal.assembly.bottom_offset())):
        z = geometry.stage_z_mm(name) + offset[2]
        pts = stage_linkage_points(joints, geometry.stage(name), cal.stage(name))
        comp = compliance_of(cal, name)
        if comp is not None:
            # under the load: the linkage at the twisted joints, moved by what the linear
            # deflection adds to them (second order: a few % of a mm-size deflection near the
            # centre) so that T stays stage_end_points' T
            sg, errors = geometry.stage(name), cal.stage(name)
            pts = stage_linkage_points(joints + drive_twist(joints, sg, errors, comp), sg, errors)
            rest = deflected_stage_fk(joints, sg, errors, comp) - pts["T"]
            pts = {k: v + rest for k, v in pts.items()}
        out[name] = {k: np.concatenate([v + offset[:2], np.full(v.shape[:-1] + (1,), z)], axis=-1)
                     for k, v in pts.items()}
    return out


def needle_axis(t1: np.ndarray, t2: np.ndarray) -> np.ndarray:
    """Unit needle direction u = (T2 − T1)/|T2 − T1|, shape (..., 3).

    Parameters
    ----------
    t1, t2 : array_like, shape (..., 3), mm
        The top and bottom stage ends (eq. 4), broadcast together.

    Returns
    -------
    u : ndarray, shape (..., 3)
        Unit vector from T1 towards T2 (into the patient, −z by design); NaN where T1 = T2.
    """
    d = np.asarray(t2, float) - np.asarray(t1, float)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def needle_point(t1: np.ndarray, t2: np.ndarray, distance_mm: np.ndarray | float) -> np.ndarray:
    """The point at ``distance_mm`` beyond T2 along the needle (eq. 2), shape (..., 3).

    Parameters
    ----------
    t1, t2 : array_like, shape (..., 3), mm
        The top and bottom stage ends (eq. 4).
    distance_mm : float or array_like, shape (...), mm
        Distance l beyond T2 along u (negative: back towards T1).

    Returns
    -------
    point : ndarray, shape (..., 3), mm
        P_T2 + u·l (eq. 2), the leading shapes broadcast.

    Examples
    --------
    >>> import numpy as np
    >>> needle_point(np.array([0, 0, -25.0]), np.array([0, 0, -130.0]), 70.0)
    array([   0.,    0., -200.])
    """
    u = needle_axis(t1, t2)
    return np.asarray(t2, float) + u * np.asarray(distance_mm, float)[..., None]


def _line_plane_floats(p1: tuple, p2: tuple, z_mm: float) -> tuple[float, float, float]:
    """:func:`line_plane_intersection` of one line given as two (x, y, z) float tuples (the batch's
    operations, in the same order)."""
    dz = p2[2] - p1[2]
    s = (z_mm - p1[2]) / dz if dz != 0.0 else math.nan
    return p1[0] + s * (p2[0] - p1[0]), p1[1] + s * (p2[1] - p1[1]), p1[2] + s * (p2[2] - p1[2])


def line_plane_intersection(p1: np.ndarray, p2: np.ndarray, z_mm: float) -> np.ndarray:
    """Where the line through p1 and p2 (shape (..., 3)) crosses the plane z = z_mm.

    Returns NaN (all three components) where the line is parallel to the plane (p1 and p2
    at the same z: also a line lying in the plane, or p1 = p2), in a batch as for a single
    line, so the two agree.

    Parameters
    ----------
    p1, p2 : array_like, shape (..., 3), mm
        Two points of each line (the same leading shape, or broadcastable).
    z_mm : float
        The plane z = z_mm, mm, in the points' frame.

    Returns
    -------
    point : ndarray, shape (..., 3), mm
        p1 + s (p2 − p1) with s = (z_mm − p1_z)/(p2_z − p1_z): on the infinite line, so
        also outside the segment p1–p2; NaN where p1_z = p2_z.
    """
    p1 = np.asarray(p1, float)
    p2 = np.asarray(p2, float)
    if p1.shape == p2.shape == (3,):  # one line: scalar arithmetic (planning a single target)
        return np.array(_line_plane_floats(tuple(p1.tolist()), tuple(p2.tolist()), z_mm))
    dz = p2[..., 2] - p1[..., 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(dz != 0.0, (z_mm - p1[..., 2]) / dz, np.nan)
    return p1 + s[..., None] * (p2 - p1)

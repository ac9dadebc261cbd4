"""The 2-DOF probe manipulator and the TRUS image planes (DESIGN.md §3, our model).

The probe axis is parallel to z through ``axis_xy_mm``; its tip is at
z = tip_z_mm − probe_translation_mm. With α = probe rotation,
e_v = (−sin α, cos α, 0) spans the sagittal plane with −z, and
e_a = (cos α, sin α, 0) with e_v spans the transverse plane.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import JointLimitError, ShapeError, UnreachableError
from ..params import ProbeGeometry

__all__ = [
    "probe_tip",
    "image_axes",
    "sagittal_to_base",
    "transverse_to_base",
    "base_to_sagittal",
    "base_to_transverse",
    "sagittal_off_plane",
    "transverse_off_plane",
    "probe_joints_for_target",
]

_DESIGN = ProbeGeometry()


def probe_tip(rotation_rad, translation_mm, probe: ProbeGeometry = _DESIGN) -> np.ndarray:
    """Probe tip in the base frame, shape (..., 3), mm (rotation only turns it)."""
    if np.ndim(rotation_rad) == 0 and np.ndim(translation_mm) == 0:  # one pose
        return np.array([probe.axis_xy_mm[0], probe.axis_xy_mm[1], probe.tip_z_mm - float(translation_mm)])
    rotation_rad, translation_mm = np.broadcast_arrays(np.asarray(rotation_rad, float),
                                                       np.asarray(translation_mm, float))
    out = np.empty(rotation_rad.shape + (3,))
    out[..., 0] = probe.axis_xy_mm[0]
    out[..., 1] = probe.axis_xy_mm[1]
    out[..., 2] = probe.tip_z_mm - translation_mm
    return out


def image_axes(rotation_rad) -> tuple[np.ndarray, np.ndarray]:
    """(e_a, e_v), each shape (..., 3): the in-plane axes that turn with the probe."""
    a = np.asarray(rotation_rad, float)
    if a.ndim == 0:  # one pose (planning, its check): scalar trigonometry
        c, s = math.cos(float(a)), math.sin(float(a))
        return np.array([c, s, 0.0]), np.array([-s, c, 0.0])
    zero = np.zeros_like(a)
    e_a = np.stack([np.cos(a), np.sin(a), zero], axis=-1)
    e_v = np.stack([-np.sin(a), np.cos(a), zero], axis=-1)
    return e_a, e_v


def _image_point(image_mm) -> np.ndarray:
    """Image points as a float array (..., 2); a plain (u, v) pair is shape (2,)."""
    pt = np.asarray(image_mm, float)
    if pt.ndim == 0 or pt.shape[-1] != 2:
        raise ShapeError(f"image points must have shape (..., 2) in mm, got shape {pt.shape}")
    return pt


def _base_point(points_mm) -> np.ndarray:
    """Base-frame points as a float array (..., 3)."""
    p = np.asarray(points_mm, float)
    if p.ndim == 0 or p.shape[-1] != 3:
        raise ShapeError(f"base-frame points must have shape (..., 3) in mm, got shape {p.shape}")
    return p


def sagittal_to_base(image_mm, rotation_rad, translation_mm,
                     probe: ProbeGeometry = _DESIGN) -> np.ndarray:
    """Sagittal image points (u along −z, v away from the axis) to the base frame.

    Parameters
    ----------
    image_mm : array_like, shape (..., 2)
        (u, v) in the sagittal image, mm.
    rotation_rad, translation_mm : array_like, shape (...)
        Probe joints when the image was taken; broadcast against ``image_mm[..., 0]``.
    probe : ProbeGeometry

    Returns
    -------
    ndarray, shape (..., 3)
        Base-frame points, mm. Inverse of :func:`base_to_sagittal` on the plane.

    >>> sagittal_to_base([10.0, 30.0], 0.0, 0.0)
    array([   0.,  -15., -100.])
    """
    pt = _image_point(image_mm)
    tip = probe_tip(rotation_rad, translation_mm, probe)
    _, e_v = image_axes(rotation_rad)
    origin = tip + np.array([0.0, 0.0, probe.sagittal_offset_mm])
    return origin - pt[..., 0:1] * np.array([0.0, 0.0, 1.0]) + pt[..., 1:2] * e_v


def transverse_to_base(image_mm, rotation_rad, translation_mm,
                       probe: ProbeGeometry = _DESIGN) -> np.ndarray:
    """Transverse image points (a along e_a, b along e_v) to the base frame.

    Parameters
    ----------
    image_mm : array_like, shape (..., 2)
        (a, b) in the transverse image, mm.
    rotation_rad, translation_mm : array_like, shape (...)
        Probe joints when the image was taken; broadcast against ``image_mm[..., 0]``.
    probe : ProbeGeometry

    Returns
    -------
    ndarray, shape (..., 3)
        Base-frame points, mm. Inverse of :func:`base_to_transverse` on the plane.
    """
    pt = _image_point(image_mm)
    tip = probe_tip(rotation_rad, translation_mm, probe)
    e_a, e_v = image_axes(rotation_rad)
    origin = tip + np.array([0.0, 0.0, probe.transverse_offset_mm])
    return origin + pt[..., 0:1] * e_a + pt[..., 1:2] * e_v


def _sagittal_coordinates(points_mm, rotation_rad, translation_mm, probe: ProbeGeometry):
    p = _base_point(points_mm)
    tip = probe_tip(rotation_rad, translation_mm, probe)
    e_a, e_v = image_axes(rotation_rad)
    rel = p - tip
    u = probe.sagittal_offset_mm - rel[..., 2]
    return u, np.sum(rel * e_v, axis=-1), np.sum(rel * e_a, axis=-1)


def _transverse_coordinates(points_mm, rotation_rad, translation_mm, probe: ProbeGeometry):
    p = _base_point(points_mm)
    tip = probe_tip(rotation_rad, translation_mm, probe)
    e_a, e_v = image_axes(rotation_rad)
    rel = p - tip
    return (np.sum(rel * e_a, axis=-1), np.sum(rel * e_v, axis=-1),
            rel[..., 2] - probe.transverse_offset_mm)


def base_to_sagittal(points_mm, rotation_rad, translation_mm,
                     probe: ProbeGeometry = _DESIGN) -> np.ndarray:
    """Base-frame points projected into the sagittal image, (u, v), mm.

    Parameters
    ----------
    points_mm : array_like, shape (..., 3)
    rotation_rad, translation_mm : array_like, shape (...)
        Probe joints; broadcast against ``points_mm[..., 0]``.
    probe : ProbeGeometry

    Returns
    -------
    ndarray, shape (..., 2)
        (u, v); the distance off the plane is :func:`sagittal_off_plane`.
    """
    u, v, _ = _sagittal_coordinates(points_mm, rotation_rad, translation_mm, probe)
    return np.stack([u, v], axis=-1)


def sagittal_off_plane(points_mm, rotation_rad, translation_mm,
                       probe: ProbeGeometry = _DESIGN) -> np.ndarray:
    """Signed distance of base-frame points (..., 3) off the sagittal plane (along e_a), (...), mm."""
    return _sagittal_coordinates(points_mm, rotation_rad, translation_mm, probe)[2]


def base_to_transverse(points_mm, rotation_rad, translation_mm,
                       probe: ProbeGeometry = _DESIGN) -> np.ndarray:
    """Base-frame points projected into the transverse image, (a, b), mm.

    Parameters
    ----------
    points_mm : array_like, shape (..., 3)
    rotation_rad, translation_mm : array_like, shape (...)
        Probe joints; broadcast against ``points_mm[..., 0]``.
    probe : ProbeGeometry

    Returns
    -------
    ndarray, shape (..., 2)
        (a, b); the distance off the plane is :func:`transverse_off_plane`.
    """
    a, b, _ = _transverse_coordinates(points_mm, rotation_rad, translation_mm, probe)
    return np.stack([a, b], axis=-1)


def transverse_off_plane(points_mm, rotation_rad, translation_mm,
                         probe: ProbeGeometry = _DESIGN) -> np.ndarray:
    """Signed distance of base-frame points (..., 3) off the transverse plane (along z), (...), mm."""
    return _transverse_coordinates(points_mm, rotation_rad, translation_mm, probe)[2]


def probe_joints_for_target(target_mm, probe: ProbeGeometry = _DESIGN) -> tuple[float, float]:
    """Probe (rotation, translation) that put ``target_mm`` (3,) in both image planes.

    The rotation turns the sagittal plane onto the target (v ≥ 0), the translation
    moves the transverse plane to the target's z.

    Raises
    ------
    JointLimitError
        If either joint would leave its limits.
    UnreachableError
        If the target lies on the probe axis (no sagittal rotation is defined).
    """
    t = np.asarray(target_mm, float).reshape(3)
    w = t[:2] - np.asarray(probe.axis_xy_mm)
    if np.hypot(*w) < 1e-9:
        raise UnreachableError("target lies on the probe axis: no sagittal plane rotation is defined",
                               limit="probe rotation")
    rotation = float(np.arctan2(-w[0], w[1]))
    translation = float(probe.tip_z_mm + probe.transverse_offset_mm - t[2])
    lo, hi = probe.rotation_limits_rad
    if not lo <= rotation <= hi:
        raise JointLimitError("probe_rotation_rad", rotation, lo, hi, "rad")
    lo, hi = probe.translation_limits_mm
    if not lo <= translation <= hi:
        raise JointLimitError("probe_translation_mm", translation, lo, hi, "mm")
    return rotation, translation

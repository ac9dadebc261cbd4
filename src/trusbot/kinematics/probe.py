"""The 2-DOF probe manipulator and the TRUS image planes (DESIGN.md §3, our model).

The probe axis is parallel to z through ``axis_xy_mm``; its tip is at
z = tip_z_mm − probe_translation_mm. With α = probe rotation,
e_v = (−sin α, cos α, 0) spans the sagittal plane with −z, and
e_a = (cos α, sin α, 0) with e_v spans the transverse plane.

A calibrated probe (:class:`~trusbot.params.ProbeErrors`) moves the probe's body
frame {P} (:func:`probe_frame`: origin on the rotation axis at the tip, columns
e_a, e_v, w); the image planes are fixed in {P}: the sagittal point (u, v) is
(0, v, sagittal_offset − u) and the transverse point (a, b) is (a, b,
transverse_offset). Every map takes ``errors=`` (zero when omitted: the design).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import JointLimitError, ShapeError, TrusbotError, UnreachableError
from ..params import ProbeErrors, ProbeGeometry

__all__ = [
    "probe_frame",
    "probe_point",
    "probe_point_jacobian",
    "probe_tip",
    "image_axes",
    "sagittal_to_base",
    "transverse_to_base",
    "base_to_sagittal",
    "base_to_transverse",
    "sagittal_off_plane",
    "transverse_off_plane",
    "probe_joints_for_target",
    "probe_joints",
    "ProbeJoints",
    "PROBE_REASONS",
]


ProbeErrorsLike = ProbeErrors | np.ndarray | None


def _calibrated(errors: ProbeErrorsLike) -> bool:
    """Whether ``errors`` moves the probe from its design (a zero calibration takes the fast path)."""
    if errors is None:
        return False
    if isinstance(errors, ProbeErrors):
        return not errors.is_zero()
    return bool(np.any(ProbeErrors.array_from(errors) != 0.0))


def _rx(angle) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    o, z = np.ones_like(c), np.zeros_like(c)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def _ry(angle) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    o, z = np.ones_like(c), np.zeros_like(c)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def _rz(angle) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    o, z = np.ones_like(c), np.zeros_like(c)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def _d_rotation(rotation: np.ndarray, axis: int) -> np.ndarray:
    """d/dθ of an elementary rotation R(θ) about ``axis``: R · [e_axis]×."""
    k = np.zeros((3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    k[j, i], k[i, j] = 1.0, -1.0
    return rotation @ k


def _translation_direction(e: np.ndarray) -> np.ndarray:
    """t̂ = (cos ty sin tx, sin ty, −cos ty cos tx), (..., 3)."""
    tx, ty = e[..., 4], e[..., 5]
    return np.stack([np.cos(ty) * np.sin(tx), np.sin(ty), -np.cos(ty) * np.cos(tx)], axis=-1)


def probe_frame(rotation_rad, translation_mm, probe: ProbeGeometry = ProbeGeometry(),
                errors: ProbeErrorsLike = None) -> tuple[np.ndarray, np.ndarray]:
    """The probe's body frame {P} in the base frame.

    R = Ry(daxis_x)·Rx(−daxis_y)·Rz(α + dalpha) and
    o = (axis_xy + (dc_x, dc_y), tip_z) + t̂·(1 + dscale)·(s + ds)
    (:class:`~trusbot.params.ProbeErrors`).

    Parameters
    ----------
    rotation_rad, translation_mm : array_like, shape (...)
        Probe joints α (rad) and s (mm), broadcast together; not checked against the limits.
    probe : ProbeGeometry
        Probe axis position, tip height and image offsets (mm), joint limits.
    errors : ProbeErrors or array_like (..., 9), optional
        ``ProbeErrors.NAMES`` order (rad, mm, dimensionless as ``ProbeErrors.UNITS``).
        Zero when omitted: R = Rz(α), o = the probe tip of :func:`probe_tip`.

    Returns
    -------
    R : ndarray, shape (..., 3, 3)
        Columns e_a, e_v and the rotation axis w.
    origin : ndarray, shape (..., 3), mm
        The probe tip (on the rotation axis).
    """
    e = ProbeErrors.array_from(errors)
    alpha = np.asarray(rotation_rad, float) + e[..., 7]
    s = np.asarray(translation_mm, float)
    R = _ry(e[..., 0]) @ _rx(-e[..., 1]) @ _rz(alpha)
    base = np.stack(np.broadcast_arrays(probe.axis_xy_mm[0] + e[..., 2], probe.axis_xy_mm[1] + e[..., 3],
                                        np.full(np.shape(e[..., 2]), probe.tip_z_mm)), axis=-1)
    travel = ((1.0 + e[..., 6]) * (s + e[..., 8]))[..., None]
    return R, base + _translation_direction(e) * travel


def probe_point(points_probe_mm, rotation_rad, translation_mm, probe: ProbeGeometry = ProbeGeometry(),
                errors: ProbeErrorsLike = None) -> np.ndarray:
    """Points fixed in the probe frame {P} (e.g. a tracker marker) in the base frame, (..., 3) mm.

    Parameters
    ----------
    points_probe_mm : array_like, shape (..., 3)
        Coordinates in {P} (along e_a, e_v, w from the probe tip), mm.
    rotation_rad, translation_mm : array_like, shape (...)
        Probe joints α (rad) and s (mm), broadcast against ``points_probe_mm[..., 0]``.
    probe : ProbeGeometry
        Probe axis position, tip height and image offsets (mm), joint limits.
    errors : ProbeErrors or array_like (..., 9), optional
        Calibrated probe errors (``ProbeErrors.NAMES`` order); zero when omitted.

    Returns
    -------
    ndarray, shape (..., 3), mm
        o + R·m in the base frame (R, o of :func:`probe_frame`).

    Examples
    --------
    >>> probe_point([10.0, 0.0, 40.0], np.pi / 2, 20.0).round(9).tolist()
    [0.0, -35.0, -130.0]
    """
    R, o = probe_frame(rotation_rad, translation_mm, probe, errors)
    return o + np.einsum("...ij,...j->...i", R, _base_point(points_probe_mm))


def probe_point_jacobian(points_probe_mm, rotation_rad, translation_mm, probe: ProbeGeometry = ProbeGeometry(),
                         errors: ProbeErrorsLike = None) -> np.ndarray:
    """Analytic d point / d errors of :func:`probe_point`, (..., 3, 9), ``ProbeErrors.NAMES`` order.

    (d point / d points_probe is R of :func:`probe_frame`.) Units: mm per rad, mm per mm,
    mm per unit scale, as the parameter.

    Parameters
    ----------
    points_probe_mm : array_like, shape (..., 3), mm
        Coordinates in {P}, as :func:`probe_point`.
    rotation_rad, translation_mm : array_like, shape (...)
        Probe joints α (rad) and s (mm).
    probe : ProbeGeometry
        Probe axis position, tip height and image offsets (mm), joint limits.
    errors : ProbeErrors or array_like (..., 9), optional
        The errors the derivative is taken at; zero when omitted.

    Returns
    -------
    jacobian : ndarray, shape (..., 3, 9)
        Rows (x, y, z) of the base-frame point; columns daxis_x, daxis_y, dc_x, dc_y,
        dtrans_x, dtrans_y, dscale, dalpha, ds (mm/rad, mm/rad, mm/mm, mm/mm, mm/rad,
        mm/rad, mm per unit scale, mm/rad, mm/mm).
    """
    e = ProbeErrors.array_from(errors)
    m = _base_point(points_probe_mm)
    alpha = np.asarray(rotation_rad, float) + e[..., 7]
    s = np.asarray(translation_mm, float)
    ry, rx, rz = _ry(e[..., 0]), _rx(-e[..., 1]), _rz(alpha)

    def apply(M: np.ndarray) -> np.ndarray:
        return np.einsum("...ij,...j->...i", M, m)

    tx, ty = e[..., 4], e[..., 5]
    t_hat = _translation_direction(e)
    scale = (1.0 + e[..., 6])[..., None]
    travel = (s + e[..., 8])[..., None]
    dt_dtx = np.stack([np.cos(ty) * np.cos(tx), np.zeros_like(tx), np.cos(ty) * np.sin(tx)], axis=-1)
    dt_dty = np.stack([-np.sin(ty) * np.sin(tx), np.cos(ty), np.sin(ty) * np.cos(tx)], axis=-1)
    unit_x = np.array([1.0, 0.0, 0.0])
    unit_y = np.array([0.0, 1.0, 0.0])
    columns = np.broadcast_arrays(
        apply(_d_rotation(ry, 1) @ rx @ rz),
        -apply(ry @ _d_rotation(rx, 0) @ rz),
        unit_x, unit_y,
        dt_dtx * scale * travel, dt_dty * scale * travel,
        t_hat * travel,
        apply(ry @ rx @ _d_rotation(rz, 2)),
        t_hat * scale)
    return np.stack(columns, axis=-1)


def probe_tip(rotation_rad, translation_mm, probe: ProbeGeometry = ProbeGeometry(),
              errors: ProbeErrorsLike = None) -> np.ndarray:
    """Probe tip in the base frame, shape (..., 3), mm (by design the rotation only turns it).

    Parameters
    ----------
    rotation_rad, translation_mm : array_like, shape (...)
        Probe joints α (rad) and s (mm), broadcast together.
    probe : ProbeGeometry
        Probe axis position, tip height and image offsets (mm), joint limits.
    errors : ProbeErrors or array_like (..., 9), optional
        Calibrated probe errors; zero when omitted: (axis_xy, tip_z − s), whatever α.

    Returns
    -------
    ndarray, shape (..., 3), mm
        The origin of {P} (:func:`probe_frame`), a new array.
    """
    if _calibrated(errors):
        R, o = probe_frame(rotation_rad, translation_mm, probe, errors)
        return np.broadcast_to(o, R.shape[:-1]).copy()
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
    """(e_a, e_v), each shape (..., 3): the in-plane axes that turn with the probe.

    Parameters
    ----------
    rotation_rad : array_like, shape (...), rad
        Probe rotation α (of the designed probe: no calibration applies here).

    Returns
    -------
    e_a, e_v : ndarray, shape (..., 3)
        e_a = (cos α, sin α, 0), the sagittal plane's normal; e_v = (−sin α, cos α, 0), the
        direction of the image's v (away from the probe axis).
    """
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
                     probe: ProbeGeometry = ProbeGeometry(), errors: ProbeErrorsLike = None) -> np.ndarray:
    """Sagittal image points (u along −z, v away from the axis) to the base frame.

    Parameters
    ----------
    image_mm : array_like, shape (..., 2)
        (u, v) in the sagittal image, mm.
    rotation_rad, translation_mm : array_like, shape (...)
        Probe joints when the image was taken (rad, mm); broadcast against ``image_mm[..., 0]``.
    probe : ProbeGeometry
        Probe axis position, tip height and image offsets (mm), joint limits.
    errors : ProbeErrors or array_like (..., 9), optional
        Calibrated probe errors (the image plane moves with {P}); zero when omitted.

    Returns
    -------
    ndarray, shape (..., 3)
        Base-frame points, mm: (axis_xy, z_tip + sagittal_offset − u) + v·e_v by design.
        Inverse of :func:`base_to_sagittal` on the plane.

    Examples
    --------
    >>> sagittal_to_base([10.0, 30.0], 0.0, 0.0)
    array([   0.,  -15., -100.])
    """
    pt = _image_point(image_mm)
    local = np.stack(np.broadcast_arrays(0.0, pt[..., 1], probe.sagittal_offset_mm - pt[..., 0]), -1)
    return _to_base(local, rotation_rad, translation_mm, probe, errors)


def transverse_to_base(image_mm, rotation_rad, translation_mm,
                       probe: ProbeGeometry = ProbeGeometry(), errors: ProbeErrorsLike = None) -> np.ndarray:
    """Transverse image points (a along e_a, b along e_v) to the base frame.

    Parameters
    ----------
    image_mm : array_like, shape (..., 2)
        (a, b) in the transverse image, mm.
    rotation_rad, translation_mm : array_like, shape (...)
        Probe joints when the image was taken (rad, mm); broadcast against ``image_mm[..., 0]``.
    probe : ProbeGeometry
        Probe axis position, tip height and image offsets (mm), joint limits.
    errors : ProbeErrors or array_like (..., 9), optional
        Calibrated probe errors (the image plane moves with {P}); zero when omitted.

    Returns
    -------
    ndarray, shape (..., 3)
        Base-frame points, mm: (axis_xy, z_tip + transverse_offset) + a·e_a + b·e_v by
        design. Inverse of :func:`base_to_transverse` on the plane.
    """
    pt = _image_point(image_mm)
    local = np.stack(np.broadcast_arrays(pt[..., 0], pt[..., 1], probe.transverse_offset_mm), -1)
    return _to_base(local, rotation_rad, translation_mm, probe, errors)


def _to_base(local_mm, rotation_rad, translation_mm, probe: ProbeGeometry, errors) -> np.ndarray:
    """Points (..., 3) given in {P} to the base frame: o + R·local (the design's R = Rz(α) directly)."""
    if _calibrated(errors):
        R, o = probe_frame(rotation_rad, translation_mm, probe, errors)
        return o + np.einsum("...ij,...j->...i", R, local_mm)
    e_a, e_v = image_axes(rotation_rad)
    return (probe_tip(rotation_rad, translation_mm, probe) + local_mm[..., 0:1] * e_a
            + local_mm[..., 1:2] * e_v + local_mm[..., 2:3] * np.array([0.0, 0.0, 1.0]))


def _in_probe_frame(points_mm, rotation_rad, translation_mm, probe: ProbeGeometry, errors):
    """Base-frame points (..., 3) in {P}, Rᵀ (p − o), as its three coordinates (each (...)).

    For the design, R = Rz(α): the projections on e_a and e_v and the height above the tip.
    """
    p = _base_point(points_mm)
    if _calibrated(errors):
        R, o = probe_frame(rotation_rad, translation_mm, probe, errors)
        q = np.einsum("...ji,...j->...i", R, p - o)
        return q[..., 0], q[..., 1], q[..., 2]
    e_a, e_v = image_axes(rotation_rad)
    rel = p - probe_tip(rotation_rad, translation_mm, probe)
    return np.sum(rel * e_a, axis=-1), np.sum(rel * e_v, axis=-1), rel[..., 2]


def _sagittal_coordinates(points_mm, rotation_rad, translation_mm, probe: ProbeGeometry, errors=None):
    x, y, z = _in_probe_frame(points_mm, rotation_rad, translation_mm, probe, errors)
    return probe.sagittal_offset_mm - z, y, x


def _transverse_coordinates(points_mm, rotation_rad, translation_mm, probe: ProbeGeometry, errors=None):
    x, y, z = _in_probe_frame(points_mm, rotation_rad, translation_mm, probe, errors)
    return x, y, z - probe.transverse_offset_mm


def base_to_sagittal(points_mm, rotation_rad, translation_mm,
                     probe: ProbeGeometry = ProbeGeometry(), errors: ProbeErrorsLike = None) -> np.ndarray:
    """Base-frame points projected into the sagittal image, (u, v), mm.

    Parameters
    ----------
    points_mm : array_like, shape (..., 3)
        Base-frame points, mm.
    rotation_rad, translation_mm : array_like, shape (...)
        Probe joints (rad, mm); broadcast against ``points_mm[..., 0]``.
    probe : ProbeGeometry
        Probe axis position, tip height and image offsets (mm), joint limits.
    errors : ProbeErrors or array_like (..., 9), optional
        Calibrated probe errors; zero when omitted.

    Returns
    -------
    ndarray, shape (..., 2)
        (u, v), mm: u = sagittal_offset − (height above the probe tip along w), v = the
        component along e_v (negative on the far side of the axis). The point is projected:
        the distance off the plane is :func:`sagittal_off_plane`.
    """
    u, v, _ = _sagittal_coordinates(points_mm, rotation_rad, translation_mm, probe, errors)
    return np.stack([u, v], axis=-1)


def sagittal_off_plane(points_mm, rotation_rad, translation_mm,
                       probe: ProbeGeometry = ProbeGeometry(), errors: ProbeErrorsLike = None) -> np.ndarray:
    """Signed distance of base-frame points (..., 3) off the sagittal plane (along e_a), (...), mm.

    Parameters
    ----------
    points_mm : array_like, shape (..., 3)
        Base-frame points, mm.
    rotation_rad, translation_mm : array_like, shape (...)
        Probe joints (rad, mm); broadcast against ``points_mm[..., 0]``.
    probe : ProbeGeometry
        Probe axis position, tip height and image offsets (mm), joint limits.
    errors : ProbeErrors or array_like (..., 9), optional
        Calibrated probe errors; zero when omitted.

    Returns
    -------
    ndarray, shape (...), mm
        (p − o)·e_a (Rᵀ(p − o) along e_a with a calibration): positive on the e_a side.
    """
    return _sagittal_coordinates(points_mm, rotation_rad, translation_mm, probe, errors)[2]


def base_to_transverse(points_mm, rotation_rad, translation_mm,
                       probe: ProbeGeometry = ProbeGeometry(), errors: ProbeErrorsLike = None) -> np.ndarray:
    """Base-frame points projected into the transverse image, (a, b), mm.

    Parameters
    ----------
    points_mm : array_like, shape (..., 3)
        Base-frame points, mm.
    rotation_rad, translation_mm : array_like, shape (...)
        Probe joints (rad, mm); broadcast against ``points_mm[..., 0]``.
    probe : ProbeGeometry
        Probe axis position, tip height and image offsets (mm), joint limits.
    errors : ProbeErrors or array_like (..., 9), optional
        Calibrated probe errors; zero when omitted.

    Returns
    -------
    ndarray, shape (..., 2)
        (a, b), mm: the components along e_a and e_v from the probe axis. The point is
        projected: the distance off the plane is :func:`transverse_off_plane`.
    """
    a, b, _ = _transverse_coordinates(points_mm, rotation_rad, translation_mm, probe, errors)
    return np.stack([a, b], axis=-1)


def transverse_off_plane(points_mm, rotation_rad, translation_mm,
                         probe: ProbeGeometry = ProbeGeometry(), errors: ProbeErrorsLike = None) -> np.ndarray:
    """Signed distance of base-frame points (..., 3) off the transverse plane (along z), (...), mm.

    Parameters
    ----------
    points_mm : array_like, shape (..., 3)
        Base-frame points, mm.
    rotation_rad, translation_mm : array_like, shape (...)
        Probe joints (rad, mm); broadcast against ``points_mm[..., 0]``.
    probe : ProbeGeometry
        Probe axis position, tip height and image offsets (mm), joint limits.
    errors : ProbeErrors or array_like (..., 9), optional
        Calibrated probe errors; zero when omitted.

    Returns
    -------
    ndarray, shape (...), mm
        Height above the transverse plane along w (+z by design): z − (z_tip + transverse_offset).
    """
    return _transverse_coordinates(points_mm, rotation_rad, translation_mm, probe, errors)[2]


#: Why a target has no probe pose (``ProbeJoints.reason``); ``"ok"`` where it has one.
PROBE_REASONS = ("ok", "target not finite", "on the probe axis", "no calibrated pose", "rotation limit",
                 "translation limit")


@dataclass(frozen=True)
class ProbeJoints:
    """Probe joints for a batch of targets (:func:`probe_joints`), the leading shape (...) of the targets.

    Attributes
    ----------
    rotation_rad : ndarray, shape (...), rad
        Probe rotation α.
    translation_mm : ndarray, shape (...), mm
        Probe translation s. Both NaN where no pose puts the target in both image planes (a joint beyond its limit
        keeps its value: the refusal says by how much).
    code : ndarray of int, shape (...)
        Index into :data:`PROBE_REASONS` per target (0 where reachable).
    """

    rotation_rad: np.ndarray
    translation_mm: np.ndarray
    code: np.ndarray

    @property
    def reachable(self) -> np.ndarray:
        """Targets with a probe pose inside the joint limits, bool (...).

        Returns
        -------
        ndarray of bool, shape (...)
            ``code == 0``.
        """
        return self.code == 0

    @property
    def reason(self) -> np.ndarray:
        """One of :data:`PROBE_REASONS` per target, str (...).

        Returns
        -------
        ndarray of str, shape (...)
            ``"ok"``, ``"target not finite"``, ``"on the probe axis"``, ``"no calibrated pose"``,
            ``"rotation limit"`` or ``"translation limit"`` (the first check that fails).
        """
        return np.asarray(PROBE_REASONS)[self.code]


def probe_joints(targets_mm, probe: ProbeGeometry = ProbeGeometry(), errors: ProbeErrorsLike = None, *,
                 strict: bool = True) -> ProbeJoints:
    """Probe (rotation, translation) that put each target in both image planes, batch-first.

    The rotation turns the sagittal plane onto the target (v ≥ 0): α = atan2(−w_x, w_y)
    with w the target's offset from the probe axis; the translation moves the transverse
    plane to the target's z: s = tip_z + transverse_offset − z. With ``errors`` this
    closed form starts a Newton iteration on (off-sagittal, off-transverse) = 0 of the
    calibrated frame (:func:`probe_frame`), all targets together, each to 1e-10 mm.

    Parameters
    ----------
    targets_mm : array_like, shape (..., 3), mm
        Targets in the base frame.
    probe : ProbeGeometry
        Probe axis position, tip height and image offsets (mm), joint limits.
    errors : ProbeErrors or array_like (..., 9), optional
        Calibrated probe errors (broadcast against the targets); zero when omitted.
    strict : bool
        Raise for the first target (in C order) without a pose; otherwise mark it in ``code``.

    Returns
    -------
    ProbeJoints
        Fields of the targets' leading shape (...).

    Raises
    ------
    ShapeError
        If ``targets_mm`` is not (..., 3).
    TrusbotError
        If ``strict`` and a target is not finite.
    UnreachableError
        If ``strict`` and a target lies on the probe axis or no calibrated pose is found.
    JointLimitError
        If ``strict`` and a joint would leave its limits (rotation checked first).

    Examples
    --------
    >>> j = probe_joints([[10.0, 0.0, -190.0], [0.0, -45.0, -190.0]], strict=False)
    >>> j.reason.tolist(), round(float(j.translation_mm[0]), 6)
    (['ok', 'on the probe axis'], 45.0)
    """
    t = np.asarray(targets_mm, dtype=float)
    if t.ndim == 0 or t.shape[-1] != 3:
        raise ShapeError(f"targets must have shape (..., 3) (x, y, z in mm), got {t.shape}")
    if t.shape == (3,) and not _calibrated(errors):  # one target: its scalar twin, tested equal
        rotation, translation, code = _probe_joints_one(float(t[0]), float(t[1]), float(t[2]), probe)
        result = ProbeJoints(np.asarray(rotation), np.asarray(translation), np.asarray(code))
    else:
        result = _probe_joints_array(t, probe, errors)
    if strict and result.code.any():
        _raise_first(result, probe)
    return result


def _probe_joints_array(t: np.ndarray, probe: ProbeGeometry, errors: ProbeErrorsLike) -> ProbeJoints:
    """:func:`probe_joints` for targets (..., 3), as arrays; codes index :data:`PROBE_REASONS`."""
    wx, wy = t[..., 0] - probe.axis_xy_mm[0], t[..., 1] - probe.axis_xy_mm[1]
    rotation = np.arctan2(-wx, wy)
    translation = probe.tip_z_mm + probe.transverse_offset_mm - t[..., 2]
    # the first failing check names the target; NaN compares False
    code = np.where(np.isfinite(rotation) & np.isfinite(translation),
                    np.where(wx * wx + wy * wy < 1e-18, 2, 0), 1)
    if _calibrated(errors):
        rotation, translation, converged = _solve_calibrated(t, rotation, translation, probe, errors)
        code = np.where((code == 0) & ~converged, 3, code)
    solved = code == 0
    rotation = np.where(solved, rotation, np.nan)
    translation = np.where(solved, translation, np.nan)
    lo, hi = probe.rotation_limits_rad
    code = np.where(solved & ~((rotation >= lo) & (rotation <= hi)), 4, code)
    lo, hi = probe.translation_limits_mm
    code = np.where((code == 0) & ~((translation >= lo) & (translation <= hi)), 5, code)
    return ProbeJoints(rotation_rad=rotation, translation_mm=translation, code=code)


def _probe_joints_one(x: float, y: float, z: float, probe: ProbeGeometry) -> tuple[float, float, int]:
    """The design probe's joints of :func:`_probe_joints_array` for one target, in scalar arithmetic.

    Returns (rotation, translation, code); 0-d numpy costs ~5x more than the plan's stage IK.
    """
    wx, wy = x - probe.axis_xy_mm[0], y - probe.axis_xy_mm[1]
    # numpy's arctan2, not libm's: bit-equal to the array path
    rotation = float(np.arctan2(-wx, wy)) if math.isfinite(wx) and math.isfinite(wy) else math.nan
    translation = probe.tip_z_mm + probe.transverse_offset_mm - z
    if not (math.isfinite(rotation) and math.isfinite(translation)):
        return math.nan, math.nan, 1
    if wx * wx + wy * wy < 1e-18:
        return math.nan, math.nan, 2
    lo, hi = probe.rotation_limits_rad
    if not lo <= rotation <= hi:
        return rotation, translation, 4
    lo, hi = probe.translation_limits_mm
    return rotation, translation, 0 if lo <= translation <= hi else 5


def _raise_first(result: ProbeJoints, probe: ProbeGeometry) -> None:
    """Raise the refusal of the first target without a pose, with its numbers."""
    index = tuple(int(i) for i in np.argwhere(result.code != 0)[0])
    row = None if not index else int(np.ravel_multi_index(index, result.code.shape))
    reason = PROBE_REASONS[int(result.code[index])]
    if reason == "target not finite":
        raise TrusbotError(f"target must be three finite numbers (x, y, z in mm){_row(row)}")
    if reason == "on the probe axis":
        raise UnreachableError(f"target{_row(row)} lies on the probe axis: no sagittal plane rotation "
                               "is defined", limit="probe rotation")
    if reason == "no calibrated pose":
        raise UnreachableError(f"no probe pose puts the target{_row(row)} in both image planes of this probe "
                               "calibration (Newton did not converge)", limit="probe calibration")
    if reason == "rotation limit":
        raise JointLimitError("probe_rotation_rad", float(result.rotation_rad[index]),
                              *probe.rotation_limits_rad, "rad", row=row)
    raise JointLimitError("probe_translation_mm", float(result.translation_mm[index]),
                          *probe.translation_limits_mm, "mm", row=row)


def _row(row: int | None) -> str:
    return "" if row is None else f" (row {row})"


def probe_joints_for_target(target_mm, probe: ProbeGeometry = ProbeGeometry(),
                            errors: ProbeErrorsLike = None):
    """Probe (rotation, translation) that put ``target_mm`` in both image planes (:func:`probe_joints`, strict).

    Parameters
    ----------
    target_mm : array_like, shape (3,) or (..., 3), mm
        Target(s) in the base frame.
    probe : ProbeGeometry
        Probe axis position, tip height and image offsets (mm), joint limits.
    errors : ProbeErrors or array_like (..., 9), optional
        Calibrated probe errors; zero when omitted.

    Returns
    -------
    rotation_rad : float, or ndarray of shape (...) for a batch
        Probe rotation α, rad.
    translation_mm : float, or ndarray of shape (...) for a batch
        Probe translation s, mm.

    Raises
    ------
    JointLimitError
        If either joint would leave its limits.
    UnreachableError
        If the target lies on the probe axis (no sagittal rotation is defined), or no
        calibrated pose is found.
    TrusbotError
        If a target is not finite.
    ShapeError
        If ``target_mm`` is not (..., 3).
    """
    joints = probe_joints(target_mm, probe, errors)
    if joints.rotation_rad.ndim == 0:
        return float(joints.rotation_rad), float(joints.translation_mm)
    return joints.rotation_rad, joints.translation_mm


def _solve_calibrated(target: np.ndarray, rotation: np.ndarray, translation: np.ndarray, probe: ProbeGeometry,
                      errors: ProbeErrorsLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Newton on f(α, s) = (q_x, q_z − transverse_offset), q = the target in {P}, for (...) targets.

    Each target stops stepping once its |f| < 1e-10 mm; returns (rotation, translation, converged).
    """
    e = ProbeErrors.array_from(errors)
    shape = np.broadcast_shapes(target.shape[:-1], e.shape[:-1])
    rotation = np.broadcast_to(rotation, shape).copy()
    translation = np.broadcast_to(translation, shape).copy()
    target = np.broadcast_to(target, shape + (3,))
    converged = np.zeros(shape, dtype=bool)
    active = np.all(np.isfinite(target), axis=-1)
    t_hat = _translation_direction(e)
    for _ in range(30):
        R, o = probe_frame(rotation, translation, probe, e)
        q = np.einsum("...ji,...j->...i", R, target - o)
        fx, fz = q[..., 0], q[..., 2] - probe.transverse_offset_mm
        done = active & (np.maximum(np.abs(fx), np.abs(fz)) < 1e-10)
        converged |= done
        active &= ~done
        if not np.any(active):
            break
        # dq/dα: R = A·Rz(α + dalpha), so dq/dα = −[ẑ]× q;  dq/ds = −Rᵀ t̂ (1 + dscale)
        dq_ds = -np.einsum("...ji,...j->...i", R, np.broadcast_to(t_hat, R.shape[:-1])) * (1.0 + e[..., 6:7])
        # J = [[∂q_x/∂α, ∂q_x/∂s], [∂q_z/∂α, ∂q_z/∂s]] = [[q_y, b], [0, d]]
        b, d = dq_ds[..., 0], dq_ds[..., 2]
        with np.errstate(invalid="ignore", divide="ignore"):
            step_s = -fz / d
            step_a = (-fx - b * step_s) / q[..., 1]
        rotation = np.where(active, rotation + step_a, rotation)
        translation = np.where(active, translation + step_s, translation)
        active &= np.isfinite(rotation) & np.isfinite(translation)
    return rotation, translation, converged

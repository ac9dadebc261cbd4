"""Verification (§4.3, Figs. 18–19): model needle lines against measured ones.

For each verification pose the measured needle line passes through the tracked
insertion point and tip point; the model's line through T1 and T2 of eq. (4).
Both are intersected with planes z = −140 mm (near the insertion point) and
z = −200 mm (near the target); the error is the distance between the two
intersections. The original model has zero errors, the modified one the
calibration's. Reduction = (before − after) / before.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import TrusbotError
from ..io.measurements import AssemblyData
from ..kinematics.assembly import line_plane_intersection, stage_end_points
from ..kinematics.stage_fk import stage_fk
from ..paper import FIG18
from ..params import Calibration, RobotGeometry

__all__ = ["VerificationResult", "ErrorGroup", "verify", "PAPER_VERIFICATION"]

#: Fig. 18 of the paper: average errors (mm) of the original and modified models.
PAPER_VERIFICATION = FIG18


@dataclass(frozen=True)
class ErrorGroup:
    """The errors of one Fig. 19 box pair: the original and the modified model, mm.

    Attributes
    ----------
    label : str
        The group (a radius, or a range of radii, mm).
    original_mm, modified_mm : ndarray, shape (n,)
        Each pose's error of the original and the calibrated model at the plane, mm.
    lower : bool
        The modified model's median error is below the original's.
    tighter : bool
        The modified model's interquartile range is below the original's.
    """

    label: str
    original_mm: np.ndarray
    modified_mm: np.ndarray

    @staticmethod
    def _iqr(x: np.ndarray) -> float:
        q1, q3 = np.percentile(x, [25, 75])
        return float(q3 - q1)

    @property
    def lower(self) -> bool:
        """The modified model's median error is below the original's."""
        return bool(np.median(self.modified_mm) < np.median(self.original_mm))

    @property
    def tighter(self) -> bool:
        """The modified model's interquartile range is below the original's."""
        return self._iqr(self.modified_mm) < self._iqr(self.original_mm)

    def to_dict(self) -> dict:
        """JSON form.

        Returns
        -------
        dict
            ``label``, ``n`` and the medians and interquartile ranges of both models (mm),
            ``lower``, ``tighter``.
        """
        return {"label": self.label, "n": int(self.original_mm.size),
                "original_median_mm": float(np.median(self.original_mm)),
                "modified_median_mm": float(np.median(self.modified_mm)),
                "original_iqr_mm": self._iqr(self.original_mm),
                "modified_iqr_mm": self._iqr(self.modified_mm),
                "lower": self.lower, "tighter": self.tighter}


@dataclass(frozen=True)
class VerificationResult:
    """Errors at each plane.

    Attributes
    ----------
    z_mm : list of float
        The planes z = z_mm, base frame, mm.
    original_error_mm, modified_error_mm : list of float
        Mean distance per plane, mm.
    reduction : list of float
        (original − modified) / original per plane.
    measured_mm, original_mm, modified_mm : ndarray, shape (planes, N, 3)
        The intersections (for Fig. 18).
    original_each_mm, modified_each_mm : ndarray, shape (planes, N)
        Each pose's distance between the model's and the measured intersection, mm.
    radius_mm : ndarray, shape (planes, N)
        Distance of the measured intersection from the z axis (for Fig. 19).
    bottom_radius_mm : ndarray, shape (N,)
        Distance of each pose's commanded bottom-stage point from the hinge-circle
        centre (nominal model): the paper groups the z = −140 mm errors by it.
    worse_z_mm : list of float
        The planes (mm) where the calibrated model's mean error exceeds the original's.
    """

    z_mm: list
    original_error_mm: list
    modified_error_mm: list
    reduction: list
    measured_mm: np.ndarray
    original_mm: np.ndarray
    modified_mm: np.ndarray
    original_each_mm: np.ndarray
    modified_each_mm: np.ndarray
    radius_mm: np.ndarray
    bottom_radius_mm: np.ndarray

    def groups(self, plane: int, *, bin_mm: float = 10.0) -> list[ErrorGroup]:
        """The Fig. 19 groups of one plane, with their error statistics.

        As in the paper, the first plane (near the insertion point, where the needle
        passes close to the bottom stage) groups the poses by the commanded bottom-stage
        position's distance from the centre; the others by ``bin_mm`` bins of the
        measured point's distance.

        Parameters
        ----------
        plane : int
            Index into ``z_mm``.
        bin_mm : float
            Width of the radius bins of the planes after the first, mm.

        Returns
        -------
        list of ErrorGroup
            The non-empty groups, by increasing radius (first plane: radii rounded to 0.1 mm).
        """
        if plane == 0:
            key = np.round(self.bottom_radius_mm, 1)
            values = np.unique(key)
            selections = [(f"{v:.1f}", key == v) for v in values]
        else:
            radius = self.radius_mm[plane]
            edges = np.arange(0.0, np.ceil(radius.max() / bin_mm) * bin_mm + bin_mm, bin_mm)
            which = np.digitize(radius, edges) - 1
            selections = [(f"{edges[b]:.0f}–{edges[b + 1]:.0f}", which == b) for b in range(len(edges) - 1)]
        return [ErrorGroup(label, self.original_each_mm[plane][sel], self.modified_each_mm[plane][sel])
                for label, sel in selections if sel.any()]

    @property
    def worse_z_mm(self) -> list[float]:
        """The planes (mm) where the calibrated model's mean error exceeds the original's."""
        return [z for z, a, b in zip(self.z_mm, self.original_error_mm, self.modified_error_mm) if b > a]

    def to_dict(self) -> dict:
        """JSON form (what ``trusbot verify --json`` prints).

        Returns
        -------
        dict
            ``z_mm``, ``original_error_mm``, ``modified_error_mm``, ``reduction`` (lists, one per
            plane), ``n_poses`` and ``worse_z_mm``; the per-pose arrays are left out.
        """
        return {"z_mm": self.z_mm, "original_error_mm": self.original_error_mm,
                "modified_error_mm": self.modified_error_mm, "reduction": self.reduction,
                "n_poses": int(self.measured_mm.shape[1]), "worse_z_mm": self.worse_z_mm}


def verify(data: AssemblyData, calibration: Calibration, geometry: RobotGeometry = RobotGeometry(),
           planes_mm: tuple[float, ...] = (-140.0, -200.0)) -> VerificationResult:
    """Compare the original and the calibrated model on verification measurements.

    Parameters
    ----------
    data : AssemblyData
        Verification poses: positioner joints (N, 4) rad, tracked insertion point and tip
        point (N, 3) mm, base frame (the measured needle line passes through both).
    calibration : Calibration
        The modified model (stage and assembly errors, a compliance if it holds one); the
        original is zero errors.
    geometry : RobotGeometry
        The designed geometry.
    planes_mm : tuple of float
        The planes z = z_mm (mm) the lines are intersected with.

    Returns
    -------
    VerificationResult
        Per plane the mean distance of each model's intersection from the measured one,
        and the reduction (before − after)/before.

    Raises
    ------
    TrusbotError
        The calibration's model is undefined at some pose.
    """
    measured = np.stack([line_plane_intersection(data.ins_mm, data.tip_mm, z) for z in planes_mm])
    out = {}
    for name, cal in (("original", Calibration()), ("modified", calibration)):
        t1, t2 = stage_end_points(data.joints, geometry, cal)
        out[name] = np.stack([line_plane_intersection(t1, t2, z) for z in planes_mm])
    err_o = np.linalg.norm(out["original"] - measured, axis=-1)
    err_m = np.linalg.norm(out["modified"] - measured, axis=-1)
    undefined = ~np.isfinite(err_m[0])
    if undefined.any():
        raise TrusbotError(f"the calibration is not defined at {int(undefined.sum())} of {undefined.size} "
                           "verification poses (an impossible geometry, r·sin(Δ/2) > d1, there)")
    before, after = err_o.mean(axis=1), err_m.mean(axis=1)
    return VerificationResult(
        z_mm=[float(z) for z in planes_mm], original_error_mm=before.tolist(),
        modified_error_mm=after.tolist(), reduction=((before - after) / before).tolist(),
        measured_mm=measured, original_mm=out["original"], modified_mm=out["modified"],
        original_each_mm=err_o, modified_each_mm=err_m,
        radius_mm=np.hypot(measured[..., 0], measured[..., 1]),
        bottom_radius_mm=np.linalg.norm(stage_fk(data.joints[:, 2:4], geometry.bottom), axis=-1))

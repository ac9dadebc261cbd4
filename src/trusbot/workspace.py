"""Workspace analysis: the paper's three requirements (§2, DESIGN.md §4), computed.

On the insertion plane z = z_ins, a needle through insertion point q tilted by φ
towards azimuth β crosses the stage planes at q + h tan φ · (cos β, sin β), with
h = z_stage − z_ins. Each stage reaches the annulus R_in ≤ |p| ≤ R_out of
:func:`~trusbot.kinematics.stage_fk.stage_reach` (a disc, R_in = 0, by design:
R_out = |ρ(Δ_min)| = 34.896 mm; an annulus e.g. for Δ_max = 40°). The largest tilt
towards β is the first s = tan φ > 0 at which |q + s h n| leaves the annulus, in
closed form: it reaches R_out, or it enters the hole R_in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .kinematics.stage_fk import stage_reach
from .params import RobotGeometry

__all__ = ["max_tilt_rad", "WorkspaceReport", "analyse_workspace"]


def max_tilt_rad(q_xy: np.ndarray, azimuth_rad: np.ndarray,
                 geometry: RobotGeometry = RobotGeometry()) -> np.ndarray:
    """Largest needle tilt through insertion point ``q_xy`` towards ``azimuth_rad``.

    Parameters
    ----------
    q_xy : array_like, shape (..., 2), mm
        Insertion points on the plane z = ``geometry.insertion_plane_z_mm``.
    azimuth_rad : array_like, shape (...), rad
        Direction in which the needle's upper end leans (broadcasts with q_xy).
    geometry : RobotGeometry

    Returns
    -------
    tilt : ndarray, shape (...), rad
        NaN where even a vertical needle cannot pass through q (outside a stage's
        annulus); tilts connected to the vertical needle only.

    Examples
    --------
    >>> round(math.degrees(float(max_tilt_rad(np.zeros(2), 0.0))), 2)
    16.88
    """
    q = np.asarray(q_xy, float)
    beta = np.asarray(azimuth_rad, float)
    n = np.stack([np.cos(beta), np.sin(beta)], axis=-1)
    qn = np.sum(q * n, axis=-1)
    qq = np.sum(q * q, axis=-1)
    s_max = np.full(np.broadcast_shapes(qn.shape, qq.shape), np.inf)
    for name in ("top", "bottom"):
        reach = stage_reach(geometry.stage(name))
        r_out, r_in = reach.outer_mm, reach.inner_mm
        h = abs(geometry.stage_z_mm(name) - geometry.insertion_plane_z_mm)
        with np.errstate(invalid="ignore"):
            s = (-qn + np.sqrt(qn**2 - qq + r_out**2)) / h
            if r_in > 0.0:
                # entering the hole: the smaller root of |q + s h n|² = R_in², when it is > 0
                disc = qn**2 - qq + r_in**2
                s_in = np.where((disc >= 0) & (qn < 0), (-qn - np.sqrt(np.maximum(disc, 0.0))) / h, np.inf)
                s = np.fmin(s, s_in)
        s = np.where((qq <= r_out**2) & (qq >= r_in**2), s, np.nan)
        s_max = np.where(np.isnan(s), np.nan, np.fmin(s_max, s))
    return np.arctan(s_max)


@dataclass(frozen=True)
class WorkspaceReport:
    """The requirements, and the maps behind the figure.

    Attributes
    ----------
    requirements : list of dict
        ``{name, required…, achieved…, met}`` per requirement (DESIGN.md §8).
    grid_mm : ndarray, shape (n,)
        Axis of the square grid on the insertion plane.
    cone_half_angle_rad : ndarray, shape (n, n)
        Largest φ such that every direction within φ of −z is reachable (NaN outside).
    max_tilt_any_rad : ndarray, shape (n, n)
        Largest tilt reachable in some direction.
    """

    requirements: list
    grid_mm: np.ndarray
    cone_half_angle_rad: np.ndarray
    max_tilt_any_rad: np.ndarray
    vertical_reach_radius_mm: float

    def to_dict(self) -> dict:
        """JSON-ready form (DESIGN.md §8 ``workspace --json``)."""
        return {"requirements": self.requirements}

    def requirement(self, name: str) -> dict:
        return next(r for r in self.requirements if r["name"] == name)


def analyse_workspace(geometry: RobotGeometry = RobotGeometry(), *, required_diameter_mm: float = 50.0,
                      required_depth_mm: float = 70.0, required_apex_deg: float = 50.0,
                      grid_points: int = 101, azimuths: int = 180) -> WorkspaceReport:
    """Compute the paper's workspace requirements for ``geometry``.

    Returns
    -------
    WorkspaceReport
        ``insertion_circle`` (vertical needle), ``insertion_depth`` (vertical needle
        at the circle's centre, needle stroke minus the distance from T2 to the
        insertion plane), ``insertion_cone`` (apex of the reachable cone at the
        centre, and the fraction of the required circle where the cone is met).
    """
    z_ins = geometry.insertion_plane_z_mm
    reaches = {name: stage_reach(geometry.stage(name)) for name in ("top", "bottom")}
    # a vertical needle through q needs q in both stages' annuli
    outer = min(r.outer_mm for r in reaches.values())
    inner = max(r.inner_mm for r in reaches.values())
    # the centred circle of insertion points a vertical needle covers (none with a hole)
    radius = outer if inner == 0.0 and outer > 0.0 else 0.0
    depth = geometry.needle.insertion_limits_mm[1] - (geometry.z_b_mm - z_ins)
    beta = np.linspace(-math.pi, math.pi, azimuths, endpoint=False)
    centre_tilt = float(np.min(max_tilt_rad(np.zeros((azimuths, 2)), beta, geometry)))
    # the reading behind the centre's tilt: the stage whose reach R at height h from the
    # insertion plane allows the least tilt atan(R/h)
    centre_limits = {name: (reaches[name].outer_mm,
                            abs(geometry.stage_z_mm(name) - z_ins)) for name in ("top", "bottom")}
    limiting = min(centre_limits, key=lambda n: centre_limits[n][0] / centre_limits[n][1])
    half = 0.5 * required_diameter_mm

    extent = max(outer, half) * 1.05
    axis = np.linspace(-extent, extent, grid_points)
    gx, gy = np.meshgrid(axis, axis, indexing="xy")
    q = np.stack([gx, gy], axis=-1)[..., None, :]
    tilts = max_tilt_rad(q, beta, geometry)
    cone = np.min(tilts, axis=-1)
    any_tilt = np.max(tilts, axis=-1)
    inside = np.hypot(gx, gy) <= half
    half_apex = math.radians(0.5 * required_apex_deg)
    cone_ok = np.nan_to_num(cone, nan=-1.0) >= half_apex
    tilt25 = np.nan_to_num(any_tilt, nan=-1.0) >= geometry.max_tilt_rad
    requirements = [
        {"name": "insertion_circle", "insertion_plane_z_mm": z_ins,
         "required_diameter_mm": required_diameter_mm, "achieved_diameter_mm": 2.0 * radius,
         "reach_inner_radius_mm": inner, "reach_outer_radius_mm": outer,
         "reach": ("a disc" if inner == 0.0 else
                   f"an annulus {inner:.3f}–{outer:.3f} mm: no vertical needle within {inner:.3f} mm "
                   "of the axis"),
         "met": bool(2.0 * radius >= required_diameter_mm)},
        {"name": "insertion_depth", "required_depth_mm": required_depth_mm,
         "achieved_depth_mm": depth, "needle_stroke_mm": geometry.needle.insertion_limits_mm[1],
         "bottom_stage_to_plane_mm": geometry.z_b_mm - z_ins,
         "met": bool(depth > required_depth_mm)},
        {"name": "insertion_cone", "required_apex_deg": required_apex_deg,
         "achieved_apex_deg_at_center": (2.0 * math.degrees(centre_tilt)
                                         if math.isfinite(centre_tilt) else None),
         "center_limited_by_stage": limiting, "center_stage_reach_mm": centre_limits[limiting][0],
         "center_stage_height_mm": centre_limits[limiting][1],
         "fraction_of_circle_meeting_cone": float(np.mean(cone_ok[inside])),
         "fraction_of_circle_reaching_max_tilt_some_direction": float(np.mean(tilt25[inside])),
         "max_tilt_deg": math.degrees(geometry.max_tilt_rad),
         "met": bool(2.0 * math.degrees(centre_tilt) >= required_apex_deg and np.all(cone_ok[inside]))},
    ]
    return WorkspaceReport(requirements=requirements, grid_mm=axis, cone_half_angle_rad=cone,
                           max_tilt_any_rad=any_tilt, vertical_reach_radius_mm=radius)

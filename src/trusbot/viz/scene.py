"""What a drawing of the robot shows, as plain arrays (no matplotlib here).

Every point comes from the kinematics: the scissor linkage of each stage from
:func:`~trusbot.kinematics.assembly.positioner_linkage` (the calibrated model when
a calibration is given), the needle from :func:`~trusbot.kinematics.robot.robot_fk`,
the probe and its image planes from :mod:`trusbot.kinematics.probe`. Only the
sizes of things the model has no dimension for (probe radius and length, the
images' field of view, the drawn cone height) are drawing choices, in
:class:`SceneOptions`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..kinematics.assembly import positioner_linkage
from ..kinematics.probe import sagittal_to_base, transverse_to_base
from ..kinematics.robot import robot_fk
from ..kinematics.stage_fk import LINKAGE_LINKS, stage_reach_mm
from ..params import STAGE_NAMES, Calibration, RobotGeometry
from ..workspace import max_tilt_rad

__all__ = ["SceneOptions", "RobotScene", "robot_scene", "WorkspaceScene", "workspace_scene",
           "link_name"]


@dataclass(frozen=True)
class SceneOptions:
    """Sizes of what the kinematic model does not dimension (drawing only), mm and rad.

    Attributes
    ----------
    probe_radius_mm, probe_length_mm : float
        TRUS probe shaft drawn as a cylinder from its tip towards +z.
    sagittal_length_mm : float
        Sagittal field of view along u (from the array reference, along −z).
    image_depth_mm : float
        Field of view away from the probe axis (v in the sagittal, radius in the
        transverse image).
    transverse_half_angle_rad : float
        Half opening of the transverse fan about e_v.
    circle_points : int
        Polyline resolution of hinge circles and fans.
    """

    probe_radius_mm: float = 10.0
    probe_length_mm: float = 150.0
    sagittal_length_mm: float = 60.0
    image_depth_mm: float = 60.0
    transverse_half_angle_rad: float = math.radians(50.0)
    circle_points: int = 96


def link_name(stage: str, link: tuple[str, str]) -> str:
    """Artist id of one scissor arm, e.g. ``"top/AD"``."""
    return f"{stage}/{link[0]}{link[1]}"


@dataclass(frozen=True)
class RobotScene:
    """The drawable geometry of one pose, base frame, mm.

    Attributes
    ----------
    points : dict of str to dict of str to ndarray (3,)
        ``points[stage][name]`` for the linkage points O, A, B, C, D, E, T.
    links : dict of str to ndarray (2, 3)
        The scissor arms by :func:`link_name` (``"top/AD"`` …): start and end point.
    hinge_circles : dict of str to ndarray (K, 3)
        Each stage's hinge circle (centre O, radius r + δr) in its plane.
    needle_driver : ndarray (2, 3)
        T1 → T2 (the driver is held by the two stage ends).
    needle : ndarray (2, 3)
        T2 → needle tip.
    probe_shaft : ndarray (K, 2, 3)
        Cylinder rings at the tip and at the far end.
    probe_tip : ndarray (3,)
    sagittal : ndarray (4, 3)
        Corners of the sagittal field of view.
    transverse : ndarray (K, 3)
        Outline of the transverse fan.
    """

    points: dict
    links: dict
    hinge_circles: dict
    needle_driver: np.ndarray
    needle: np.ndarray
    probe_shaft: np.ndarray
    probe_tip: np.ndarray
    sagittal: np.ndarray
    transverse: np.ndarray

    def all_points(self) -> np.ndarray:
        """Every point of the scene, shape (M, 3) (for axis limits)."""
        parts = [np.stack(list(p.values())) for p in self.points.values()]
        parts += list(self.hinge_circles.values())
        parts += [self.needle_driver, self.needle, self.probe_shaft.reshape(-1, 3),
                  self.sagittal, self.transverse]
        return np.concatenate(parts)


def robot_scene(joints: np.ndarray, geometry: RobotGeometry = RobotGeometry(),
                calibration: Calibration | None = None,
                options: SceneOptions = SceneOptions()) -> RobotScene:
    """The geometry to draw for one joint vector.

    Parameters
    ----------
    joints : array_like, shape (8,)
        In :data:`~trusbot.params.JOINT_NAMES` order, rad and mm.
    geometry : RobotGeometry
    calibration : Calibration, optional
        Drawn with the modified model (eqs. 3, 4) when given, else the nominal one.
    options : SceneOptions

    Returns
    -------
    RobotScene
    """
    q = np.asarray(joints, float).reshape(8)
    cal = calibration or Calibration()
    linkage = positioner_linkage(q[2:6], geometry, cal)
    pose = robot_fk(q, geometry, cal)
    links = {link_name(s, lk): np.stack([linkage[s][lk[0]], linkage[s][lk[1]]])
             for s in STAGE_NAMES for lk in LINKAGE_LINKS}
    phi = np.linspace(0.0, 2.0 * math.pi, options.circle_points + 1)
    ring = np.stack([np.cos(phi), np.sin(phi), np.zeros_like(phi)], axis=-1)
    circles = {s: linkage[s]["O"] + (geometry.stage(s).r_mm + cal.stage(s).dr) * ring
               for s in STAGE_NAMES}

    rotation, translation = q[0], q[1]
    tip = pose.probe_tip_mm
    shaft_ring = tip + options.probe_radius_mm * ring[:, :]
    shaft = np.stack([shaft_ring, shaft_ring + [0.0, 0.0, options.probe_length_mm]], axis=1)
    u = np.array([0.0, options.sagittal_length_mm])
    v = np.array([options.probe_radius_mm, options.image_depth_mm])
    uu, vv = np.array([u[0], u[1], u[1], u[0]]), np.array([v[0], v[0], v[1], v[1]])
    sagittal = sagittal_to_base(np.stack([uu, vv], axis=-1), rotation, translation, geometry.probe)
    fan = np.linspace(-options.transverse_half_angle_rad, options.transverse_half_angle_rad,
                      options.circle_points // 2)
    radius = np.concatenate([np.full(fan.size, options.image_depth_mm),
                             np.full(fan.size, options.probe_radius_mm)])
    angle = np.concatenate([fan, fan[::-1]])
    transverse = transverse_to_base(np.stack([radius * np.sin(angle), radius * np.cos(angle)], axis=-1),
                                    rotation, translation, geometry.probe)
    return RobotScene(
        points=linkage, links=links, hinge_circles=circles,
        needle_driver=np.stack([pose.t1_mm, pose.t2_mm]),
        needle=np.stack([pose.t2_mm, pose.needle_tip_mm]),
        probe_shaft=shaft, probe_tip=tip, sagittal=sagittal,
        transverse=np.concatenate([transverse, transverse[:1]]))


@dataclass(frozen=True)
class WorkspaceScene:
    """The insertion-plane requirements drawn in 3D (DESIGN.md §4), mm.

    Attributes
    ----------
    required_circle : ndarray (K, 3)
        The required insertion circle (50 mm) on z = insertion_plane_z_mm.
    reach_circle : ndarray (K, 3)
        Where a vertical needle can cross that plane (radius min |ρ(Δ_min)|).
    apex_mm : ndarray (3,)
        The cone's apex: an insertion point on the plane.
    cone_rim : ndarray (K, 3)
        Reachable needle directions through the apex (the largest tilt per azimuth,
        no more than the planning limit), drawn ``cone_depth_mm`` into the patient.
    required_rim : ndarray (K, 3)
        The required cone (apex ``required_apex_deg``) at the same depth.
    reach_diameter_mm, apex_min_deg : float
        The vertical reach diameter and the smallest reachable apex angle at the apex.
    """

    required_circle: np.ndarray
    reach_circle: np.ndarray
    apex_mm: np.ndarray
    cone_rim: np.ndarray
    required_rim: np.ndarray
    reach_diameter_mm: float
    apex_min_deg: float
    required_diameter_mm: float
    required_apex_deg: float


def workspace_scene(geometry: RobotGeometry = RobotGeometry(), insertion_point_mm=None, *,
                    required_diameter_mm: float = 50.0, required_apex_deg: float = 50.0,
                    cone_depth_mm: float = 70.0, points: int = 96) -> WorkspaceScene:
    """Insertion circle and cone at the insertion plane for the (designed) geometry.

    Parameters
    ----------
    geometry : RobotGeometry
    insertion_point_mm : array_like (2,) or (3,), optional
        Apex of the cone; its x, y are used on the insertion plane (default the
        circle's centre).
    required_diameter_mm, required_apex_deg : float
        The paper's requirements (§2).
    cone_depth_mm : float
        How far below the plane the cones are drawn.

    Notes
    -----
    A needle through the apex leaning (upper end) towards azimuth β can tilt at most
    :func:`~trusbot.workspace.max_tilt_rad`; its tip then goes the other way, so the
    rim point below the apex for azimuth β is apex + depth·(−tan φ cos β, −tan φ sin β, −1).
    """
    z = geometry.insertion_plane_z_mm
    apex = np.array([0.0, 0.0, z])
    if insertion_point_mm is not None:
        apex[:2] = np.asarray(insertion_point_mm, float).reshape(-1)[:2]
    beta = np.linspace(-math.pi, math.pi, points + 1)
    ring = np.stack([np.cos(beta), np.sin(beta), np.zeros_like(beta)], axis=-1)
    reach = min(stage_reach_mm(geometry.top)[0], stage_reach_mm(geometry.bottom)[0])
    tilt = np.fmin(max_tilt_rad(np.broadcast_to(apex[:2], (beta.size, 2)), beta, geometry),
                   geometry.max_tilt_rad)
    down = np.array([0.0, 0.0, -cone_depth_mm])
    rim = apex + down - cone_depth_mm * np.tan(tilt)[:, None] * ring
    half = math.radians(0.5 * required_apex_deg)
    required_rim = apex + down + cone_depth_mm * math.tan(half) * ring
    plane = np.array([0.0, 0.0, z])
    return WorkspaceScene(
        required_circle=plane + 0.5 * required_diameter_mm * ring,
        reach_circle=plane + reach * ring, apex_mm=apex, cone_rim=rim,
        required_rim=required_rim, reach_diameter_mm=2.0 * reach,
        apex_min_deg=2.0 * math.degrees(float(np.nanmin(tilt))) if np.isfinite(tilt).any() else math.nan,
        required_diameter_mm=required_diameter_mm, required_apex_deg=required_apex_deg)


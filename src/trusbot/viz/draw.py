"""Draw the robot in 3D with matplotlib (headless-safe: no pyplot state, no GUI backend).

The drawing is the kinematics made visible: :func:`~trusbot.viz.scene.robot_scene`
gives every point, this module only turns them into artists. Each artist carries a
``gid`` (``"pose0/top/AD"``, ``"pose0/needle"``, …) so tests and callers can find
it and read its data back.

The view puts the base frame's y axis up, as the robot stands: the needle guide
axis z lies horizontal, the probe below the positioner.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from mpl_toolkits.mplot3d import Axes3D  # type: ignore[import-untyped]  # noqa: F401  (3d projection)
from mpl_toolkits.mplot3d.art3d import Line3D, Poly3DCollection  # type: ignore[import-untyped]

from ..errors import ConfigError, ShapeError
from ..kinematics.stage_fk import LINKAGE_LINKS
from ..params import STAGE_NAMES, Calibration, RobotGeometry
from .scene import (RobotScene, SceneOptions, WorkspaceScene, link_name, robot_scene,
                    workspace_scene)

__all__ = ["PoseStyle", "RobotArtists", "draw_robot", "draw_target", "draw_workspace",
           "robot_figure", "set_equal_aspect", "new_axes", "COLORS"]


#: Colour of each part, the same in every pose (poses differ by line style).
COLORS = {"top": "tab:blue", "bottom": "tab:orange", "needle_driver": "0.35", "needle": "k",
          "probe": "0.6", "sagittal": "tab:green", "transverse": "tab:purple",
          "target": "tab:red", "path": "tab:red", "required": "tab:green", "reach": "0.2",
          "cone": "tab:cyan"}
_STAGE_LABEL = {"top": "t", "bottom": "b"}


@dataclass(frozen=True)
class PoseStyle:
    """How one pose of a batch is drawn.

    Attributes
    ----------
    label : str
        Its legend entry.
    linestyle : str
    alpha : float
        Opacity of its lines (its filled surfaces are fainter).
    linewidth : float
        Width of the scissor arms, points.
    """

    label: str
    linestyle: str = "-"
    alpha: float = 1.0
    linewidth: float = 2.2


def default_styles(n: int, labels: list[str] | None = None) -> list[PoseStyle]:
    """Styles for n poses: earlier poses dashed and faded, the last one solid."""
    if labels is not None and len(labels) != n:
        raise ConfigError(f"{len(labels)} labels for {n} poses")
    names = labels or ([f"pose {i}" for i in range(n)] if n > 1 else ["pose"])
    dashes = ["--", ":", "-."]
    return [PoseStyle(names[i]) if i == n - 1 else
            PoseStyle(names[i], dashes[i % len(dashes)], 0.45, 1.6) for i in range(n)]


@dataclass
class RobotArtists:
    """The artists of one drawn pose, updatable in place (for animations).

    Attributes
    ----------
    lines : dict of str to Line3D
        By gid: ``pose{i}/{stage}/{AB}`` arms, ``pose{i}/{stage}/circle``,
        ``pose{i}/needle_driver``, ``pose{i}/needle``, ``pose{i}/probe_axis``.
    polys : dict of str to Poly3DCollection
        ``pose{i}/probe``, ``pose{i}/sagittal``, ``pose{i}/transverse``.
    texts : dict of str to Text3D
        Point labels by ``pose{i}/{stage}/{name}``.
    """

    prefix: str
    geometry: RobotGeometry
    calibration: Calibration
    options: SceneOptions
    scene: RobotScene
    lines: dict = field(default_factory=dict)
    polys: dict = field(default_factory=dict)
    texts: dict = field(default_factory=dict)

    def update(self, joints: np.ndarray) -> RobotScene:
        """Move every artist to the pose ``joints`` (8,)."""
        scene = robot_scene(joints, self.geometry, self.calibration, self.options)
        self.scene = scene
        p = self.prefix
        for name, seg in scene.links.items():
            self.lines[f"{p}/{name}"].set_data_3d(*seg.T)
        for s in STAGE_NAMES:
            self.lines[f"{p}/{s}/circle"].set_data_3d(*scene.hinge_circles[s].T)
            joints_xyz = np.stack([scene.points[s][k] for k in "ABCDET"])
            self.lines[f"{p}/{s}/joints"].set_data_3d(*joints_xyz.T)
            self.lines[f"{p}/{s}/centre"].set_data_3d(*scene.points[s]["O"][:, None])
        self.lines[f"{p}/needle_driver"].set_data_3d(*scene.needle_driver.T)
        self.lines[f"{p}/needle"].set_data_3d(*scene.needle.T)
        self.lines[f"{p}/needle_tip"].set_data_3d(*scene.needle[1][:, None])
        axis = np.stack([scene.probe_tip, scene.probe_tip + [0, 0, self.options.probe_length_mm]])
        self.lines[f"{p}/probe_axis"].set_data_3d(*axis.T)
        self.polys[f"{p}/probe"].set_verts(_cylinder_quads(scene.probe_shaft))
        self.polys[f"{p}/sagittal"].set_verts([scene.sagittal])
        self.polys[f"{p}/transverse"].set_verts([scene.transverse])
        for key, text in self.texts.items():
            stage, name = key.split("/")[1:]
            text.set_position_3d(_label_position(scene, stage, name))
        return scene


def _cylinder_quads(shaft: np.ndarray) -> list[np.ndarray]:
    """Side quads of a cylinder given its two rings, shaft (K, 2, 3)."""
    a, b = shaft[:, 0], shaft[:, 1]
    return [np.stack([a[k], a[k + 1], b[k + 1], b[k]]) for k in range(len(a) - 1)]


def _label_position(scene: RobotScene, stage: str, name: str) -> np.ndarray:
    """A little outside the point, away from the stage's hinge-circle centre."""
    pts = scene.points[stage]
    p = pts[name]
    out = p - pts["O"]
    n = float(np.linalg.norm(out[:2]))
    push = out / n * 5.0 if n > 1e-9 else np.zeros(3)
    if name == "C":  # C sits between the arms: label it beside them
        side = pts["D"] - pts["E"]
        push = side / max(float(np.linalg.norm(side)), 1e-9) * 4.0
    return p + push


def new_axes(fig: Figure, rect=(0.0, 0.0, 0.68, 1.0)) -> Any:
    """A 3D axes on ``fig`` viewed with y up (the robot as it stands)."""
    ax: Any = fig.add_axes(rect, projection="3d")
    ax.view_init(elev=22.0, azim=-58.0, vertical_axis="y")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm, up)")
    ax.set_zlabel("z (mm, needle axis; patient at −z)")
    return ax


def draw_robot(ax, joints: np.ndarray, geometry: RobotGeometry = RobotGeometry(),
               calibration: Calibration | None = None, *, style: PoseStyle = PoseStyle("pose"),
               index: int = 0, labels: bool = True,
               options: SceneOptions = SceneOptions()) -> RobotArtists:
    """Draw one pose on a 3D axes.

    Parameters
    ----------
    ax : Axes3D
    joints : array_like, shape (8,)
        In :data:`~trusbot.params.JOINT_NAMES` order, rad and mm.
    geometry : RobotGeometry
    calibration : Calibration, optional
        Drawn with the modified model when given.
    style : PoseStyle
    index : int
        Pose number in gids (``pose{index}/…``).
    labels : bool
        Name the linkage points (A_t, B_t, C_t, D_t, E_t, T1; the same for the bottom).
    options : SceneOptions

    Returns
    -------
    RobotArtists
    """
    cal = calibration or Calibration()
    scene = robot_scene(joints, geometry, cal, options)
    art = RobotArtists(f"pose{index}", geometry, cal, options, scene)
    p, ls, a, lw = art.prefix, style.linestyle, style.alpha, style.linewidth

    def line(gid, xyz, **kw) -> Line3D:
        (artist,) = ax.plot(*np.asarray(xyz).T, **kw)
        artist.set_gid(gid)
        art.lines[gid] = artist
        return artist

    for s in STAGE_NAMES:
        c = COLORS[s]
        line(f"{p}/{s}/circle", scene.hinge_circles[s], color=c, lw=0.9, ls=ls, alpha=0.6 * a)
        for lk in LINKAGE_LINKS:
            line(f"{p}/{link_name(s, lk)}", scene.links[link_name(s, lk)], color=c, lw=lw, ls=ls,
                 alpha=a, solid_capstyle="round")
        joints_xyz = np.stack([scene.points[s][k] for k in "ABCDET"])
        line(f"{p}/{s}/joints", joints_xyz, ls="none", marker="o", ms=4.0, mfc="w", mec=c,
             mew=1.3, alpha=a)
        line(f"{p}/{s}/centre", scene.points[s]["O"][None], ls="none", marker="+", ms=7, color=c,
             alpha=a)
        if labels:
            sub = _STAGE_LABEL[s]
            for name in "ABCDE":
                key = f"{p}/{s}/{name}"
                art.texts[key] = ax.text(*_label_position(scene, s, name), f"${name}_{sub}$",
                                         color=c, fontsize=8, alpha=a, ha="center", va="center")
            key = f"{p}/{s}/T"
            art.texts[key] = ax.text(*_label_position(scene, s, "T"),
                                     "$T_1$" if s == "top" else "$T_2$", color="k", fontsize=9,
                                     alpha=a, ha="center", va="center", fontweight="bold")
    line(f"{p}/needle_driver", scene.needle_driver, color=COLORS["needle_driver"], lw=5.0, ls=ls,
         alpha=0.8 * a, solid_capstyle="butt")
    line(f"{p}/needle", scene.needle, color=COLORS["needle"], lw=1.3, ls=ls, alpha=a)
    line(f"{p}/needle_tip", scene.needle[1][None], ls="none", marker="v", ms=5, color="k", alpha=a)
    axis = np.stack([scene.probe_tip, scene.probe_tip + [0, 0, options.probe_length_mm]])
    line(f"{p}/probe_axis", axis, color="0.3", lw=0.7, ls="-.", alpha=a)

    def poly(gid, verts, **kw) -> Poly3DCollection:
        coll = Poly3DCollection(verts, **kw)
        coll.set_gid(gid)
        ax.add_collection3d(coll)
        art.polys[gid] = coll
        return coll

    poly(f"{p}/probe", _cylinder_quads(scene.probe_shaft), facecolor=COLORS["probe"],
         edgecolor="none", alpha=0.35 * a)
    poly(f"{p}/sagittal", [scene.sagittal], facecolor=COLORS["sagittal"], edgecolor=COLORS["sagittal"],
         alpha=0.22 * a, linewidths=0.8)
    poly(f"{p}/transverse", [scene.transverse], facecolor=COLORS["transverse"],
         edgecolor=COLORS["transverse"], alpha=0.22 * a, linewidths=0.8)
    return art


def draw_target(ax, target_mm, path_mm=None, insertion_point_mm=None) -> dict:
    """The target (star), the planned needle path (dashed) and its insertion point."""
    out = {}
    t = np.asarray(target_mm, float).reshape(3)
    (out["target"],) = ax.plot(*t[:, None], ls="none", marker="*", ms=13, color=COLORS["target"],
                               mec="k", mew=0.6, zorder=10)
    out["target"].set_gid("target")
    if path_mm is not None:
        (out["path"],) = ax.plot(*np.asarray(path_mm, float).T, color=COLORS["path"], lw=1.2,
                                 ls=(0, (4, 2)))
        out["path"].set_gid("path")
    if insertion_point_mm is not None:
        (out["insertion_point"],) = ax.plot(*np.asarray(insertion_point_mm, float).reshape(3)[:, None],
                                            ls="none", marker="X", ms=8, color=COLORS["path"], mec="k",
                                            mew=0.5)
        out["insertion_point"].set_gid("insertion_point")
    return out


def draw_workspace(ax, ws: WorkspaceScene) -> dict:
    """Insertion circles on the insertion plane and the reachable / required cones."""
    out = {}
    (out["required_circle"],) = ax.plot(*ws.required_circle.T, color=COLORS["required"], lw=1.0,
                                        ls="--")
    (out["reach_circle"],) = ax.plot(*ws.reach_circle.T, color=COLORS["reach"], lw=0.9, ls="-")
    (out["required_cone"],) = ax.plot(*ws.required_rim.T, color=COLORS["required"], lw=0.8, ls=":")
    rim = ws.cone_rim[np.isfinite(ws.cone_rim).all(axis=1)]
    if len(rim) > 1:
        (out["cone_rim"],) = ax.plot(*rim.T, color=COLORS["cone"], lw=1.0)
        tris = [np.stack([ws.apex_mm, rim[k], rim[k + 1]]) for k in range(len(rim) - 1)]
        cone = Poly3DCollection(tris, facecolor=COLORS["cone"], edgecolor="none", alpha=0.18)
        ax.add_collection3d(cone)
        out["cone"] = cone
    for key, artist in out.items():
        artist.set_gid(f"workspace/{key}")
    return out


def draw_plan_extras(ax, points: list, geometry: RobotGeometry, target_mm=None, path_mm=None,
                     insertion_point_mm=None, workspace: bool = False) -> WorkspaceScene | None:
    """Draw the target with its path, and optionally the insertion circle and cone.

    Appends what was drawn to ``points`` (for the equal-aspect box); returns the
    workspace scene when one was drawn (the legend names it), else None.
    """
    if target_mm is not None:
        draw_target(ax, target_mm, path_mm, insertion_point_mm)
        points.append(np.asarray(target_mm, float).reshape(1, 3))
    if not workspace:
        return None
    ws = workspace_scene(geometry, insertion_point_mm)
    draw_workspace(ax, ws)
    points += [ws.required_circle, ws.cone_rim]
    return ws


def set_equal_aspect(ax, points: np.ndarray, margin_mm: float = 8.0, zoom: float = 1.1) -> None:
    """Limits around ``points`` (M, 3) with one millimetre the same length on every axis."""
    pts = np.asarray(points, float).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    lo, hi = pts.min(axis=0) - margin_mm, pts.max(axis=0) + margin_mm
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(tuple(hi - lo), zoom=zoom)


def legend_handles(styles: list[PoseStyle], *, target: bool, path: bool, workspace: WorkspaceScene | None,
                   geometry: RobotGeometry, calibration: Calibration | None) -> list:
    """Proxy artists naming every kind of thing drawn (the legend sits outside the axes)."""
    model = "calibrated model" if calibration is not None else "nominal model"
    h = [Line2D([], [], color=COLORS["top"], lw=2.2,
                label=f"top stage, z = {geometry.z_t_mm:g} mm ({model})"),
         Line2D([], [], color=COLORS["bottom"], lw=2.2, label=f"bottom stage, z = {geometry.z_b_mm:g} mm"),
         Line2D([], [], color="0.4", ls="none", marker="o", mfc="w", label="joints: A, B on the discs; C, D, E, T"),
         Line2D([], [], color=COLORS["needle_driver"], lw=5, label="needle driver (T1–T2)"),
         Line2D([], [], color=COLORS["needle"], lw=1.3, marker="v", label="needle to its tip"),
         Patch(facecolor=COLORS["probe"], alpha=0.5, label="TRUS probe"),
         Patch(facecolor=COLORS["sagittal"], alpha=0.35, label="sagittal image plane"),
         Patch(facecolor=COLORS["transverse"], alpha=0.35, label="transverse image plane")]
    if target:
        h.append(Line2D([], [], ls="none", marker="*", ms=11, color=COLORS["target"], mec="k",
                        label="target"))
    if path:
        h.append(Line2D([], [], color=COLORS["path"], ls=(0, (4, 2)), marker="X", ms=6,
                        label="planned path, insertion point"))
    if workspace is not None:
        h += [Line2D([], [], color=COLORS["required"], ls="--",
                     label=f"required insertion circle ⌀{workspace.required_diameter_mm:g} mm"),
              Line2D([], [], color=COLORS["reach"],
                     label=f"vertical-needle reach ⌀{workspace.reach_diameter_mm:.2f} mm"),
              Patch(facecolor=COLORS["cone"], alpha=0.35,
                    label=f"reachable cone (apex ≥ {workspace.apex_min_deg:.1f}°)"),
              Line2D([], [], color=COLORS["required"], ls=":",
                     label=f"required cone (apex {workspace.required_apex_deg:g}°)")]
    if len(styles) > 1:
        h += [Line2D([], [], color="k", ls=s.linestyle, alpha=s.alpha, lw=s.linewidth, label=s.label)
              for s in styles]
    return h


def robot_figure(joints: np.ndarray, geometry: RobotGeometry = RobotGeometry(),
                 calibration: Calibration | None = None, *, pose_labels: list[str] | None = None,
                 target_mm=None, path_mm=None, insertion_point_mm=None, workspace: bool = False,
                 labels: bool = True, title: str | None = None, size_in=(11.0, 7.0),
                 options: SceneOptions = SceneOptions()) -> tuple[Figure, list[RobotArtists]]:
    """A figure of the robot at one pose (8,) or several (N, 8).

    Parameters
    ----------
    joints : array_like, shape (8,) or (N, 8)
        Rad and mm, :data:`~trusbot.params.JOINT_NAMES` order. Several poses are drawn
        together, earlier ones dashed and faded (e.g. before / after).
    geometry : RobotGeometry
    calibration : Calibration, optional
        The model drawn (nominal when omitted).
    pose_labels : list of str, optional
        Legend names of the poses.
    target_mm, path_mm, insertion_point_mm : array_like, optional
        Target (3,), planned needle path (K, 3) and insertion point (3,).
    workspace : bool
        Also draw the insertion circles and cones at the insertion plane (apex at
        ``insertion_point_mm`` if given).
    labels : bool
        Name the linkage points of the last pose.
    title : str, optional

    Returns
    -------
    fig : matplotlib.figure.Figure
        Not attached to pyplot (no GUI; close is not needed).
    artists : list of RobotArtists
        One per pose.
    """
    q = np.asarray(joints, float)
    q = q.reshape(1, 8) if q.shape == (8,) else q
    if q.ndim != 2 or q.shape[1] != 8:
        raise ShapeError(f"joints must have shape (8,) or (N, 8), got {np.shape(joints)}")
    styles = default_styles(len(q), pose_labels)
    fig = Figure(figsize=size_in, dpi=100)
    FigureCanvasAgg(fig)  # a raster canvas of its own: no pyplot, no GUI
    ax = new_axes(fig)
    arts = [draw_robot(ax, qi, geometry, calibration, style=styles[i], index=i,
                       labels=labels and i == len(q) - 1, options=options) for i, qi in enumerate(q)]
    pts = [a.scene.all_points() for a in arts]
    ws = draw_plan_extras(ax, pts, geometry, target_mm, path_mm, insertion_point_mm, workspace)
    set_equal_aspect(ax, np.concatenate(pts))
    handles = legend_handles(styles, target=target_mm is not None, path=path_mm is not None,
                             workspace=ws, geometry=geometry, calibration=calibration)
    fig.legend(handles=handles, loc="center left", bbox_to_anchor=(0.73, 0.5), fontsize=8.5,
               frameon=False)
    if title:
        fig.suptitle(title, fontsize=11, x=0.36)
    return fig, arts

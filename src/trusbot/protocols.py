"""Measurement protocols as data: lists of commanded poses (DESIGN.md §6).

- :func:`single_stage_protocol`: 12 radial traces × 8 points × 3 repetitions = 288
  target points in the stage frame, from near the disc centre to near its rim; odd
  repetitions run each trace the other way, so points are approached from both sides.
- :func:`assembly_protocol`: per stage 21 target points (5 × 5 grid, 10-mm pitch,
  no corners); a pair is a top and a bottom point at Chebyshev distance ≤ one pitch:
  141 pairs.
- :func:`verification_protocol`: the same rule on a grid shifted by half a pitch
  (4 × 4, 100 pairs): positions not used for calibration.
- :func:`probe_protocol`: the probe manipulator's grid of rotations × translations ×
  repetitions (9 × 7 × 2 = 126 poses), a tracker marker on the probe (serial calibration).
- :func:`needle_protocol`: a few positioner poses planned from targets spread over the
  workspace × insertion depths × needle rotations (7 × 6 × 4 = 168 rows), the tracker
  reading the needle tip.

A user's own protocol is a :class:`StageProtocol` or :class:`AssemblyProtocol`
built from arrays, or read from CSV (:func:`read_stage_protocol`; the file format is
:mod:`trusbot.io.protocol_file`).

Protocols belong to the experiment, not to a robot: the twin, the real robot and the pose
design (:mod:`trusbot.calibration.design`) all use them, so this module sits below them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import ConfigError
from .io.protocol_file import read_stage_poses, stage_pose_columns
from .kinematics.stage_fk import stage_fk, stage_reach_mm
from .kinematics.stage_ik import stage_ik
from .params import Calibration, ProbeGeometry, RobotGeometry, StageErrors, StageGeometry

__all__ = ["StageProtocol", "AssemblyProtocol", "single_stage_protocol", "reach_scale", "assembly_protocol",
           "verification_protocol", "grid_points", "neighbour_pairs", "read_stage_protocol",
           "stage_protocol_columns", "ProbeProtocol", "NeedleProtocol", "probe_protocol",
           "needle_protocol", "DEFAULT_MARKER_MM"]

#: Nominal position of the tracker marker on the probe, in the probe frame {P}, mm: 25 mm off
#: the axis along e_a, 40 mm above the probe tip (its true position is known to a few mm).
DEFAULT_MARKER_MM = (25.0, 0.0, 40.0)


@dataclass(frozen=True)
class StageProtocol:
    """Commanded target points for one stage, in the order they are run.

    Attributes
    ----------
    points : ndarray, shape (M, 2), mm
        Targets in the stage frame; the controller turns them into joints by IK.
    labels : dict of str to ndarray (M,)
        Per-pose labels kept as extra CSV columns (trace, point, repetition).
    joints : ndarray, shape (M, 2), rad, optional
        Commanded joints, when the protocol fixes them (e.g. a designed one that
        uses both IK branches); they take precedence over ``points``.
    approach_rad : float
        If > 0, each pose is approached from both discs this much lower (same Δ), so
        that every pose is reached turning forwards and backlash is the same at all
        of them (unidirectional approach); 0 moves straight there.
    """

    points: np.ndarray
    labels: dict
    joints: np.ndarray | None = None
    approach_rad: float = 0.0

    def __len__(self) -> int:
        return self.points.shape[0]

    def commanded_joints(self, geometry: StageGeometry = StageGeometry(),
                         errors: StageErrors | None = None, *, stage_name: str = "stage") -> np.ndarray:
        """The joints a controller commands, (M, 2) rad: :attr:`joints`, or the ρ < 0 IK of
        the targets with ``errors`` (nominal model by default)."""
        if self.joints is not None:
            return np.asarray(self.joints, float)
        return stage_ik(self.points, geometry, errors, branch="negative", stage_name=stage_name).joints


@dataclass(frozen=True)
class AssemblyProtocol:
    """Commanded (top, bottom) targets in the stage frames, mm, shape (N, 2) each."""

    top_points: np.ndarray
    bottom_points: np.ndarray
    labels: dict

    def __len__(self) -> int:
        return self.top_points.shape[0]


def reach_scale(geometry: RobotGeometry | StageGeometry | None) -> float:
    """How far a protocol designed for the design geometry is shrunk to fit ``geometry``, in (0, 1].

    The smaller ratio of a stage's outer reach |ρ(Δ_min)| to the design's 34.896 mm (1 for a
    geometry that reaches as far or farther): the protocols keep their poses at the same share
    of the reach, so a geometry with less reach that still meets the workspace's insertion
    circle (``trusbot workspace``) runs every protocol.

    Parameters
    ----------
    geometry : RobotGeometry, StageGeometry or None
        None: the design (1.0).

    Returns
    -------
    float
    """
    if geometry is None:
        return 1.0
    stages = [geometry] if isinstance(geometry, StageGeometry) else [geometry.top, geometry.bottom]
    design = stage_reach_mm(StageGeometry())[0]
    return min(1.0, *(stage_reach_mm(g)[0] / design for g in stages))


def single_stage_protocol(*, traces: int = 12, points: int = 8, repetitions: int = 3,
                          radii_mm: tuple[float, float] = (5.0, 32.0),
                          geometry: StageGeometry = StageGeometry()) -> StageProtocol:
    """The paper's single-stage protocol (§4.1, Fig. 15b): traces × points × repetitions.

    Traces are radial, evenly spaced in angle; each holds ``points`` targets from
    ``radii_mm[0]`` to ``radii_mm[1]`` (on the ρ < 0 branch: Δ from 44.6° to 32.0°
    by design). Odd repetitions run every trace inwards, even ones outwards. With a
    ``geometry`` of less reach than the design's, the outer radius is shrunk by
    :func:`reach_scale` (the design's 32 of 34.9 mm kept as a share).

    Examples
    --------
    >>> p = single_stage_protocol()
    >>> len(p), p.points.shape
    (288, (288, 2))
    """
    if min(traces, points, repetitions) < 1:
        raise ConfigError("traces, points and repetitions must all be >= 1")
    if not 0 <= radii_mm[0] < radii_mm[1]:
        raise ConfigError(f"radii_mm = {radii_mm} must be increasing and >= 0")
    outer = radii_mm[1] * reach_scale(geometry)
    if not radii_mm[0] < outer:
        reach = stage_reach_mm(geometry)[0]
        raise ConfigError(f"the stage reaches {reach:.3f} mm: too little for a radial "
                          f"protocol from {radii_mm[0]} mm")
    radii = np.linspace(radii_mm[0], outer, points)
    angles = np.arange(traces) * (2.0 * math.pi / traces)
    rows, trace_id, point_id, rep_id = [], [], [], []
    for rep in range(repetitions):
        order = range(points) if rep % 2 == 0 else range(points - 1, -1, -1)
        for k, angle in enumerate(angles):
            for j in order:
                rows.append((radii[j] * math.cos(angle), radii[j] * math.sin(angle)))
                trace_id.append(k)
                point_id.append(j)
                rep_id.append(rep)
    return StageProtocol(np.array(rows), {"trace": np.array(trace_id), "point": np.array(point_id),
                                          "repetition": np.array(rep_id)})


def grid_points(pitch_mm: float = 10.0, size: int = 5, *, drop_corners: bool = True) -> np.ndarray:
    """A size × size grid centred on the disc centre (corners dropped), shape (n, 2)."""
    idx = np.arange(size) - 0.5 * (size - 1)
    gx, gy = np.meshgrid(idx, idx, indexing="xy")
    keep = np.ones(gx.shape, bool)
    if drop_corners:
        edge = 0.5 * (size - 1)
        keep &= ~((np.abs(gx) == edge) & (np.abs(gy) == edge))
    return np.column_stack([gx[keep], gy[keep]]) * pitch_mm


def neighbour_pairs(points: np.ndarray, pitch_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i_top, i_bottom) with Chebyshev distance ≤ one pitch."""
    d = np.max(np.abs(points[:, None, :] - points[None, :, :]), axis=-1)
    i, j = np.nonzero(d <= pitch_mm * (1 + 1e-9))
    return i, j


def assembly_protocol(pitch_mm: float = 10.0, size: int = 5) -> AssemblyProtocol:
    """The paper's two-stage protocol (§4.2): 21 points per stage, 141 neighbour pairs.

    >>> len(assembly_protocol())
    141
    """
    pts = grid_points(pitch_mm, size)
    i, j = neighbour_pairs(pts, pitch_mm)
    return AssemblyProtocol(pts[i], pts[j], {"top_point": i, "bottom_point": j})


def verification_protocol(pitch_mm: float = 10.0, size: int = 4) -> AssemblyProtocol:
    """Verification poses (§4.3) at positions other than the calibration grid's.

    >>> len(verification_protocol())
    100
    """
    pts = grid_points(pitch_mm, size, drop_corners=False)
    i, j = neighbour_pairs(pts, pitch_mm)
    return AssemblyProtocol(pts[i], pts[j], {"top_point": i, "bottom_point": j})


def read_stage_protocol(path) -> StageProtocol:
    """A stage protocol from CSV: commanded joints or target points, one pose a row.

    With ``theta1_rad,theta2_rad`` the joints are commanded as they are (an optional
    ``approach_rad`` column, one value for all rows, asks for a unidirectional
    approach); otherwise ``x_mm,y_mm`` are targets for the controller's IK. Files
    written by ``trusbot design-poses`` and stage measurement files both qualify.

    Raises
    ------
    DataFileError
        As :func:`trusbot.io.read_stage_poses`.
    """
    poses = read_stage_poses(path)
    labels = {"pose": np.arange(len(poses))}
    if poses.joints is None:
        return StageProtocol(np.asarray(poses.points, float), labels)
    return StageProtocol(stage_fk(poses.joints), labels, joints=poses.joints,
                         approach_rad=poses.approach_rad)


def stage_protocol_columns(joints: np.ndarray, points: np.ndarray, approach_rad: float = 0.0) -> dict:
    """The CSV columns of a joint-space protocol (what :func:`read_stage_protocol` reads)."""
    return stage_pose_columns(joints, points, approach_rad)


@dataclass(frozen=True)
class ProbeProtocol:
    """Commanded probe joints, in the order they are run, and the marker they are read with.

    Attributes
    ----------
    joints : ndarray, shape (M, 2)
        (``probe_rotation_rad``, ``probe_translation_mm``) per pose, rad and mm.
    labels : dict of str to ndarray (M,)
        Per-pose labels kept as extra CSV columns (rotation, translation, repetition indices).
    marker_mm : (float, float, float)
        Nominal position of the tracker marker in the probe frame {P}, mm.
    """

    joints: np.ndarray
    labels: dict
    marker_mm: tuple[float, float, float] = DEFAULT_MARKER_MM

    def __len__(self) -> int:
        return self.joints.shape[0]


def _inner_range(limits: tuple[float, float], fraction: float) -> tuple[float, float]:
    centre, half = 0.5 * (limits[0] + limits[1]), 0.5 * (limits[1] - limits[0])
    return centre - fraction * half, centre + fraction * half


def probe_protocol(*, rotations: int = 9, translations: int = 7, repetitions: int = 2,
                   geometry: ProbeGeometry = ProbeGeometry(), fraction: float = 0.9,
                   marker_mm: tuple[float, float, float] = DEFAULT_MARKER_MM) -> ProbeProtocol:
    """The probe manipulator's protocol: a grid of rotations × translations × repetitions.

    Rotations and translations are evenly spaced over the central ``fraction`` of their
    joint limits (by design ±81° and −42.5 … 92.5 mm). Each repetition runs the grid
    translation by translation; odd repetitions run it backwards, so every pose is
    approached from both sides. Several rotations make the marker trace circles about the
    rotation axis (axis direction and position), several translations make those circles
    move along the translation direction (its direction and scale). Three rotations × two
    translations already identify the ten identifiable parameters (seven probe errors, the
    marker's three coordinates; tolerance-scaled condition number 108.6); the default grid
    (condition number 140.7, no weak combination) spreads the poses over the whole joint range and
    raises the smallest scaled singular value from 0.113 to 0.400, so every standard deviation is
    about 3.5× smaller. :func:`trusbot.calibration.serial_identifiability.probe_identifiability` computes these
    for any grid.

    Examples
    --------
    >>> p = probe_protocol()
    >>> len(p), p.joints.shape
    (126, (126, 2))
    """
    if min(rotations, translations, repetitions) < 1:
        raise ConfigError("rotations, translations and repetitions must all be >= 1")
    if not 0 < fraction <= 1:
        raise ConfigError(f"fraction = {fraction} must lie in (0, 1]")
    alpha = np.linspace(*_inner_range(geometry.rotation_limits_rad, fraction), rotations)
    s = np.linspace(*_inner_range(geometry.translation_limits_mm, fraction), translations)
    grid_a, grid_s = np.meshgrid(np.arange(rotations), np.arange(translations), indexing="xy")
    ia, js = grid_a.reshape(-1), grid_s.reshape(-1)  # translation by translation, rotations within
    rows, reps = [], []
    for rep in range(repetitions):
        order = np.arange(ia.size) if rep % 2 == 0 else np.arange(ia.size)[::-1]
        rows.append(order)
        reps.append(np.full(ia.size, rep))
    order, rep_id = np.concatenate(rows), np.concatenate(reps)
    joints = np.column_stack([alpha[ia[order]], s[js[order]]])
    return ProbeProtocol(joints, {"rotation": ia[order], "translation": js[order],
                                  "repetition": rep_id},
                         tuple(float(v) for v in marker_mm))  # type: ignore[arg-type]


@dataclass(frozen=True)
class NeedleProtocol:
    """Positioner poses (planned from targets) × insertion depths × needle rotations.

    Attributes
    ----------
    targets_mm, entries_mm : ndarray, shape (K, 3), mm
        Each positioner pose is the plan that puts the needle through ``entries_mm[k]``
        towards ``targets_mm[k]`` (base frame).
    depths_mm : ndarray, shape (D,), mm
        Insertions beyond T2 at each pose, increasing.
    rotations_rad : ndarray, shape (R,), rad
        Needle rotations at each depth.
    """

    targets_mm: np.ndarray
    entries_mm: np.ndarray
    depths_mm: np.ndarray
    rotations_rad: np.ndarray

    def __len__(self) -> int:
        return self.targets_mm.shape[0] * self.depths_mm.size * self.rotations_rad.size

    def positioner_joints(self, geometry: RobotGeometry = RobotGeometry(),
                          calibration: Calibration | None = None) -> np.ndarray:
        """The planned positioner joints (θt1, θt2, θb1, θb2) of each pose, (K, 4) rad.

        Planned with ``calibration`` (the nominal model by default), as a controller would.

        Raises
        ------
        UnreachableError
            A pose the positioner cannot take (names the limit and by how much).
        """
        from .planning import plan
        out = np.empty((self.targets_mm.shape[0], 4))
        q = None
        for k, (target, entry) in enumerate(zip(self.targets_mm, self.entries_mm)):
            result = plan(target, entry=entry, geometry=geometry, calibration=calibration, current=q)
            q = result.joints
            out[k] = q[2:6]
        return out

    def rows(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pose index, depth and rotation of every row in run order, each shape (K·D·R,).

        Depth by depth at each pose (the needle only advances within a pose), every
        rotation at each depth.
        """
        grids = np.meshgrid(np.arange(self.targets_mm.shape[0]), np.arange(self.depths_mm.size),
                            np.arange(self.rotations_rad.size), indexing="ij")
        k, d, r = (g.reshape(-1) for g in grids)
        return k, self.depths_mm[d], self.rotations_rad[r]


def needle_protocol(*, poses: int = 7, depths: int = 6, rotations: int = 4,
                    geometry: RobotGeometry = RobotGeometry(), entry_radius_mm: float = 12.0,
                    tilt_rad: float = math.radians(12.0), target_depth_mm: float = 60.0
                    ) -> NeedleProtocol:
    """The needle driver's protocol: positioner poses × depths × rotations.

    Pose 0 is the vertical needle through the centre of the insertion plane; the others
    enter the insertion plane on a circle of ``entry_radius_mm``, evenly spaced in angle, each
    tilted by ``tilt_rad`` tangentially (so the needle direction differs at every pose; with
    a ``geometry`` of less reach than the design's, the circle and tan(tilt) are shrunk by
    :func:`reach_scale`, so the top stage's point keeps its share of the reach),
    towards a target ``target_depth_mm`` below the plane. Depths run evenly over the needle
    stroke (0 … 100 mm by design); rotations are evenly spaced over a turn, starting at −135°
    (−135°, −45°, 45°, 135°: inside the ±180° limits, 90° apart). Depths identify the zero
    offset, the scale and the tilt of the guide axis; rotations the tip's eccentricity.

    Examples
    --------
    >>> p = needle_protocol()
    >>> len(p), p.targets_mm.shape
    (168, (7, 3))
    """
    if min(poses, depths, rotations) < 1:
        raise ConfigError("poses, depths and rotations must all be >= 1")
    z = geometry.insertion_plane_z_mm
    scale = reach_scale(geometry)
    entry_radius_mm *= scale
    tilt_rad = math.atan(scale * math.tan(tilt_rad))
    entries, targets = [np.array([0.0, 0.0, z])], [np.array([0.0, 0.0, z - target_depth_mm])]
    for k in range(poses - 1):
        a = 2.0 * math.pi * k / (poses - 1)
        entry = np.array([entry_radius_mm * math.cos(a), entry_radius_mm * math.sin(a), z])
        lateral = target_depth_mm * math.tan(tilt_rad)
        b = a + 0.5 * math.pi
        entries.append(entry)
        targets.append(entry + np.array([lateral * math.cos(b), lateral * math.sin(b), -target_depth_mm]))
    lo, hi = geometry.needle.insertion_limits_mm
    rot = -0.75 * math.pi + np.arange(rotations) * (2.0 * math.pi / rotations)
    return NeedleProtocol(np.array(targets), np.array(entries), np.linspace(lo, hi, depths), rot)

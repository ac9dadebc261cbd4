"""Measurement protocols as data: lists of commanded poses (DESIGN.md §6).

- :func:`single_stage_protocol`: 12 radial traces × 8 points × 3 repetitions = 288
  target points in the stage frame, from near the disc centre to near its rim; odd
  repetitions run each trace the other way, so points are approached from both sides.
- :func:`assembly_protocol`: per stage 21 target points (5 × 5 grid, 10-mm pitch,
  no corners); a pair is a top and a bottom point at Chebyshev distance ≤ one pitch:
  141 pairs.
- :func:`verification_protocol`: the same rule on a grid shifted by half a pitch
  (4 × 4, 100 pairs): positions not used for calibration.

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
from .kinematics.stage import stage_fk, stage_ik
from .params import StageErrors, StageGeometry

__all__ = ["StageProtocol", "AssemblyProtocol", "single_stage_protocol", "assembly_protocol",
           "verification_protocol", "grid_points", "neighbour_pairs", "read_stage_protocol",
           "stage_protocol_columns"]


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


def single_stage_protocol(*, traces: int = 12, points: int = 8, repetitions: int = 3,
                          radii_mm: tuple[float, float] = (5.0, 32.0)) -> StageProtocol:
    """The paper's single-stage protocol (§4.1, Fig. 15b): traces × points × repetitions.

    Traces are radial, evenly spaced in angle; each holds ``points`` targets from
    ``radii_mm[0]`` to ``radii_mm[1]`` (on the ρ < 0 branch: Δ from 44.6° to 32.0°
    by design). Odd repetitions run every trace inwards, even ones outwards.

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
    radii = np.linspace(radii_mm[0], radii_mm[1], points)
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

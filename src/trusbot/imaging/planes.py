"""The biplane probe's two image planes as pixel grids, and their maps to {P} and the base frame.

A frame's pixel (column c, row r) lies at (x, y) = (c·S, r·S) mm in the image (S the pixel
size), and in the plane's own coordinates (DESIGN.md §3) at

- sagittal: u = u0 + x (along the probe axis, towards the patient), v = v0 + y (depth);
- transverse: a = a0 + x (across, along e_a), b = v0 + y (depth, along e_v).

v0 is the probe's radius (the image starts at its surface). In the probe frame {P}
(:func:`~trusbot.kinematics.probe.probe_frame`) the sagittal point is (0, v, sagittal_offset − u)
and the transverse point (a, b, transverse_offset), so ``probe_from_image`` is a fixed rigid
transform of the image's (x, y, 0) — the image-to-probe transform a PLUS Server sends with a
frame — and the base frame follows from the probe's (calibrated) pose.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..errors import ConfigError
from ..kinematics.probe import ProbeErrorsLike, probe_frame
from ..params import ProbeGeometry

__all__ = ["ImagePlane", "SAGITTAL", "TRANSVERSE", "probe_from_image", "base_from_image", "project_to_plane",
           "image_to_base"]


@dataclass(frozen=True)
class ImagePlane:
    """One plane's pixel grid.

    Attributes
    ----------
    name : {"sagittal", "transverse"}
    rows, cols : int
        Frame size, pixels.
    pixel_mm : float
        Pixel size along both axes, mm.
    lateral0_mm : float
        u0 (sagittal) or a0 (transverse): the plane coordinate of column 0, mm.
    depth0_mm : float
        v0: the depth of row 0 from the probe axis (the probe's radius), mm.
    """

    name: Literal["sagittal", "transverse"]
    rows: int = 512
    cols: int = 512
    pixel_mm: float = 0.15
    lateral0_mm: float = 0.0
    depth0_mm: float = 8.0

    def __post_init__(self) -> None:
        if self.name not in ("sagittal", "transverse"):
            raise ConfigError(f"image plane {self.name!r} is neither 'sagittal' nor 'transverse'")
        if not (np.isfinite(self.pixel_mm) and self.pixel_mm > 0) or self.rows < 2 or self.cols < 2:
            raise ConfigError(f"image plane {self.rows} x {self.cols} pixels of {self.pixel_mm} mm: need at "
                              "least 2 x 2 pixels of a finite size > 0")

    @property
    def shape(self) -> tuple[int, int]:
        return (self.rows, self.cols)


#: The default planes: 512 × 512 pixels of 0.15 mm (76.8 mm square); the transverse centred on the axis.
SAGITTAL = ImagePlane("sagittal")
TRANSVERSE = ImagePlane("transverse", lateral0_mm=-0.5 * 512 * 0.15)


def probe_from_image(plane: ImagePlane, probe: ProbeGeometry = ProbeGeometry()) -> np.ndarray:
    """The image-to-probe transform (4, 4): image (x, y, 0) mm to {P} mm; right-handed."""
    T = np.eye(4)
    if plane.name == "sagittal":
        T[:3, :3] = [[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]
        T[:3, 3] = [0.0, plane.depth0_mm, probe.sagittal_offset_mm - plane.lateral0_mm]
    else:
        T[:3, 3] = [plane.lateral0_mm, plane.depth0_mm, probe.transverse_offset_mm]
    return T


def base_from_image(plane: ImagePlane, rotation_rad: float, translation_mm: float,
                    probe: ProbeGeometry = ProbeGeometry(), errors: ProbeErrorsLike = None) -> np.ndarray:
    """The image-to-base transform (4, 4) at probe joints (α, s) of the probe model ``errors``."""
    R, o = probe_frame(rotation_rad, translation_mm, probe, errors)
    P = np.eye(4)
    P[:3, :3], P[:3, 3] = R, o
    return P @ probe_from_image(plane, probe)


def project_to_plane(points_mm, plane: ImagePlane, rotation_rad: float, translation_mm: float,
                     probe: ProbeGeometry = ProbeGeometry(), errors: ProbeErrorsLike = None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Base-frame points (..., 3) to (rows, cols) fractional pixels and their distance off the plane, mm."""
    T = np.linalg.inv(base_from_image(plane, rotation_rad, translation_mm, probe, errors))
    p = np.asarray(points_mm, float)
    q = p @ T[:3, :3].T + T[:3, 3]
    return q[..., 1] / plane.pixel_mm, q[..., 0] / plane.pixel_mm, q[..., 2]


def image_to_base(xy_mm, plane: ImagePlane, rotation_rad: float, translation_mm: float,
                  probe: ProbeGeometry = ProbeGeometry(), errors: ProbeErrorsLike = None) -> np.ndarray:
    """Image points (x, y) mm = (column·S, row·S), shape (..., 2), to the base frame (..., 3) mm."""
    xy = np.asarray(xy_mm, float)
    T = base_from_image(plane, rotation_rad, translation_mm, probe, errors)
    return xy[..., 0:1] * T[:3, 0] + xy[..., 1:2] * T[:3, 1] + T[:3, 3]

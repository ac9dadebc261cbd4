"""TRUS frames of a scene: a needle's shaft and a target seen through one plane of the biplane probe.

The probe's pose is where the probe truly is (the twin passes its true probe errors);
the frame is what that plane shows: :func:`~trusbot.imaging.bmode.simulate_bmode` of
the shaft's points projected into the plane, with their distances off it, and a target
drawn as a small hypoechoic lesion where it lies within the elevational beam.
"""

from __future__ import annotations

import numpy as np

from ..kinematics.probe import ProbeErrorsLike
from ..params import ProbeGeometry
from ..randomness import RNGLike
from .bmode import BModeParameters, NeedleEcho, simulate_bmode
from .planes import ImagePlane, project_to_plane

__all__ = ["render_frame", "LESION_RADIUS_MM"]

#: Radius of the hypoechoic lesion drawn at a target, mm.
LESION_RADIUS_MM = 2.5


def render_frame(plane: ImagePlane, rotation_rad: float, translation_mm: float, *,
                 shaft_mm: np.ndarray | None = None, target_mm: np.ndarray | None = None,
                 probe: ProbeGeometry = ProbeGeometry(), errors: ProbeErrorsLike = None,
                 params: BModeParameters = BModeParameters(),
                 rng: RNGLike = 0) -> np.ndarray:
    """One frame (uint8, ``plane.shape``) of the plane at probe joints (α, s).

    Parameters
    ----------
    plane : ImagePlane
    rotation_rad, translation_mm : float
        Probe joints.
    shaft_mm : ndarray, shape (M, 3), optional
        The needle from the guide to the tip (base frame), points at most ~0.25 mm apart.
    target_mm : ndarray, shape (3,), optional
        A target (base frame), drawn as a lesion of :data:`LESION_RADIUS_MM`.
    probe : ProbeGeometry
    errors : ProbeErrors or array_like (9,), optional
        The probe's errors (the twin: its true ones).
    params : BModeParameters
    rng : int or numpy.random.Generator
        The speckle's randomness.
    """
    echo = None
    if shaft_mm is not None and len(shaft_mm):
        rows, cols, off = project_to_plane(np.asarray(shaft_mm, float), plane, rotation_rad, translation_mm,
                                           probe, errors)
        # resample at half a pixel of 3-D length (in the image and off it), each point standing for that
        # length: a shaft along the plane makes a line, one across it a spot of its length in the beam
        seg = np.sqrt(np.diff(rows) ** 2 + np.diff(cols) ** 2 + (np.diff(off) / plane.pixel_mm) ** 2)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        if s[-1] > 0:
            grid = np.linspace(0.0, s[-1], max(int(np.ceil(2.0 * s[-1])) + 1, 2))
            rows, cols, off = (np.interp(grid, s, rows), np.interp(grid, s, cols), np.interp(grid, s, off))
            length = np.full(len(grid), grid[1] - grid[0])
        else:
            length = np.ones(len(rows))
        echo = NeedleEcho(rows, cols, off, length)
    amp = None
    if target_mm is not None:
        r, c, off = project_to_plane(np.asarray(target_mm, float).reshape(1, 3), plane, rotation_rad,
                                     translation_mm, probe, errors)
        radius2 = LESION_RADIUS_MM ** 2 - float(off[0]) ** 2
        if radius2 > 0:
            rr, cc = np.ogrid[: plane.rows, : plane.cols]
            d2 = ((rr - r[0]) ** 2 + (cc - c[0]) ** 2) * plane.pixel_mm ** 2
            amp = np.where(d2 < radius2, 0.35, 1.0).astype(np.float32)
    return simulate_bmode(plane.shape, plane.pixel_mm, depth0_mm=plane.depth0_mm, echogenicity=amp,
                          needle=echo, params=params, rng=rng)

"""TRUS imaging: B-mode frames of the biplane probe's planes, frame files, and needle detection.

:mod:`.bmode` (the convolution model), :mod:`.planes` (the planes' pixel grids and their maps
to the probe and base frames), :mod:`.render` (a scene through one plane), :mod:`.files`
(PNG and NRRD with the pixel size), :mod:`.detect` (the needle's shaft and tip).
"""

from .bmode import BModeParameters, NeedleEcho, simulate_bmode
from .detect import NeedleDetection, detect_needle
from .planes import SAGITTAL, TRANSVERSE, ImagePlane, base_from_image, image_to_base, probe_from_image, project_to_plane
from .render import render_frame

__all__ = ["BModeParameters", "NeedleEcho", "simulate_bmode", "NeedleDetection", "detect_needle", "ImagePlane",
           "SAGITTAL", "TRANSVERSE", "base_from_image", "image_to_base", "probe_from_image", "project_to_plane",
           "render_frame"]

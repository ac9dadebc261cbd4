"""The twin's TRUS frames as an OpenIGTLink IMAGE stream, as PLUS Server streams a real probe.

:class:`ImageStream` listens on loopback; to each client it sends, ``rate_hz`` times a
second, one IMAGE message per plane (``Image_Sagittal``, ``Image_Transverse``): the frame
(uint8, one slice, i along its columns and j along its rows) with its ijk-to-probe
matrix — the pixel size times the image-to-probe transform of
:func:`~trusbot.imaging.planes.probe_from_image` — so a receiver with the probe's pose
(the robot's calibrated model) puts it in the base frame. The frames are
:func:`~trusbot.imaging.render.render_frame` of the twin at its true probe pose, its
needle straight from the guide to the true tip (the sim has no tissue; the bent needle is
:mod:`trusbot.twin.tissue`'s, used by the closed loop), without the target.
"""

from __future__ import annotations

from contextlib import nullcontext
from typing import TYPE_CHECKING

import numpy as np

from ..errors import ConfigError
from ..igtl.messages import image_message, pack
from ..imaging.bmode import BModeParameters
from ..imaging.planes import SAGITTAL, TRANSVERSE, ImagePlane, probe_from_image
from ..imaging.render import render_frame
from ..kinematics.needle import needle_tip
from ..randomness import RNGLike, as_generator
from ..twin.robot import VirtualRobot
from .loopback import LoopbackStream

if TYPE_CHECKING:
    import pyigtl

__all__ = ["ImageStream", "image_messages", "DEVICES"]

#: Device name of each plane's IMAGE messages.
DEVICES = {"sagittal": "Image_Sagittal", "transverse": "Image_Transverse"}


def image_messages(robot: VirtualRobot, planes: tuple[ImagePlane, ...] = (SAGITTAL, TRANSVERSE), *,
                   params: BModeParameters = BModeParameters(),
                   rng: RNGLike = 0) -> list[pyigtl.ImageMessage]:
    """One IMAGE message per plane of the twin as it is now."""
    q = robot.read_joints()
    t1, t2 = robot.true_end_points()
    shaft = None
    if q[7] > 0:
        start = needle_tip(t1, t2, 0.0, q[6], robot.true_calibration.needle)
        tip = robot.true_needle_tip()
        shaft = start + (tip - start) * np.linspace(0.0, 1.0, max(int(q[7] / 0.25), 2))[:, None]
    out = []
    gen = as_generator(rng)
    for plane in planes:
        frame = render_frame(plane, q[0], q[1], shaft_mm=shaft, probe=robot.geometry.probe,
                             errors=robot.true_calibration.probe, params=params,
                             rng=gen)
        ijk = probe_from_image(plane, robot.geometry.probe) @ np.diag([plane.pixel_mm, plane.pixel_mm, 1.0, 1.0])
        out.append(image_message(DEVICES[plane.name], frame, ijk))
    return out


class ImageStream(LoopbackStream):
    """Serve a twin's TRUS frames as OpenIGTLink IMAGE messages.

    Parameters
    ----------
    robot : VirtualRobot
    lock : threading.Lock-like, optional
        Held while the twin is read.
    port : int
        TCP port on 127.0.0.1 (0: a free one; see :attr:`port`).
    rate_hz : float
        Frames per plane and second, in (0, 60].
    """

    def __init__(self, robot: VirtualRobot, *, lock=None, port: int = 0, rate_hz: float = 10.0) -> None:
        if not 0 < rate_hz <= 60:
            raise ConfigError(f"image rate_hz = {rate_hz} must lie in (0, 60]")
        super().__init__(port=port, rate_hz=rate_hz, name="igtl-image", send_timeout_s=2.0)
        self.robot = robot
        self.lock = lock if lock is not None else nullcontext()
        self._rng = np.random.default_rng(1)

    def _payload(self) -> bytes:
        with self.lock:
            messages = image_messages(self.robot, rng=self._rng)
        return b"".join(pack(m) for m in messages)

"""Deprecated alias of :mod:`trusbot.drivers.robot_driver`, the driver interface (kept for one release).

Import ``RobotDriver``, ``MotionBounds`` and ``AXIS_SPEEDS`` from :mod:`trusbot.drivers.robot_driver`;
importing this module warns (:class:`DeprecationWarning`).
"""

import warnings

from .drivers.robot_driver import AXIS_SPEEDS, MotionBounds, RobotDriver

__all__ = ["RobotDriver", "MotionBounds", "AXIS_SPEEDS"]

warnings.warn("trusbot.driver is deprecated and goes in the next release: import trusbot.drivers.robot_driver",
              DeprecationWarning, stacklevel=2)

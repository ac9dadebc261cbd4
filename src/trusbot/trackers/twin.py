"""The twin's tracker in process, as a :class:`~trusbot.trackers.Tracker`: readings of the
twin's true marker positions (``--tracker twin``).

The twin (:class:`~trusbot.twin.robot.VirtualRobot`) is seen through :class:`MarkedRobot`,
what a simulated robot must tell of its markers' true places and its tracker.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from ..errors import ConfigError, TrackerError
from ..kinematics.assembly import needle_axis
from ..params import RobotGeometry
from .optical import OpticalTracker

__all__ = ["MarkedRobot", "TwinTracker", "true_tool_points"]


class MarkedRobot(Protocol):
    """A simulated robot whose markers' true places are known (the twin)."""

    tracker: OpticalTracker

    @property
    def geometry(self) -> RobotGeometry:
        """The designed robot."""
        ...

    def true_end_points(self) -> tuple[np.ndarray, np.ndarray]:
        """The true T1 and T2, base frame, mm (3,) each."""
        ...

    def true_stage_point(self, stage: str) -> np.ndarray:
        """The true end point of stage ``stage`` in its frame, mm (2,)."""
        ...


def true_tool_points(robot: MarkedRobot) -> dict[str, np.ndarray]:
    """Where the four tool markers really are (see :mod:`trusbot.trackers`), mm (3,) each."""
    t1, t2 = robot.true_end_points()
    tip = t2 + needle_axis(t1, t2) * robot.geometry.needle.tip_distance_mm
    return {"top": np.append(robot.true_stage_point("top"), 0.0),
            "bottom": np.append(robot.true_stage_point("bottom"), 0.0), "ins": t2, "tip": tip}


class TwinTracker:
    """Readings of the twin's markers by its :class:`~trusbot.trackers.optical.OpticalTracker`.

    Each sample is an independent reading (the tracker's noise), expressed in the
    tool's frame through the tracker's known registration.
    """

    def __init__(self, robot: MarkedRobot) -> None:
        self.robot = robot
        self.hidden: set[str] = set()

    def sample(self, tool: str, n: int, *, timeout_s: float = 1.0) -> np.ndarray:
        points = true_tool_points(self.robot)
        if tool not in points:
            raise ConfigError(f"unknown tool {tool!r}: one of {', '.join(points)}")
        if tool in self.hidden:
            raise TrackerError(f"tool {tool!r} is out of the tracker's view: no reading")
        return self.robot.tracker.measure_in_base(np.tile(points[tool], (int(n), 1)))

    def close(self) -> None:
        """Nothing to release."""

"""The twin's tracker in process, as a :class:`~trusbot.trackers.Tracker`: readings of the
twin's true marker positions (``--tracker twin``)."""

from __future__ import annotations

import numpy as np

from ..errors import ConfigError, TrackerError
from ..kinematics.assembly import needle_axis
from ..twin.robot import VirtualRobot

__all__ = ["TwinTracker", "true_tool_points"]


def true_tool_points(robot: VirtualRobot) -> dict[str, np.ndarray]:
    """Where the four tool markers really are (see :mod:`trusbot.trackers`), mm (3,) each."""
    t1, t2 = robot.true_end_points()
    tip = t2 + needle_axis(t1, t2) * robot.geometry.needle.tip_distance_mm
    return {"top": np.append(robot.true_stage_point("top"), 0.0),
            "bottom": np.append(robot.true_stage_point("bottom"), 0.0), "ins": t2, "tip": tip}


class TwinTracker:
    """Readings of the twin's markers by its :class:`~trusbot.twin.tracker.OpticalTracker`.

    Each sample is an independent reading (the tracker's noise), expressed in the
    tool's frame through the tracker's known registration.
    """

    def __init__(self, robot: VirtualRobot) -> None:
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

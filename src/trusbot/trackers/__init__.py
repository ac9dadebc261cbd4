"""Trackers: an OpenIGTLink stream (as PLUS Server sends it, :mod:`.igtl`), the twin's tracker in
process (:mod:`.twin`) and the optical tracker model it reads through (:mod:`.optical`); a
tracker's registration file (:mod:`.registration`).

A tracker gives readings of *tools* by role:

- ``top``, ``bottom``: the marker on a stage's end, in that stage's frame (mm; z ≈ 0);
- ``ins``: the marker at the needle guide's lower end T2, in the robot base frame (mm);
- ``tip``: the marker on the needle, ``tip_distance_mm`` beyond T2, base frame (mm).

:meth:`Tracker.sample` returns only fresh, valid readings: a tool out of view (no new
reading in time, or one flagged invalid) raises :class:`~trusbot.errors.TrackerError`
and is never returned as a measurement.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["Tracker", "TOOLS"]

#: The tool roles a collection asks for.
TOOLS = ("top", "bottom", "ins", "tip")


@runtime_checkable
class Tracker(Protocol):
    """What ``collect`` needs of a tracker."""

    def sample(self, tool: str, n: int, *, timeout_s: float = 1.0) -> np.ndarray:
        """``n`` readings of ``tool`` taken after this call began, shape (n, 3), mm.

        Raises :class:`~trusbot.errors.TrackerError` when fewer than ``n`` fresh, valid
        readings arrive within ``timeout_s``.
        """

    def close(self) -> None:
        """Release the stream."""

"""The twin's clocks: simulated time that passes on request, or with the wall clock.

The twin owns its time (a controller only polls the driver). Tests and experiments
use :class:`SimulatedClock`, whose time passes only through :meth:`~SimulatedClock.advance`,
so they run as fast as the machine allows and are repeatable; ``trusbot serve``
(and a PLC simulator) use :class:`WallClock`, whose simulated time is the wall
time since start multiplied by ``speed``.

>>> clock = SimulatedClock()
>>> clock.advance(2.5); clock.now()
2.5
"""

from __future__ import annotations

import math
import threading
import time
from typing import Protocol

from ..errors import ConfigError

__all__ = ["Clock", "SimulatedClock", "WallClock"]


class Clock(Protocol):
    """Simulated seconds for the twin."""

    #: Whether time passes only through :meth:`advance` (False: it passes by itself).
    manual: bool

    def now(self) -> float:
        """Simulated time, s."""

    def advance(self, dt_s: float) -> None:
        """Let ``dt_s`` simulated seconds pass (only a manual clock can)."""

    def sleep(self, dt_s: float) -> None:
        """Block until ``dt_s`` simulated seconds have passed."""


class SimulatedClock:
    """A clock that stands still until :meth:`advance` is called (tests, experiments)."""

    manual = True

    def __init__(self, start_s: float = 0.0) -> None:
        self._t = float(start_s)

    def now(self) -> float:
        return self._t

    def advance(self, dt_s: float) -> None:
        self._t += max(0.0, float(dt_s))

    def sleep(self, dt_s: float) -> None:
        """Nothing else runs on a manual clock: sleeping is advancing."""
        self.advance(dt_s)


class WallClock:
    """Simulated time = wall time since start × ``speed`` (``serve``, a PLC simulator).

    Parameters
    ----------
    speed : float
        Simulated seconds per wall second (> 0). It may be changed while running;
        the simulated time stays continuous.
    """

    manual = False

    def __init__(self, speed: float = 1.0) -> None:
        self._lock = threading.Lock()
        self._speed = self._checked(speed)
        self._base_s = 0.0
        self._t0 = time.monotonic()

    @staticmethod
    def _checked(speed: float) -> float:
        speed = float(speed)
        if not (math.isfinite(speed) and speed > 0):
            raise ConfigError(f"clock speed {speed} must be a positive number (simulated s per wall s)")
        return speed

    @property
    def speed(self) -> float:
        return self._speed

    @speed.setter
    def speed(self, value: float) -> None:
        value = self._checked(value)
        with self._lock:
            now = time.monotonic()
            self._base_s += (now - self._t0) * self._speed
            self._t0, self._speed = now, value

    def now(self) -> float:
        with self._lock:
            return self._base_s + (time.monotonic() - self._t0) * self._speed

    def advance(self, dt_s: float) -> None:
        raise ConfigError("the twin runs on the wall clock: time passes by itself, it cannot be advanced")

    def sleep(self, dt_s: float) -> None:
        time.sleep(max(0.0, float(dt_s)) / self._speed)

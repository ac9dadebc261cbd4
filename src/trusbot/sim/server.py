"""``trusbot sim``: one twin behind the real protocols — its robot as the TwinCAT PLC over ADS,
its tracker as an OpenIGTLink stream — with faults injected on a schedule or on request."""

from __future__ import annotations

import re
import threading
from dataclasses import dataclass

from ..errors import ConfigError
from ..twin.robot import VirtualRobot
from .plc import FAULTS, SimulatedPlc
from .tracker_stream import TrackerStream

__all__ = ["SimServer", "Injection", "parse_injection", "ALL_FAULTS"]

#: What :meth:`SimServer.inject` knows: the PLC's faults and the tracker's.
ALL_FAULTS = (*FAULTS, "out_of_view", "invalid_reading", "in_view")


@dataclass(frozen=True)
class Injection:
    """A fault at ``at_s`` seconds after start; ``arg`` is an axis (1..8), a tool, or seconds."""

    fault: str
    at_s: float = 0.0
    arg: str | None = None


def parse_injection(text: str) -> Injection:
    """``FAULT[@SECONDS][:ARG]``, e.g. ``drive_fault@10:3``, ``out_of_view@5:top``, ``link_drop:2``.

    >>> parse_injection("drive_fault@2.5:3")
    Injection(fault='drive_fault', at_s=2.5, arg='3')
    """
    m = re.fullmatch(r"(\w+)(?:@([0-9.]+))?(?::(\S+))?", text.strip())
    if m is None or m.group(1) not in ALL_FAULTS:
        raise ConfigError(f"--inject {text!r}: expected FAULT[@SECONDS][:ARG] with FAULT one of "
                          f"{', '.join(ALL_FAULTS)}")
    try:
        at = float(m.group(2)) if m.group(2) else 0.0
    except ValueError:
        raise ConfigError(f"--inject {text!r}: {m.group(2)!r} is not a number of seconds") from None
    return Injection(m.group(1), at, m.group(3))


class SimServer:
    """The PLC simulator and the tracker stream of one twin.

    Parameters
    ----------
    robot : VirtualRobot
        Preferably on a :class:`~trusbot.twin.clock.WallClock` (real-time motion).
    ads_port, igtl_port : int
        TCP ports on 127.0.0.1 (0: free ones).
    rate_hz : float
        Tracker messages per tool and second.
    plc_options : dict
        Passed to :class:`SimulatedPlc` (``time_scale``, ``watchdog_timeout_s`` ...).
    """

    def __init__(self, robot: VirtualRobot, *, ads_port: int = 0, igtl_port: int = 0,
                 rate_hz: float = 50.0, **plc_options) -> None:
        self.robot = robot
        self.plc = SimulatedPlc(robot, port=ads_port, **plc_options)
        self.stream = TrackerStream(robot, lock=self.plc.table.lock, port=igtl_port, rate_hz=rate_hz)
        self._timers: list[threading.Timer] = []

    @property
    def ads_url(self) -> str:
        return self.plc.url

    @property
    def igtl_url(self) -> str:
        return self.stream.url

    def start(self) -> SimServer:
        self.plc.start()
        self.stream.start()
        return self

    def close(self) -> None:
        for t in self._timers:
            t.cancel()
        self.stream.close()
        self.plc.close()

    def __enter__(self) -> SimServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def schedule(self, injection: Injection) -> None:
        """Inject ``injection`` at its time after now (at once for 0)."""
        self._check(injection)
        if injection.at_s <= 0:
            self.inject(injection.fault, injection.arg)
            return
        timer = threading.Timer(injection.at_s, self.inject, (injection.fault, injection.arg))
        timer.daemon = True
        timer.start()
        self._timers.append(timer)

    def _check(self, injection: Injection) -> None:
        f, arg = injection.fault, injection.arg
        if f in ("drive_fault", "homing_switch") and arg is not None and not (arg.isdigit() and 1 <= int(arg) <= 8):
            raise ConfigError(f"--inject {f}: the argument is an axis 1..8, not {arg!r}")
        if f in ("out_of_view", "invalid_reading", "in_view") and arg is not None and arg not in self.stream.devices:
            raise ConfigError(f"--inject {f}: the argument is a tool ({', '.join(self.stream.devices)}), not {arg!r}")
        if f == "link_drop" and arg is not None:
            try:
                float(arg)
            except ValueError:
                raise ConfigError(f"--inject link_drop: the argument is seconds, not {arg!r}") from None

    def inject(self, fault: str, arg: str | None = None) -> None:
        """Inject ``fault`` now (see :data:`ALL_FAULTS`; ``arg`` as in :class:`Injection`)."""
        self._check(Injection(fault, 0.0, arg))
        if fault in ("out_of_view", "invalid_reading"):
            for tool in [arg] if arg else list(self.stream.devices):
                self.stream.hide(tool, flag_invalid=fault == "invalid_reading")
        elif fault == "in_view":
            self.stream.show(arg)
        elif fault == "link_drop":
            self.plc.inject("link_drop", refuse_s=float(arg) if arg else 0.5)
        else:
            self.plc.inject(fault, axis=int(arg) if arg else 3)

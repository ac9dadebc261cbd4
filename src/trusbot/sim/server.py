"""``trusbot sim``: one twin behind the real protocols — its robot as the TwinCAT PLC over ADS,
its tracker as an OpenIGTLink stream — with faults injected on a schedule or on request.

The faults (:data:`ALL_FAULTS`, ``--inject FAULT[@SECONDS][:ARG]``; SECONDS after start,
default at once):

=========================  ==================================================================
``drive_fault[:AXIS]``     a drive faults half-way through the next move or homing (AXIS 1..8,
                           default 3); latched: reset and home
``homing_switch[:AXIS]``   that axis' switch never trips at the next homing
``plc_watchdog_stale``     the PLC's watchdog counter stops (a hung PLC task)
``link_drop[:REFUSE_S]``   every ADS link closes, new ones refused for REFUSE_S s (default 0.5);
                           ``link_drop@S:REFUSE_S`` lands during a move when S falls in one
``panel_stop[:N]``         the machine's own stop button, half-way through the N-th move after
                           homing (default 1): the command ends in error 11 STOPPED
``hmi_stop[:N]``           a STOP written by a second ADS client, same timing
``done_early[:N]``         the PLC says done (bDone, not busy, not moving) half-way through the
                           N-th move while its axes go on
``moving_flag_late[:MS]``  bMoving comes MS ms after each MOVE/HOME is acknowledged (default 40)
``encoder_nan[:AXIS]``     ADS clients read NaN for that axis (a JOINT_NAMES name or 1..8,
                           default needle_insertion_mm) until the next RESET; also
                           ``encoder_inf``, ``encoder_negative`` (-abs(true) - 1), ``encoder_frozen``
                           (the value when injected)
``ack_never``              the next MOVE or HOME runs but is never acknowledged (nAckId stays)
``done_never[:DURATION]``  the next MOVE or HOME never reports bDone (stays busy); DURATION
                           ``nan``, ``huge`` (1e12 s) or ``negative`` (-5 s) as fExpectedDurationS
``out_of_view[:TOOL]``     the tracker loses a tool (default all); ``invalid_reading`` flags it
                           invalid; ``in_view`` brings it back
=========================  ==================================================================

The lying faults act below the PLC program (:mod:`trusbot.sim.injection`), so any PLC
program behind the device gets them; the PLC's own interlocks still see the truth.
"""

from __future__ import annotations

import math
import re
import threading
from dataclasses import dataclass

from ..errors import ConfigError
from ..twin.robot import VirtualRobot
from .injection import DONE_NEVER_DURATIONS, parse_axis
from .plc import FAULTS, SimulatedPlc
from .tracker_stream import TrackerStream

__all__ = ["SimServer", "Injection", "parse_injection", "ALL_FAULTS", "PLCS", "make_plc"]

#: The PLC programs the twin can run behind its ADS device.
PLCS = ("python", "st")


def make_plc(kind: str, robot: VirtualRobot, **options) -> SimulatedPlc:
    """The PLC ``kind`` (one of :data:`PLCS`) on ``robot``; ``options`` as :class:`SimulatedPlc`'s."""
    if kind == "python":
        return SimulatedPlc(robot, **options)
    if kind == "st":
        from .st_plc import StPlc
        return StPlc(robot, **options)
    raise ConfigError(f"unknown PLC {kind!r}: one of {', '.join(PLCS)}")

#: What :meth:`SimServer.inject` knows: the PLC's faults, those below it, and the tracker's.
ALL_FAULTS = (*FAULTS, "out_of_view", "invalid_reading", "in_view")
_TRACKER_FAULTS = ("out_of_view", "invalid_reading", "in_view")
#: The longest delay or refusal an injection may ask for, s (a typo of 1e9 is refused).
MAX_INJECTION_S = 3600.0


def _number(text: str, low: float, high: float, what: str, spec: str) -> float:
    """A plain decimal number in (low, high] (no '1_000', 'nan', 'inf', exponents)."""
    if not re.fullmatch(r"[0-9]+(\.[0-9]*)?|\.[0-9]+", text):
        raise ConfigError(f"--inject {spec!r}: {what} {text!r} is not a plain number")
    value = float(text)
    if not (math.isfinite(value) and low < value <= high):
        raise ConfigError(f"--inject {spec!r}: {what} {value:g} is outside ({low:g}, {high:g}]")
    return value


def _check_arg(fault: str, arg: str | None, spec: str) -> None:
    """Refuse an argument ``fault`` does not take, or one of the wrong kind."""
    if arg is None or fault in _TRACKER_FAULTS:
        return
    if fault in ("drive_fault", "homing_switch"):
        if not (re.fullmatch(r"[1-8]", arg)):
            raise ConfigError(f"--inject {spec!r}: the argument of {fault} is an axis 1..8, not {arg!r}")
    elif fault.startswith("encoder_"):
        try:
            parse_axis(arg)
        except ConfigError as exc:
            raise ConfigError(f"--inject {spec!r}: {exc}") from None
    elif fault == "link_drop":
        _number(arg, 0.0, MAX_INJECTION_S, "the refusal (seconds)", spec)
    elif fault == "moving_flag_late":
        _number(arg, 0.0, 1000.0 * MAX_INJECTION_S, "the delay (milliseconds)", spec)
    elif fault in ("panel_stop", "hmi_stop", "done_early"):
        if not re.fullmatch(r"[1-9][0-9]{0,5}", arg):
            raise ConfigError(f"--inject {spec!r}: the argument of {fault} is a move number N >= 1, not {arg!r}")
    elif fault == "done_never":
        if arg not in DONE_NEVER_DURATIONS:
            raise ConfigError(f"--inject {spec!r}: the duration of done_never is one of "
                              f"{', '.join(DONE_NEVER_DURATIONS)}, not {arg!r}")
    else:
        raise ConfigError(f"--inject {spec!r}: {fault} takes no argument")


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
    m = re.fullmatch(r"(\w+)(?:@([^:]*))?(?::(.*))?", text.strip())
    if m is None or m.group(1) not in ALL_FAULTS:
        raise ConfigError(f"--inject {text!r}: expected FAULT[@SECONDS][:ARG] with FAULT one of "
                          f"{', '.join(ALL_FAULTS)}")
    at = 0.0
    if m.group(2) is not None:
        at = _number(m.group(2), -1.0, MAX_INJECTION_S, "the time (seconds)", text)  # >= 0: no sign
    _check_arg(m.group(1), m.group(3), text)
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
    plc : str
        ``"python"``: the Python PLC (:class:`SimulatedPlc`); ``"st"``: the PLC program of
        ``plc/`` itself, in Structured Text (:class:`~trusbot.sim.st_plc.StPlc`).
    plc_options : dict
        Passed to the PLC (``time_scale``, ``watchdog_timeout_s`` ...).
    """

    def __init__(self, robot: VirtualRobot, *, ads_port: int = 0, igtl_port: int = 0,
                 rate_hz: float = 50.0, plc: str = "python", **plc_options) -> None:
        self.robot = robot
        self.plc = make_plc(plc, robot, port=ads_port, **plc_options)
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
        if f not in ALL_FAULTS:
            raise ConfigError(f"unknown fault {f!r}: one of {', '.join(ALL_FAULTS)}")
        spec = f if arg is None else f"{f}:{arg}"
        _check_arg(f, arg, spec)
        if f in _TRACKER_FAULTS and arg is not None and arg not in self.stream.devices:
            raise ConfigError(f"--inject {f}: the argument is a tool ({', '.join(self.stream.devices)}), not {arg!r}")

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
        elif fault in ("drive_fault", "homing_switch", "plc_watchdog_stale"):
            self.plc.inject(fault, axis=int(arg) if arg else 3)
        else:
            self.plc.inject(fault, arg=arg)

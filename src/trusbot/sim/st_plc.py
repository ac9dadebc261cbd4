"""The robot's PLC program itself (``plc/``, Structured Text) run on the twin, served over ADS.

:class:`StPlc` is :class:`~trusbot.sim.plc.SimulatedPlc`'s ADS device and task with another
cycle: each cycle copies the variables trusbot writes from the ADS symbol table into
``GVL_Trusbot``, runs the ST program's ``MAIN`` (:class:`trusbot.st.runtime.StProgram`) against
the twin's drives as NC axes (:class:`trusbot.sim.nc_axes.TwinNc`), and copies the variables
the PLC writes back. Nothing of the interface's behaviour is Python here: handshake,
interlocks, limits, homing order, watchdogs and e-stop latching are the ST program's.

Faults: ``drive_fault`` arms the NC axis's drive (half-way through the next move),
``homing_switch`` breaks the twin's switch, ``link_drop`` drops the ADS links, and
``plc_watchdog_stale`` hangs the task (no cycle runs, so ``nWatchdogPlc`` stands still).
A failure inside the program (an index out of bounds ...) stops the task, as TwinCAT's
exception does: :attr:`StPlc.failure` says where.
"""

from __future__ import annotations

import sys
import time

from ..drivers.plc_interface import AXES, VARIABLES
from ..errors import ConfigError, PlcRuntimeError
from ..st.library import StArray
from ..st.runtime import StProgram
from ..twin.robot import VirtualRobot
from .nc_axes import TwinNc
from .plc import SimulatedPlc

__all__ = ["StPlc", "ST_FAULTS"]

#: Faults :meth:`StPlc.inject` knows.
ST_FAULTS = ("drive_fault", "link_drop", "plc_watchdog_stale", "homing_switch")

_IN = [(v.symbol, "v_" + v.short.lower(), v.plc_type) for v in VARIABLES if v.writer == "trusbot"]
_OUT = [(v.symbol, "v_" + v.short.lower(), v.plc_type) for v in VARIABLES if v.writer == "plc"]


class StPlc(SimulatedPlc):
    """The ST program of ``plc/`` as the twin's PLC (same parameters as :class:`SimulatedPlc`)."""

    def __init__(self, robot: VirtualRobot, **options) -> None:
        super().__init__(robot, **options)
        self._clock_ms = time.monotonic() * 1000.0
        self.program = StProgram(lambda: self._clock_ms)
        self.gvl = self.program.gvl("GVL_Trusbot")
        self.nc = TwinNc(robot, self.table.lock)
        for ref, axis in zip(self.program.axis_refs(), self.nc.axes):
            ref.link(axis)
        self._hung = False
        self.failure: str | None = None
        self.cycle_time_s = 0.0  # the last cycle's computing time, s
        with self.table.lock:
            self._copy_out()

    # ------------------------------------------------------------------ fault injection
    def inject(self, fault: str, *, axis: int = 3, refuse_s: float = 0.5) -> None:
        """Inject a fault (one of :data:`ST_FAULTS`), as :meth:`SimulatedPlc.inject` describes."""
        if fault not in ST_FAULTS:
            raise ConfigError(f"unknown fault {fault!r} for the ST PLC: one of {', '.join(ST_FAULTS)}")
        if not 1 <= axis <= AXES:
            raise ConfigError(f"axis {axis} is not in 1..{AXES}")
        if fault == "link_drop":
            self.device.drop_links(refuse_s)
        elif fault == "homing_switch":
            self.robot.break_switch(axis - 1)
        elif fault == "drive_fault":
            self.nc.arm_drive_fault(axis - 1)
        else:
            self._hung = True

    def clear_faults(self) -> None:
        self.nc.disarm()
        self._hung = False
        self.robot.repair_switches()

    def pending_faults(self) -> set[str]:
        return {"drive_fault"} if self.nc.drive_fault_armed else set()

    def home_at_once(self) -> None:
        raise ConfigError("the ST PLC homes through its program only: send HOME (the driver's home())")

    # ------------------------------------------------------------------ the PLC task
    def _cycle(self, now: float, dt: float) -> None:
        if self.robot.clock.manual:
            self.robot.advance(dt * self.time_scale)
        if self._hung or self.failure is not None:
            return
        started = time.perf_counter()
        self._clock_ms = now * 1000.0
        self._copy_in()
        self.nc.update()
        for ref in self.program.axis_refs():
            ref.refresh()
        try:
            self.program.cycle()
        except PlcRuntimeError as exc:
            self.failure = str(exc)
            self.robot.stop()
            print(f"trusbot sim: the PLC program stopped: {exc}", file=sys.stderr, flush=True)
            return
        self.nc.commit()
        self._copy_out()
        self.cycle_time_s = time.perf_counter() - started

    def _copy_in(self) -> None:
        g, t = self.gvl, self.table
        g.v_fwatchdogtimeouts = float(self.watchdog_timeout_s)
        for symbol, attr, plc_type in _IN:
            value = t.get(symbol)
            current = getattr(g, attr)
            if isinstance(current, StArray):
                current.data[:] = [float(x) for x in value]
            elif plc_type == "BOOL":
                setattr(g, attr, bool(value))
            else:
                setattr(g, attr, int(value))

    def _copy_out(self) -> None:
        g, t = self.gvl, self.table
        for symbol, attr, _ in _OUT:
            value = getattr(g, attr)
            t.set(symbol, list(value.data) if isinstance(value, StArray) else value)

    @property
    def state(self) -> int:
        """MAIN's state (0 idle, 1 move, 10..16 homing, 20 stop, 30 reset): for tests and traces."""
        return int(self.program.namespace["p_main"].v_nstate)



"""The robot's PLC program itself (``plc/``, Structured Text) run on the twin, served over ADS.

:class:`StPlc` is :class:`~trusbot.sim.plc.SimulatedPlc`'s ADS device and task with another
cycle: each cycle copies the variables trusbot writes from the ADS symbol table into
``GVL_Trusbot``, runs the ST program's ``MAIN`` (:class:`trusbot.st.runtime.StProgram`) against
the twin's drives as NC axes (:class:`trusbot.sim.nc_axes.TwinNc`), and copies the variables
the PLC writes back. Nothing of the interface's behaviour is Python here: handshake,
interlocks, limits, homing order, watchdogs and e-stop latching are the ST program's.

Faults: ``drive_fault`` arms the NC axis's drive (half-way through the next motion segment,
a move's or a homing's), ``homing_switch`` breaks the twin's switch, ``link_drop`` drops the
ADS links, ``plc_watchdog_stale`` makes the published ``nWatchdogPlc`` stand still (as the
Python PLC's: the rest of the program runs on); the faults below any PLC program
(:data:`trusbot.sim.injection.INJECTED_FAULTS`: the panel's stop, an HMI's STOP, lying
encoders and flags) go to the same
:class:`~trusbot.sim.injection.FaultInjector` as the Python PLC's. The panel's stop reaches
the program as its input ``GVL_Io.bPanelStop`` (the twin's :meth:`take_panel_stop`).
A failure inside the program (an index out of bounds ...) stops the task, as TwinCAT's
exception does: :attr:`StPlc.failure` says where.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from ..drivers.plc_interface import VARIABLES, Command, name
from ..errors import ConfigError, HardwareFault, PlcRuntimeError
from ..st.library import StArray
from ..st.runtime import StProgram
from ..st.source import PLC_DIR
from ..kinematics.robot import joint_limits
from ..params import JOINT_NAMES
from ..safety import INSERTED_TOLERANCE_MM, RETRACTED_BELOW_MM
from ..twin.robot import VirtualRobot
from .nc_axes import ERR_HOMING_SWITCH, ERR_JAM, TwinNc
from .plc import SimulatedPlc

__all__ = ["StPlc", "config_mismatches"]


_IN = [(v.symbol, "v_" + v.short.lower(), v.plc_type) for v in VARIABLES if v.writer == "trusbot"]
_OUT = [(v.symbol, "v_" + v.short.lower(), v.plc_type) for v in VARIABLES if v.writer == "plc"]


class StPlc(SimulatedPlc):
    """The ST program of ``plc/`` as the twin's PLC.

    Parameters
    ----------
    robot : VirtualRobot
    plc_dir : path
        The program's sources (default: the repository's ``plc/``; a test runs a changed copy).
    options
        As :class:`SimulatedPlc`'s (``time_scale``, ``cycle_s``, ``watchdog_timeout_s`` ...).
    """

    def __init__(self, robot: VirtualRobot, *, plc_dir: Path | str = PLC_DIR, **options) -> None:
        super().__init__(robot, **options)
        self._clock_ms = time.monotonic() * 1000.0
        try:
            self.program = StProgram(lambda: self._clock_ms, plc_dir)
            mismatch = config_mismatches(self.program, robot)
            if mismatch:
                raise ConfigError("the ST PLC's GVL_Config does not hold this robot's numbers "
                                  "(plc/GVL_Config.TcGVL): " + "; ".join(mismatch))
        except Exception:
            self.device.server.close()  # the device listened already: do not leave its port open
            raise
        self.gvl = self.program.gvl("GVL_Trusbot")
        self.io = self.program.gvl("GVL_Io")
        self.nc = TwinNc(robot, self.table.lock)
        for ref, axis in zip(self.program.axis_refs(), self.nc.axes):
            ref.link(axis)
        self._hung = False
        self._frozen_watchdog = 0
        self.failure: str | None = None
        self.cycle_time_s = 0.0  # the last cycle's computing time, s
        with self.table.lock:
            self._copy_out()

    # ------------------------------------------------------------------ fault injection
    def _arm(self, fault: str, axis: int) -> None:
        """``drive_fault``: the NC axis's drive; ``plc_watchdog_stale``: the published counter stands still."""
        if fault == "drive_fault":
            self.nc.arm_drive_fault(axis - 1)
            return
        with self.table.lock:
            self._hung = True
            self._frozen_watchdog = int(self.gvl.v_nwatchdogplc)

    def clear_faults(self) -> None:
        self.nc.disarm()
        self._hung = False
        self.robot.repair_switches()
        self.injector.clear()

    def pending_faults(self) -> set[str]:
        return {"drive_fault"} if self.nc.drive_fault_armed else set()

    def home_at_once(self, timeout_s: float = 30.0) -> None:
        """Home through the program's own HOME command, as a service HMI would (a test or demo
        that starts homed); a twin on the manual clock runs it 1000× faster than ``time_scale``.

        Raises
        ------
        HardwareFault
            The program refused HOME or homing failed (its error text).
        """
        t = self.table
        with t.lock:
            cmd_id = max(t.get(name("nCmdId")), t.get(name("nAckId"))) % 0xFFFFFFFF + 1
            t.set(name("nAxisMask"), 0xFF)
            t.set(name("nCmdWord"), int(Command.HOME))
            t.set(name("nCmdId"), cmd_id)
        scale, manual = self.time_scale, self.robot.clock.manual
        if manual:
            self.time_scale = scale * 1000.0
        deadline = time.monotonic() + timeout_s
        try:
            while True:
                with t.lock:
                    if t.get(name("nAckId")) == cmd_id and not t.get(name("bBusy")):
                        if t.get(name("bError")) or not t.get(name("bDone")):
                            raise HardwareFault(f"the ST PLC did not home: {t.get(name('sErrorText'))}")
                        return
                if time.monotonic() > deadline:
                    raise HardwareFault(f"the ST PLC did not home within {timeout_s:g} s")
                time.sleep(0.002)
        finally:
            self.time_scale = scale

    # ------------------------------------------------------------------ the PLC task
    def _strike_s(self) -> float | None:
        return self.nc.strike_s()

    def _cycle(self, now: float, dt: float) -> None:
        if self.robot.clock.manual:
            self._advance_twin(dt)
        if self.failure is not None:
            return
        started = time.perf_counter()
        # the task's clock (its timers read it): a gap in which this simulator itself did not run
        # (a loaded machine starved it) counts as one cycle, as for the Python PLC: trusbot's writes
        # of that time waited in the device's queue, and their silence is not trusbot's
        self._clock_ms += 1000.0 * (dt if dt <= 0.25 * self.watchdog_timeout_s else self.cycle_s)
        try:
            self._copy_in()
            self.io.v_bpanelstop = self.robot.take_panel_stop()
            self.nc.update()
            for ref in self.program.axis_refs():
                ref.refresh()
            self.program.cycle()
            self.nc.commit()
        except Exception as exc:  # the program's failure (PlcRuntimeError) or the runtime's: the task stops
            self.failure = str(exc) if isinstance(exc, PlcRuntimeError) else \
                f"the ST runtime failed: {type(exc).__name__}: {exc}"
            self.robot.stop()
            print(f"trusbot sim: the PLC program stopped: {self.failure}", file=sys.stderr, flush=True)
            return
        self._copy_out()
        if self._hung:
            self.table.set(name("nWatchdogPlc"), self._frozen_watchdog)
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

    def _publish(self) -> None:
        """Before the device answers: one cycle, so that the first reader sees the program's values."""
        self._cycle(time.monotonic(), 0.0)

    @property
    def state(self) -> int:
        """MAIN's state (0 idle, 1 move, 10..16 homing, 20 stop, 30 reset): for tests and traces."""
        return int(self.program.namespace["p_main"].v_nstate)




def config_mismatches(program: StProgram, robot: VirtualRobot) -> list[str]:
    """Where ``GVL_Config`` of the program differs from ``robot``'s geometry and drives.

    The PLC keeps its own copy of the limits, speeds and home pose (its line of defence
    must not depend on trusbot's); this says where the two copies disagree: a limit, a speed
    or a home position by more than 1e-12, or a joint name.
    """
    c = program.gvl("GVL_Config")
    limits = joint_limits(robot.geometry)
    pairs = {"probe_rotation_rad": "fProbeRotation", "probe_translation_mm": "fProbeTranslation",
             "needle_rotation_rad": "fNeedleRotation", "needle_insertion_mm": "fNeedleInsertion",
             "delta_top_rad": "fDeltaTop", "delta_bottom_rad": "fDeltaBottom"}
    out = []
    for joint, stem in pairs.items():
        for bound, value in zip(("Min", "Max"), limits[joint]):
            plc = getattr(c, f"v_{stem.lower()}{bound.lower()}")
            if abs(plc - value) > 1e-12:
                out.append(f"{stem}{bound} = {plc!r}, the robot's {joint} limit is {value!r}")
    for label, attr, values in (("aVelocityMax", "v_avelocitymax", robot.drive.velocity_limits),
                                ("aHomePosition", "v_ahomeposition", robot.drive.home_joints())):
        for k, (plc, value) in enumerate(zip(getattr(c, attr).data, values), 1):
            if abs(plc - float(value)) > 1e-12:
                out.append(f"{label}[{k}] = {plc!r}, the robot's is {float(value)!r}")
    if list(c.v_ajointname.data) != list(JOINT_NAMES):
        out.append(f"aJointName = {c.v_ajointname.data}, not JOINT_NAMES")
    if c.v_fretractedtolerance != INSERTED_TOLERANCE_MM or c.v_fretractedbelow != RETRACTED_BELOW_MM:
        out.append(f"fRetractedTolerance, fRetractedBelow = {c.v_fretractedtolerance!r}, {c.v_fretractedbelow!r}; "
                   f"trusbot's are {INSERTED_TOLERANCE_MM!r}, {RETRACTED_BELOW_MM!r}")
    if c.v_nncerrorjam != ERR_JAM:
        out.append(f"nNcErrorJam = 16#{c.v_nncerrorjam:X}, the NC's is 16#{ERR_JAM:X}")
    if c.v_nncerrorhomingswitch != ERR_HOMING_SWITCH:
        out.append(f"nNcErrorHomingSwitch = 16#{c.v_nncerrorhomingswitch:X}, the NC's is 16#{ERR_HOMING_SWITCH:X}")
    return out

"""The robot's PLC program, run on the twin: ``docs/plc-interface.md`` over ADS.

:class:`SimulatedPlc` serves a :class:`~trusbot.twin.robot.VirtualRobot` as the
TwinCAT PLC does the real robot: the variables of
:mod:`trusbot.drivers.plc_interface` in an :class:`~trusbot.sim.ads_server.AdsDevice`,
and a PLC task that runs every ``cycle_s`` of wall-clock time. The task takes
commands on a change of ``nCmdId``, runs timed motion in real time (the twin's
clock advanced by the wall clock times ``time_scale``), homes each axis on its
switch (needle first), enforces the interlocks, keeps both watchdogs, and
publishes encoder positions, flags and faults. Homing is the twin's own (its
switches, needle first); a twin on a :class:`~trusbot.twin.clock.WallClock` moves
in real time by itself, one on the manual clock is advanced by the task.

Faults are injected with :meth:`SimulatedPlc.inject`: a drive fault during the
next move or homing, the link dropping, the PLC's watchdog going stale, a homing
switch that never trips. The faults that lie about what the PLC says (encoders,
flags, acknowledgements) and the stops of the panel and of an HMI are injected
below any PLC program, by :mod:`trusbot.sim.injection`.

What this PLC reads of the twin's axes, so that another PLC program on the same
axes keeps the same hooks: :meth:`VirtualRobot.read_joints` (the encoders),
:attr:`VirtualRobot.fault` (a drive's fault), :meth:`VirtualRobot.take_panel_stop`
(the machine panel's stop input: the running command ends in error
``PlcError.STOPPED``, the axes already stopped by the panel).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np

from ..drivers.plc_interface import (AXES, FAULT_WATCHDOG_BIT, INTERFACE_VERSION, VARIABLES, Command,
                                     PlcError, name)
from ..errors import ConfigError, EmergencyStopError, HardwareFault, InterlockError, JointLimitError, TrusbotError
from ..params import JOINT_NAMES
from ..twin.robot import VirtualRobot
from .ads_server import AdsDevice, SymbolTable
from .injection import INJECTED_FAULTS, FaultInjector

__all__ = ["SimulatedPlc", "FAULTS", "PLC_FAULTS", "DEFAULT_NET_ID"]

#: Faults of this PLC program and of its link and axes.
PLC_FAULTS = ("drive_fault", "link_drop", "plc_watchdog_stale", "homing_switch")
#: Faults :meth:`SimulatedPlc.inject` knows: its own, and those below any PLC program
#: (:data:`trusbot.sim.injection.INJECTED_FAULTS`).
FAULTS = (*PLC_FAULTS, *INJECTED_FAULTS)
#: The AMS net id the simulator answers as (any id reaches it; this one is printed).
DEFAULT_NET_ID = "127.0.0.1.1.1"
#: TwinCAT 3's first PLC runtime.
PLC_AMS_PORT = 851



@dataclass
class _Running:
    """The command in progress (move or homing)."""

    word: Command
    started: float  # wall clock
    expected_s: float
    fault_after_s: float = 0.0  # wall seconds after which an armed drive fault strikes (half-way)
    fault_at_s: float | None = None  # the same point in the twin's time (its manual clock), s


class SimulatedPlc:
    """The PLC of the robot, simulated on a :class:`VirtualRobot`, served over ADS.

    Parameters
    ----------
    robot : VirtualRobot
        The twin (its true errors, encoders, interlocks).
    host, port : str, int
        Where the ADS device listens (loopback; port 0 picks a free one).
    net_id : str
        AMS net id printed in :attr:`url`.
    time_scale : float
        Simulated seconds per wall-clock second (1: real time; tests run faster), for a
        twin on the manual clock; a twin on a WallClock keeps its own speed.
    cycle_s : float
        PLC task cycle, s of wall-clock time.
    watchdog_timeout_s : float
        How long trusbot's counter may stay unchanged (once it has counted) before
        the PLC stops the axes and latches a watchdog fault.
    """

    def __init__(self, robot: VirtualRobot, *, host: str = "127.0.0.1", port: int = 0,
                 net_id: str = DEFAULT_NET_ID, time_scale: float = 1.0, cycle_s: float = 0.005,
                 watchdog_timeout_s: float = 1.0, homing_velocity_fraction: float = 0.5) -> None:
        if host not in ("127.0.0.1", "localhost", "::1"):
            raise ConfigError(f"the simulator serves loopback only, not {host}")
        if not time_scale > 0:
            raise ConfigError(f"time_scale = {time_scale} must be > 0")
        self.robot = robot
        self.time_scale = float(time_scale)
        self.cycle_s = float(cycle_s)
        self.watchdog_timeout_s = float(watchdog_timeout_s)
        self.net_id = net_id
        self.table = SymbolTable()
        for v in VARIABLES:
            self.table.add(v.symbol, v.plc_type, writable=v.writer == "trusbot")
        self.table.set(name("fWatchdogTimeoutS"), self.watchdog_timeout_s)
        self.table.set(name("aResolution"), [float(v) for v in robot.drive.resolution()])
        self.table.set(name("nInterfaceVersion"), INTERFACE_VERSION)
        self.device = AdsDevice(self.table, host="127.0.0.1", port=port)
        self.host = "127.0.0.1"
        self.injector = FaultInjector(self.table, robot, self.device, net_id=net_id)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._task, daemon=True, name="plc-task")
        self._ack = 0
        self._running: _Running | None = None
        self._fault_word = 0
        self._wd_last: int | None = None
        self._wd_changed = 0.0
        self._wd_plc = 0
        self._pending: dict[str, dict] = {}
        self._injected_lock = threading.Lock()
        self.cycles = 0

    # ------------------------------------------------------------------ life cycle
    @property
    def url(self) -> str:
        """``ads://AMS_NET_ID:AMS_PORT@HOST:TCP_PORT``, what :class:`~trusbot.drivers.ads.AdsRobot` opens."""
        return f"ads://{self.net_id}:{PLC_AMS_PORT}@{self.host}:{self.device.tcp_port}"

    def start(self) -> SimulatedPlc:
        with self.table.lock:
            self._publish()
        self.device.start()
        self._thread.start()
        self.injector.start()
        return self

    def close(self) -> None:
        self.injector.close()
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self.device.close()

    def __enter__(self) -> SimulatedPlc:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ fault injection
    def inject(self, fault: str, *, axis: int = 3, refuse_s: float = 0.5, arg: str | None = None) -> None:
        """Inject a fault (one of :data:`FAULTS`).

        Parameters
        ----------
        fault : str
            ``drive_fault``: the drive of ``axis`` (1..8) faults half-way through the
            next move or homing (of the one under way, if it is not yet half-way). ``link_drop``: every ADS link is
            closed and new ones are refused for ``refuse_s`` seconds.
            ``plc_watchdog_stale``: the PLC's watchdog counter stops (a hung task).
            ``homing_switch``: the switch of ``axis`` never trips at the next homing.
            The faults of :data:`~trusbot.sim.injection.INJECTED_FAULTS` go to
            :attr:`injector` with ``arg`` (their ``--inject`` argument).
        """
        if fault not in FAULTS:
            raise ConfigError(f"unknown fault {fault!r}: one of {', '.join(FAULTS)}")
        if fault in INJECTED_FAULTS:
            self.injector.arm(fault, arg)
            return
        if not 1 <= axis <= AXES:
            raise ConfigError(f"axis {axis} is not in 1..{AXES}")
        if fault == "link_drop":
            self.device.drop_links(refuse_s)
            return
        if fault == "homing_switch":
            self.robot.break_switch(axis - 1)
            return
        self._arm(fault, axis)

    def _arm(self, fault: str, axis: int) -> None:
        """Arm this program's own fault (``drive_fault``, ``plc_watchdog_stale``) on ``axis``."""
        with self._injected_lock:
            self._pending[fault] = {"axis": axis}

    def clear_faults(self) -> None:
        """Take back injected faults that have not happened yet (the PLC runs normally again)."""
        with self._injected_lock:
            self._pending.clear()
        self.robot.repair_switches()
        self.injector.clear()

    def pending_faults(self) -> set[str]:
        """The injected faults of this PLC armed and not yet happened (``drive_fault``, ...)."""
        with self._injected_lock:
            return set(self._pending)

    def home_at_once(self) -> None:
        """Home the twin now, skipping the timed homing (a test or demo that starts homed)."""
        with self.table.lock:
            self.robot.reset()
            self._fault_word = 0
            manual = self.robot.clock.manual
            if manual:
                self.robot.home()
            else:  # on the wall clock: homing takes its time; wait for it here
                self.robot.home(wait=False)
        if not manual:
            self.robot.wait()
        with self.table.lock:
            self._publish()

    # ------------------------------------------------------------------ the PLC task
    def _task(self) -> None:
        last = time.monotonic()
        next_t = last
        while not self._stop.is_set():
            now = time.monotonic()
            with self.table.lock:
                self._cycle(now, now - last)
            last = now
            self.cycles += 1
            next_t += self.cycle_s
            delay = next_t - time.monotonic()
            if delay < -0.5:  # fell far behind (machine busy): do not try to catch up
                next_t = time.monotonic()
            self._stop.wait(max(0.0, delay))

    def _cycle(self, now: float, dt: float) -> None:
        t = self.table
        with self._injected_lock:
            pending = dict(self._pending)
        if "plc_watchdog_stale" not in pending:
            self._wd_plc = (self._wd_plc + 1) & 0xFFFFFFFF
        if dt > 0.25 * self.watchdog_timeout_s:
            # this task itself did not run (a loaded machine starved the simulator): trusbot's
            # writes of that time wait in the device's queue; its silence is not trusbot's
            self._wd_changed += dt
        # trusbot's watchdog: armed by its first change, checked while armed
        wd = t.get(name("nWatchdogTrusbot"))
        if wd != self._wd_last:
            if wd == 0 and self._wd_last:  # trusbot closed the link cleanly: hold the axes
                self.robot.stop()
                self._running = None
            self._wd_last, self._wd_changed = wd, now
        elif (self._wd_last not in (None, 0) and now - self._wd_changed > self.watchdog_timeout_s
              and not self._fault_word & FAULT_WATCHDOG_BIT):
            self._halt(FAULT_WATCHDOG_BIT, PlcError.WATCHDOG,
                       f"trusbot's watchdog counter unchanged for {now - self._wd_changed:.2f} s "
                       f"(limit {self.watchdog_timeout_s:.2f} s): axes stopped")
        # emergency stop: a level from trusbot, latched here
        if t.get(name("bEStop")) and not self.robot.estop_latched:
            self.robot.emergency_stop()
            if self._running is not None:
                self._finish(PlcError.ESTOP_LATCHED, "emergency stop: axes stopped")
        # the machine's panel: its stop halted the axes; the running command ends not done
        if self.robot.take_panel_stop() and self._running is not None:
            self._finish(PlcError.STOPPED, f"command {self._ack} stopped from the machine's panel "
                         "before it ended: axes stopped")
        # motion: a twin on the manual clock follows the wall clock through this task. The time
        # since the last cycle belongs to the commands that ran then, so it is spent before a new
        # command starts (a starved cycle once carried a whole homing out within its first cycle,
        # before a fault injected for half-way could strike)
        if self.robot.clock.manual:
            self._advance_twin(dt)
        # a new command
        cmd_id = t.get(name("nCmdId"))
        if cmd_id != self._ack:
            self._ack = cmd_id
            t.set(name("nAckId"), cmd_id)
            self._start(now)
        if self._running is not None:
            self._advance(now, pending)
        self._publish()

    def _advance_twin(self, dt: float) -> None:
        """Let the twin on the manual clock follow ``dt`` wall seconds, but not past the point an
        armed fault strikes at (:meth:`_strike_s`): a starved cycle (a loaded machine) carried
        a whole move, and the drive fault armed for its half-way point, out in one step."""
        step = dt * self.time_scale
        strike = self._strike_s()
        if strike is not None:
            step = min(step, max(0.0, strike - self.robot.time_s))
        self.robot.advance(step)

    def _strike_s(self) -> float | None:
        """The twin's time at which an armed drive fault strikes the running command (None: none)."""
        r = self._running
        with self._injected_lock:
            armed = "drive_fault" in self._pending
        return r.fault_at_s if armed and r is not None and r.fault_after_s > 0 else None

    def _wall_s(self, twin_s: float) -> float:
        """Wall-clock seconds of ``twin_s`` simulated seconds."""
        speed = self.time_scale if self.robot.clock.manual else getattr(self.robot.clock, "speed", 1.0)
        return twin_s / speed

    def _start(self, now: float) -> None:
        t = self.table
        word = t.get(name("nCmdWord"))
        t.set(name("bDone"), False)
        t.set(name("bError"), False)
        t.set(name("nErrorId"), PlcError.NONE)
        t.set(name("sErrorText"), "")
        t.set(name("fExpectedDurationS"), 0.0)
        if word == Command.STOP:
            self.robot.stop()
            self._running = None
            self._done(0.0)
            return
        if word == Command.RESET:
            if t.get(name("bEStop")):
                return self._finish(PlcError.RESET_REFUSED, "bEStop is still TRUE: release it first")
            self._running = None
            self.robot.reset()
            self._fault_word = 0
            self._wd_last, self._wd_changed = t.get(name("nWatchdogTrusbot")), now
            self._done(0.0)
            return
        if word not in (Command.MOVE, Command.HOME):
            return self._finish(PlcError.UNKNOWN_COMMAND, f"nCmdWord = {word} is not a command")
        if self.robot.estop_latched:
            return self._finish(PlcError.ESTOP_LATCHED, "the emergency stop is latched: RESET, then HOME")
        if self._fault_word or self.robot.fault is not None:
            error = PlcError.WATCHDOG if self._fault_word & FAULT_WATCHDOG_BIT else PlcError.DRIVE_FAULT
            return self._finish(error, f"a fault is latched (nDriveFault = 16#{self._fault_word:X}"
                                f"{': ' + self.robot.fault if self.robot.fault else ''}): RESET, then HOME")
        if word == Command.HOME:
            mask = t.get(name("nAxisMask")) & 0xFF
            if mask != 0xFF:
                return self._finish(PlcError.UNKNOWN_COMMAND, f"nAxisMask = 16#{mask:X}: this PLC homes "
                                    "all eight axes together (16#FF), the needle first")
            self.robot.home(wait=False)
            end = self.robot.motion_end_s()
            homing_s = self._wall_s(end - self.robot.time_s) if end is not None else 0.0
            self._running = _Running(Command.HOME, now, 0.0, 0.5 * homing_s,
                                     None if end is None else 0.5 * (self.robot.time_s + end))
            t.set(name("bBusy"), True)
            return
        target = np.asarray(t.get(name("aTargetPos")), float)
        homed = self.robot.homed
        try:
            duration = self.robot.move_joints(target, wait=False)
        except JointLimitError as exc:
            return self._finish(PlcError.JOINT_LIMIT, str(exc))
        except EmergencyStopError as exc:
            return self._finish(PlcError.ESTOP_LATCHED, str(exc))
        except HardwareFault as exc:
            return self._finish(PlcError.MECHANISM, str(exc))
        except InterlockError as exc:
            return self._finish(PlcError.INTERLOCK if homed else PlcError.NOT_HOMED, str(exc))
        except TrusbotError as exc:  # any other refusal of the axes: refused, and the task goes on
            return self._finish(PlcError.DRIVE_FAULT, f"the axes refused the move: {exc}")
        self._running = _Running(Command.MOVE, now, self._wall_s(duration), 0.5 * self._wall_s(duration),
                                 self.robot.time_s + 0.5 * duration)
        t.set(name("fExpectedDurationS"), self._running.expected_s)
        t.set(name("bBusy"), True)

    def _advance(self, now: float, pending: dict) -> None:
        r = self._running
        if r is None or now <= r.started:  # a command ends a cycle after the one that started it, at
            return                          # the earliest (on a busy machine the twin may finish it there)
        fault = pending.get("drive_fault")
        # a drive faults while its axes turn: half-way through a move or a homing that takes time
        at = r.fault_at_s if self.robot.clock.manual else None
        if fault and r.fault_after_s > 0 and (now - r.started >= r.fault_after_s
                                              or at is not None and self.robot.time_s >= at - 1e-9):
            axis = fault["axis"]
            with self._injected_lock:
                self._pending.pop("drive_fault", None)
            what = "the move" if r.word == Command.MOVE else "homing"
            self._halt(1 << (axis - 1), PlcError.DRIVE_FAULT,
                       f"drive of axis {axis} ({JOINT_NAMES[axis - 1]}) faulted during {what} "
                       "(simulated Elmo fault): axes stopped")
            return
        if self.robot.is_moving():
            return
        if r.word == Command.HOME:
            failure = self.robot.fault
            if failure is not None or not self.robot.homed:
                self.robot.repair_switches()  # an injected broken switch breaks one homing
                named = [k for k, j in enumerate(JOINT_NAMES) if j in (failure or "")]
                self._fault_word |= sum(1 << k for k in named) or 0xFF
                self._finish(PlcError.HOMING_SWITCH if "switch" in (failure or "") else PlcError.DRIVE_FAULT,
                             failure or "homing ended without every axis homed")
                return
        self._done(now - r.started)

    def _halt(self, bits: int, error: PlcError, text: str) -> None:
        """A fault: stop the axes, latch the fault word, end the running command in error."""
        self._fault_word |= bits
        self.robot.inject_fault(text)
        if self._running is not None:
            self._finish(error, text)
        else:
            t = self.table
            t.set(name("nErrorId"), error)
            t.set(name("sErrorText"), text)

    def _finish(self, error: PlcError, text: str) -> None:
        """End the command ``nAckId`` in error (refused, or a fault while it ran)."""
        self._running = None
        t = self.table
        t.set(name("bBusy"), False)
        t.set(name("bDone"), False)
        t.set(name("bError"), True)
        t.set(name("nErrorId"), error)
        t.set(name("sErrorText"), text)

    def _done(self, took_s: float) -> None:
        self._running = None
        t = self.table
        t.set(name("bBusy"), False)
        t.set(name("bDone"), True)
        t.set(name("fExpectedDurationS"), took_s)

    def _publish(self) -> None:
        t = self.table
        t.set(name("aActualPos"), [float(v) for v in self.robot.read_joints()])
        t.set(name("bMoving"), bool(self._running is not None or self.robot.is_moving()))
        t.set(name("aHomed"), [bool(self.robot.homed)] * AXES)
        t.set(name("bEStopLatched"), bool(self.robot.estop_latched))
        t.set(name("nDriveFault"), self._fault_word)
        t.set(name("nWatchdogPlc"), self._wd_plc)

"""Tc2_MC2 for the ST runtime: ``AXIS_REF`` and the motion blocks the program calls, over NC axes.

The blocks keep Beckhoff's pin names (``Execute``, ``Position``, ``Velocity``, ``Done``,
``Busy``, ``CommandAborted``, ``Error``, ``ErrorID`` ...) and PLCopen's rules: a job starts on
a rising edge of ``Execute``; its outputs hold while ``Execute`` stays TRUE, and a job that
ends after ``Execute`` fell shows its end for one call; a job taken over by another on the
same axis reports ``CommandAborted``. What moves is an :class:`NcAxis`: here the twin's
drives (:class:`trusbot.sim.nc_axes.TwinNc`), on a real robot TwinCAT's NC.

Supported: ``MC_Power``, ``MC_Reset``, ``MC_Home`` (``MC_DefaultHoming``: the NC's reference
search on the axis's switch, with ``Position := DEFAULT_HOME_POSITION``;
``MC_ResetCalibration``: forget the reference), ``MC_MoveAbsolute``, ``MC_Stop``,
``MC_ReadStatus``, ``MC_ReadAxisError``, ``MC_ReadParameter`` (the encoder scaling).
"""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace
from typing import Protocol

from .library import CONSTANTS

__all__ = ["NcJob", "NcAxis", "AxisRef", "NATIVE_BLOCKS", "DEFAULT_HOME_POSITION", "HOMING_MODES",
           "ERR_AXIS_DISABLED", "ERR_AXIS_IN_ERROR", "ERR_UNSUPPORTED", "ENCODER_SCALING"]

#: Tc2_MC2's marker "home to the NC's configured reference position".
DEFAULT_HOME_POSITION = 1.0e308
#: MC_HomingMode.
HOMING_MODES = {"MC_DEFAULTHOMING": 0, "MC_ABSSWITCH": 1, "MC_LIMITSWITCH": 2, "MC_REFPULSE": 3, "MC_DIRECT": 4,
                "MC_FORCECALIBRATION": 5, "MC_RESETCALIBRATION": 6}
#: MC_AxisParameter number of the encoder's scaling (one count, rad|mm).
ENCODER_SCALING = 0x0108
#: NC error ids this layer answers with (the simulation's: a job on a disabled axis, on an axis
#: in error, an input it does not implement).
ERR_AXIS_DISABLED = 0x4260
ERR_AXIS_IN_ERROR = 0x4361
ERR_UNSUPPORTED = 0x4001

CONSTANTS.update({"DEFAULT_HOME_POSITION": DEFAULT_HOME_POSITION, "READMODE_ONCE": 0, "READMODE_CYCLIC": 1,
                  "MC_AXISPARAMETER.AXISENCODERSCALINGFACTOR": ENCODER_SCALING,
                  **HOMING_MODES,
                  **{f"MC_HOMINGMODE.{k}": v for k, v in HOMING_MODES.items()}})


class NcJob:
    """One job on one axis: ``kind`` home, forget, move, stop or reset; ``state`` busy, done,
    error or aborted; ``error_id`` the NC's reason."""

    __slots__ = ("kind", "position", "velocity", "state", "error_id")

    def __init__(self, kind: str, position: float = 0.0, velocity: float = 0.0) -> None:
        self.kind, self.position, self.velocity = kind, position, velocity
        self.state, self.error_id = "busy", 0

    def end(self, state: str, error_id: int = 0) -> None:
        if self.state == "busy":
            self.state, self.error_id = state, error_id


@dataclass
class AxisSnapshot:
    """What ``MC_ReadStatus`` and ``AXIS_REF.NcToPlc`` show of an axis in this cycle."""

    position: float = 0.0
    homed: bool = False
    moving: bool = False
    enabled: bool = False
    error_id: int = 0
    homing: bool = False
    stopping: bool = False


class NcAxis(Protocol):
    """The NC side of one axis, as the blocks use it."""

    def snapshot(self) -> AxisSnapshot: ...

    def submit(self, job: NcJob) -> None: ...

    def set_enable(self, enable: bool) -> None: ...

    def resolution(self) -> float: ...


class _Struct(SimpleNamespace):
    """A Tc2_MC2 structure (``ST_AxisStatus``, ``NCTOPLC_AXIS_REF``): fields named as the ST reads them."""


class AxisRef:
    """``AXIS_REF``: ``NcToPlc.ActPos`` and ``Status`` (refreshed each cycle), linked to an NC axis."""

    INOUTS = ()

    def __init__(self) -> None:
        self.nc: NcAxis | None = None
        self.v_nctoplc = _Struct()
        self.v_nctoplc.v_actpos = 0.0
        self.v_status = _Struct()
        self.refresh()

    def link(self, axis: NcAxis) -> None:
        self.nc = axis
        self.refresh()

    def refresh(self) -> None:
        s = self.nc.snapshot() if self.nc is not None else AxisSnapshot()
        self.v_nctoplc.v_actpos = s.position
        st = self.v_status
        st.v_homed, st.v_moving, st.v_notmoving = s.homed, s.moving, not s.moving
        st.v_error, st.v_errorid = s.error_id != 0, s.error_id
        st.v_operational = s.enabled and s.error_id == 0

    def axis(self) -> NcAxis:
        if self.nc is None:
            from ..errors import PlcRuntimeError
            raise PlcRuntimeError("an AXIS_REF is not linked to an NC axis (GVL_Axes, plc/README.md)")
        return self.nc


class _Block:
    """A block with Axis as its VAR_IN_OUT."""

    INOUTS = ("Axis",)

    def __init__(self) -> None:
        self.v_axis: AxisRef | None = None

    def _nc(self) -> NcAxis:
        if not isinstance(self.v_axis, AxisRef):
            from ..errors import PlcRuntimeError
            raise PlcRuntimeError(f"{type(self).__name__} called without an AXIS_REF on Axis")
        return self.v_axis.axis()


class _ExecuteBlock(_Block):
    """Execute / Done / Busy / Active / CommandAborted / Error / ErrorID over one NcJob."""

    def __init__(self) -> None:
        super().__init__()
        self.v_execute = False
        self._last = False
        self._job: NcJob | None = None
        self._clear()

    def _clear(self) -> None:
        self.v_done = self.v_busy = self.v_active = self.v_commandaborted = self.v_error = False
        self.v_errorid = 0

    def _start(self) -> NcJob | None:
        raise NotImplementedError

    def __call__(self) -> None:
        rising = self.v_execute and not self._last
        self._last = bool(self.v_execute)
        if rising:
            self._job = self._start()
        job = self._job
        if job is None:
            self._clear()
            return
        self.v_busy = job.state == "busy"
        self.v_active = self.v_busy
        self.v_done = job.state == "done"
        self.v_error = job.state == "error"
        self.v_commandaborted = job.state == "aborted"
        self.v_errorid = job.error_id
        if not self.v_execute and job.state != "busy":
            self._job = None  # shown once after Execute fell, then cleared


class McPower(_Block):
    def __init__(self) -> None:
        super().__init__()
        self.v_enable = self.v_enable_positive = self.v_enable_negative = False
        self.v_override = 100.0
        self.v_status = self.v_busy = self.v_active = self.v_error = False
        self.v_errorid = 0

    def __call__(self) -> None:
        nc = self._nc()
        nc.set_enable(bool(self.v_enable))
        s = nc.snapshot()
        self.v_status = s.enabled and s.error_id == 0
        self.v_active = self.v_busy = bool(self.v_enable)
        self.v_error, self.v_errorid = s.error_id != 0, s.error_id


class McReset(_ExecuteBlock):
    def _start(self) -> NcJob:
        job = NcJob("reset")
        self._nc().submit(job)
        return job


class McHome(_ExecuteBlock):
    def __init__(self) -> None:
        super().__init__()
        self.v_position = DEFAULT_HOME_POSITION
        self.v_homingmode = 0
        self.v_buffermode = 0
        self.v_bcalibrationcam = False

    def _start(self) -> NcJob:
        mode = int(self.v_homingmode)
        if mode == HOMING_MODES["MC_RESETCALIBRATION"]:
            job = NcJob("forget")
        elif mode == HOMING_MODES["MC_DEFAULTHOMING"] and self.v_position == DEFAULT_HOME_POSITION:
            job = NcJob("home")
        else:  # other modes, or a position other than the NC's reference, are not simulated
            job = NcJob("home")
            job.end("error", ERR_UNSUPPORTED)
            return job
        self._nc().submit(job)
        return job


class McMoveAbsolute(_ExecuteBlock):
    def __init__(self) -> None:
        super().__init__()
        self.v_position = self.v_velocity = self.v_acceleration = self.v_deceleration = self.v_jerk = 0.0
        self.v_buffermode = 0

    def _start(self) -> NcJob:
        job = NcJob("move", float(self.v_position), float(self.v_velocity))
        self._nc().submit(job)
        return job


class McStop(_ExecuteBlock):
    def __init__(self) -> None:
        super().__init__()
        self.v_deceleration = self.v_jerk = 0.0

    def _start(self) -> NcJob:
        job = NcJob("stop")
        self._nc().submit(job)
        return job


class McReadStatus(_Block):
    def __init__(self) -> None:
        super().__init__()
        self.v_enable = False
        self.v_valid = self.v_busy = self.v_error = self.v_errorstop = self.v_disabled = False
        self.v_stopping = self.v_standstill = self.v_discretemotion = self.v_homing = False
        self.v_continuousmotion = self.v_synchronizedmotion = self.v_constantvelocity = False
        self.v_accelerating = self.v_decelerating = False
        self.v_errorid = 0
        self.v_status = _Struct()

    def __call__(self) -> None:
        if not self.v_enable:
            self.v_valid = self.v_busy = False
            return
        s = self._nc().snapshot()
        self.v_valid = self.v_busy = True
        self.v_errorstop = s.error_id != 0
        self.v_disabled = not s.enabled and s.error_id == 0
        self.v_homing = s.homing
        self.v_stopping = s.stopping
        self.v_discretemotion = s.moving and not s.homing and not s.stopping
        self.v_standstill = s.enabled and s.error_id == 0 and not s.moving
        st = self.v_status
        st.v_homed, st.v_moving, st.v_notmoving = s.homed, s.moving, not s.moving
        st.v_error, st.v_errorid = s.error_id != 0, s.error_id


class McReadAxisError(_Block):
    def __init__(self) -> None:
        super().__init__()
        self.v_enable = False
        self.v_valid = self.v_busy = self.v_error = False
        self.v_errorid = self.v_axiserrorid = 0

    def __call__(self) -> None:
        if not self.v_enable:
            self.v_valid = False
            return
        self.v_valid = self.v_busy = True
        self.v_axiserrorid = self._nc().snapshot().error_id


class McReadParameter(_Block):
    def __init__(self) -> None:
        super().__init__()
        self.v_enable = False
        self.v_parameternumber = 0
        self.v_readmode = 0
        self.v_valid = self.v_busy = self.v_error = False
        self.v_errorid = 0
        self.v_value = 0.0

    def __call__(self) -> None:
        if not self.v_enable:
            self.v_valid = False
            return
        if int(self.v_parameternumber) != ENCODER_SCALING:
            self.v_valid, self.v_error, self.v_errorid = False, True, ERR_UNSUPPORTED
            return
        self.v_valid, self.v_error, self.v_errorid = True, False, 0
        self.v_value = float(self._nc().resolution())


#: The library's blocks and structures by their Tc2_MC2 names (the compiler's natives).
NATIVE_BLOCKS = {"AXIS_REF": AxisRef, "MC_Power": McPower, "MC_Reset": McReset, "MC_Home": McHome,
                 "MC_MoveAbsolute": McMoveAbsolute, "MC_Stop": McStop, "MC_ReadStatus": McReadStatus,
                 "MC_ReadAxisError": McReadAxisError, "MC_ReadParameter": McReadParameter}

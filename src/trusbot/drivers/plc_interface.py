"""The PLC variable interface between trusbot and the robot's TwinCAT PLC.

The one machine-readable statement of ``docs/plc-interface.md``: the variables of
the global variable list ``GVL_Trusbot``, their PLC types, units and which side
writes each, the command words and the error ids. The ADS driver
(:mod:`trusbot.drivers.ads`) and the PLC simulator (:mod:`trusbot.sim`) both use
it, so they cannot drift apart; a test checks the document against it.

Joint order and units are those of :data:`trusbot.params.JOINT_NAMES`: axis ``k``
(1-based, as in the PLC's ``ARRAY[1..8]``) is joint ``k - 1``; rad and mm.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

__all__ = ["GVL", "Variable", "VARIABLES", "Command", "PlcError", "FAULT_WATCHDOG_BIT",
           "FAULT_LINK_BIT", "AXES", "STRING_LENGTH", "name"]

#: The global variable list that holds the interface.
GVL = "GVL_Trusbot"
#: Number of axes.
AXES = 8
#: Length of the PLC's error text, characters (``STRING(255)``).
STRING_LENGTH = 255


@dataclass(frozen=True)
class Variable:
    """One PLC variable of the interface.

    Attributes
    ----------
    short : str
        Name inside the GVL (``aTargetPos``); the ADS symbol is ``GVL_Trusbot.aTargetPos``.
    plc_type : str
        IEC 61131-3 type as declared in the PLC.
    writer : str
        ``"trusbot"`` or ``"plc"``: the only side that writes it.
    unit : str
        Unit of the value (``rad|mm`` for joint arrays: per axis as JOINT_NAMES).
    doc : str
        What it means.
    symbol : str
        The ADS symbol, ``GVL_Trusbot.<short>`` (the same as :func:`name`).
    """

    short: str
    plc_type: str
    writer: str
    unit: str
    doc: str

    @property
    def symbol(self) -> str:
        return f"{GVL}.{self.short}"


class Command(IntEnum):
    """Values of ``nCmdWord``: what the PLC does when ``nCmdId`` changes."""

    NONE = 0
    MOVE = 1   #: synchronised move of all axes to aTargetPos
    HOME = 2   #: home the axes of nAxisMask on their switches (needle first)
    STOP = 3   #: controlled stop where the axes are now; new moves allowed
    RESET = 4  #: clear a latched emergency stop and faults; homed flags are cleared


class PlcError(IntEnum):
    """Values of ``nErrorId`` (with ``sErrorText`` in words)."""

    NONE = 0
    NOT_HOMED = 1          #: a move before homing (only a needle retraction is allowed)
    ESTOP_LATCHED = 2      #: the emergency stop is latched: RESET, then HOME
    DRIVE_FAULT = 3        #: a drive reported a fault (nDriveFault says which axis)
    JOINT_LIMIT = 4        #: the PLC's own limit check refused the target
    INTERLOCK = 5          #: the needle is inserted: positioner and probe may not move
    HOMING_SWITCH = 6      #: a homing switch did not trip within the search range
    WATCHDOG = 7           #: trusbot's watchdog counter went stale: axes stopped
    UNKNOWN_COMMAND = 8    #: nCmdWord is not a Command
    MECHANISM = 9          #: the move would jam the mechanism (beyond its singular Δ)
    RESET_REFUSED = 10     #: RESET while bEStop is still TRUE
    STOPPED = 11           #: the machine's own panel (or its stop chain) stopped the command before it ended


#: ``nDriveFault`` bits 0..7 are the axes 1..8; these bits are the links.
FAULT_WATCHDOG_BIT = 1 << 8
FAULT_LINK_BIT = 1 << 9

_ARR = f"ARRAY[1..{AXES}] OF"

VARIABLES: tuple[Variable, ...] = (
    # ---------------------------------------------------------------- written by trusbot
    Variable("aTargetPos", f"{_ARR} LREAL", "trusbot", "rad|mm",
             "joint targets of the next MOVE, axis k = JOINT_NAMES[k-1]"),
    Variable("nAxisMask", "UDINT", "trusbot", "bits",
             "axes a HOME command homes: bit k-1 for axis k (16#FF: all)"),
    Variable("nCmdWord", "UDINT", "trusbot", "Command",
             "the command to run when nCmdId changes"),
    Variable("nCmdId", "UDINT", "trusbot", "count",
             "incremented by trusbot for every command, written last; a change starts it"),
    Variable("bEStop", "BOOL", "trusbot", "",
             "emergency stop request: TRUE stops all axes at once and latches bEStopLatched"),
    Variable("nWatchdogTrusbot", "UDINT", "trusbot", "count",
             "incremented by trusbot every 0.1 s (never 0); stale for fWatchdogTimeoutS: the PLC "
             "stops; 0: trusbot left cleanly, the PLC holds the axes without a fault"),
    # ---------------------------------------------------------------- written by the PLC
    Variable("aActualPos", f"{_ARR} LREAL", "plc", "rad|mm",
             "encoder positions of the axes, every PLC cycle"),
    Variable("nAckId", "UDINT", "plc", "count",
             "the nCmdId the PLC last took (accepted or refused); bBusy/bDone/bError refer to it"),
    Variable("bBusy", "BOOL", "plc", "", "the command nAckId is running"),
    Variable("bDone", "BOOL", "plc", "", "the command nAckId ended as asked"),
    Variable("bError", "BOOL", "plc", "", "the command nAckId was refused or ended in a fault"),
    Variable("nErrorId", "UDINT", "plc", "PlcError", "why bError (0: no error)"),
    Variable("sErrorText", f"STRING({STRING_LENGTH})", "plc", "", "the error in words"),
    Variable("fExpectedDurationS", "LREAL", "plc", "s",
             "how long the command nAckId is expected to take (0 when refused)"),
    Variable("bMoving", "BOOL", "plc", "", "an axis is moving"),
    Variable("aHomed", f"ARRAY[1..{AXES}] OF BOOL", "plc", "",
             "axis k has found its home since the last RESET"),
    Variable("bEStopLatched", "BOOL", "plc", "", "the emergency stop is latched"),
    Variable("nDriveFault", "UDINT", "plc", "bits",
             "bit k-1: drive of axis k faulted; FAULT_WATCHDOG_BIT: trusbot's watchdog stale; "
             "latched until RESET"),
    Variable("nWatchdogPlc", "UDINT", "plc", "count",
             "incremented by the PLC every cycle; stale for 1 s: trusbot reports a fault"),
    Variable("fWatchdogTimeoutS", "LREAL", "plc", "s",
             "how long nWatchdogTrusbot may stay unchanged before the PLC stops the axes"),
    Variable("aResolution", f"{_ARR} LREAL", "plc", "rad|mm",
             "one encoder count of axis k (constant): trusbot lets a held axis read up to one "
             "count beyond its limit, as the drive stops at the nearest count"),
    Variable("nInterfaceVersion", "UDINT", "plc", "",
             "version of this interface the PLC implements (1)"),
)

INTERFACE_VERSION = 1


def name(short: str) -> str:
    """The ADS symbol of a variable: ``GVL_Trusbot.<short>``.

    Parameters
    ----------
    short : str
        The name inside the GVL (``aTargetPos``); not checked against :data:`VARIABLES`.

    Returns
    -------
    str
        ``GVL_Trusbot.<short>``.
    """
    return f"{GVL}.{short}"

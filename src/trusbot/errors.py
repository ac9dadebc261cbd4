"""Exception classes of trusbot.

Every error a user can cause derives from :class:`TrusbotError` and from
:class:`ValueError`, and carries the numbers that explain it, so that a CLI can
print one clear line and a program can react to the fields.
"""

from __future__ import annotations

__all__ = [
    "TrusbotError",
    "UnreachableError",
    "JointLimitError",
    "SingularityError",
    "PlanCheckError",
    "DataFileError",
    "OutputFileError",
    "ConfigError",
    "ShapeError",
    "OtherRobotError",
    "PlcSourceError",
    "PlcRuntimeError",
    "InterlockError",
    "EmergencyStopError",
    "HardwareFault",
    "DriverError",
    "DriverTimeoutError",
    "DriverConnectionError",
    "PlcUnreachableError",
    "DriverLinkError",
    "MoveNotArrivedError",
    "ReadingFault",
    "TrackerError",
    "RegistrationError",
    "check_choice",
]


class TrusbotError(ValueError):
    """Base class of all errors a user of trusbot can cause."""


def check_choice(what: str, name: object, choices: tuple[str, ...] | list[str]) -> str:
    """``name`` if it is one of ``choices``; the one home of the "unknown name" refusal.

    Parameters
    ----------
    what : str
        What the name names (``"stage"``, ``"method"``, ``"part"`` ...), used in the message.
    name : object
        The name given.
    choices : sequence of str
        The names accepted.

    Returns
    -------
    str
        ``name``, unchanged.

    Raises
    ------
    ConfigError
        If ``name`` is not one of ``choices``; the message names it and the choices.
    """
    if not isinstance(name, str) or name not in choices:
        raise ConfigError(f"unknown {what} {name!r}: expected one of {', '.join(choices)}")
    return name


class UnreachableError(TrusbotError):
    """A target lies outside what the mechanism can reach.

    Attributes
    ----------
    limit : str
        Which requirement failed (``"stage reach"``, ``"tilt"``, ``"depth"`` ...).
    value, allowed : float
        The value asked for and the limit it broke, in the units named in the message.
    """

    def __init__(self, message: str, *, limit: str = "", value: float = float("nan"),
                 allowed: float = float("nan")) -> None:
        super().__init__(message)
        self.limit = limit
        self.value = value
        self.allowed = allowed

    @property
    def excess(self) -> float:
        """By how much the limit is broken (same unit as ``value``)."""
        return abs(self.value - self.allowed)


class JointLimitError(UnreachableError):
    """A joint value lies outside its configured limits."""

    def __init__(self, joint: str, value: float, low: float, high: float, unit: str, *,
                 row: int | None = None) -> None:
        allowed = low if value < low else high
        shown_value, shown_low, shown_high, shown_excess = _display(
            value, low, high, abs(value - allowed), unit)
        where = "" if row is None else f" (row {row})"
        super().__init__(
            f"{joint} = {shown_value}{where} is outside its limits [{shown_low}, {shown_high}] "
            f"by {shown_excess}",
            limit=joint, value=value, allowed=allowed)
        self.joint = joint
        self.row = row
        self.low = low
        self.high = high


def _display(value: float, low: float, high: float, excess: float, unit: str) -> tuple[str, ...]:
    """Each number with its unit: angles in degrees (people read them so), lengths in mm."""
    if unit == "rad":
        import math
        return tuple(f"{math.degrees(v):.3f}°" for v in (value, low, high, excess))
    return tuple(f"{v:.3f} {unit}" for v in (value, low, high, excess))


class SingularityError(UnreachableError):
    """A configuration is at or too near a singularity of the mechanism."""


class PlanCheckError(UnreachableError):
    """A planned pose fails its forward-kinematics check: the same model does not put the
    needle where the plan says (DESIGN.md §9), so the plan is refused.

    ``value`` is the miss and ``allowed`` the tolerance, mm.
    """


class DataFileError(TrusbotError):
    """A measurement, calibration or configuration file cannot be used.

    Attributes
    ----------
    path : str
        The file.
    line : int or None
        File line (the header is line 1), when one line is to blame.
    column : str or None
        The column or key to blame.
    """

    def __init__(self, path: object, reason: str, *, line: int | None = None,
                 column: str | None = None) -> None:
        where = str(path)
        if line is not None:
            where += f", line {line}"
        if column is not None:
            where += f", column '{column}'"
        super().__init__(f"{where}: {reason}")
        self.path = str(path)
        self.line = line
        self.column = column
        self.reason = reason


class OutputFileError(DataFileError):
    """An output cannot be written where asked: missing or unwritable folder, a folder or
    device in its place, a wrong figure extension, or it is one of the command's inputs."""


class ConfigError(TrusbotError):
    """A geometry or option value is impossible (negative length, empty limits, ...)."""


class ShapeError(ConfigError):
    """An array argument has the wrong shape (joints without a last axis of 2, 4 or 8, ...)."""


class OtherRobotError(ConfigError):
    """A calibration made for another robot than the one in use (DESIGN.md §9).

    Attributes
    ----------
    calibration_robot : str
        The robot id written in the calibration file's provenance.
    robot : str
        The robot id in use (``--robot-id`` or ``[robot] id`` of the geometry file).
    """

    def __init__(self, message: str, *, calibration_robot: str, robot: str) -> None:
        super().__init__(message)
        self.calibration_robot = calibration_robot
        self.robot = robot


class PlcSourceError(ConfigError):
    """A PLC source file (plc/*.TcPOU, .TcGVL, .TcDUT) does not parse, or uses what the ST
    runtime does not implement; ``path``, ``line`` and ``column`` say where (1-based, of the file)."""

    def __init__(self, path: object, reason: str, *, line: int | None = None, column: int | None = None) -> None:
        where = f"{path}" + (f":{line}" if line is not None else "") + (f":{column}" if column is not None else "")
        super().__init__(f"{where}: {reason}")
        self.path, self.reason, self.line, self.column = path, reason, line, column


class PlcRuntimeError(TrusbotError):
    """The ST program failed while running (an array index out of its bounds, a division by
    zero ...): the PLC task stops, as TwinCAT's does on an exception."""


class InterlockError(TrusbotError):
    """A safety interlock refused a command (DESIGN.md §9)."""


class EmergencyStopError(InterlockError):
    """The emergency stop is latched; the robot must be reset and homed first."""


class HardwareFault(InterlockError):
    """A drive, switch or link fault: the robot stopped and refuses moves until reset."""


class DriverError(TrusbotError):
    """A robot driver could not carry out a command (the robot did not confirm it)."""


class DriverTimeoutError(DriverError):
    """The robot did not confirm a command, or finish a move, within the time allowed."""


class DriverConnectionError(DriverError):
    """The link to the robot controller is lost or cannot be opened.

    Catch this class for both; its two subclasses say which.
    """


class PlcUnreachableError(DriverConnectionError):
    """The robot controller was never reached at its address (no route, nothing listening,
    no reply to the first request): "cannot reach the PLC at ads://NETID:PORT@HOST:TCP"."""


class DriverLinkError(DriverConnectionError):
    """An open link to the robot controller was lost (socket closed, broken pipe, no reply,
    ADS error -1 of a dropped connection). A link lost during a move or homing is a fault:
    the driver stops the robot when the link is back, and it must be reset and homed again.
    The driver reconnects by itself, with backoff."""


class MoveNotArrivedError(DriverError):
    """A move or homing ended without the encoders reading its target: stopped on the PLC's
    side (its panel), by a STOP from another ADS client, by trusbot's own stop, or ended
    neither done nor in error. Never a move that arrived.

    Attributes
    ----------
    command_id : int
        The PLC command id of the move.
    cause : str
        What ended it, in words.
    """

    def __init__(self, message: str, *, command_id: int = 0, cause: str = "") -> None:
        super().__init__(message)
        self.command_id = command_id
        self.cause = cause


class ReadingFault(HardwareFault):
    """A reading from the robot controller that cannot be believed: a non-finite, out-of-range,
    frozen or contradictory encoder value, a flag that contradicts the encoders (done without
    arrival), an absurd expected duration. The driver has stopped the robot; it refuses moves
    until reset and homed again.

    Attributes
    ----------
    variable : str
        The PLC variable (``aActualPos[8]``, ``fExpectedDurationS``, ``bDone`` ...).
    value : float
        The value read (NaN when it is not a number).
    """

    def __init__(self, message: str, *, variable: str = "", value: float = float("nan")) -> None:
        super().__init__(message)
        self.variable = variable
        self.value = value


class TrackerError(TrusbotError):
    """The tracker gave no fresh, valid reading of a tool (out of view, stream lost, flagged invalid)."""


class RegistrationError(TrusbotError):
    """Fiducials that cannot give an image-to-base registration (too few, collinear, non-finite)."""

"""The TwinCAT ADS driver: :class:`AdsRobot` drives the robot's PLC through pyads.

The PLC implements ``docs/plc-interface.md`` (:mod:`trusbot.drivers.plc_interface`);
this driver is trusbot's side of it. What it guarantees:

- every move is checked by :func:`trusbot.safety.check_move` against the encoder
  positions before it is sent, and refused (nothing sent) when a rule breaks;
- nothing is assumed: a command counts as taken when the PLC acknowledges its id,
  a move as ended when the PLC says done; no acknowledgement in time is a
  :class:`~trusbot.errors.DriverTimeoutError`;
- every ADS error becomes a :class:`~trusbot.errors.DriverError` (a lost link a
  :class:`~trusbot.errors.DriverConnectionError`) whose message holds the ADS
  error code; PLC refusals become the interlock and fault exceptions of
  :mod:`trusbot.errors` with the PLC's error id and text;
- a watchdog thread counts ``nWatchdogTrusbot`` up every 0.1 s and reports a
  fault when the PLC's counter stops or the link fails;
- after a fault or a lost link nothing moves again until :meth:`AdsRobot.reset`
  (and :meth:`AdsRobot.home`): :meth:`AdsRobot.reconnect` reopens the link only.

Requires the ``hardware`` extra (``pip install 'trusbot[hardware]'``, pyads).
"""

from __future__ import annotations

import re
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import (ConfigError, DriverConnectionError, DriverError, DriverTimeoutError,
                      EmergencyStopError, HardwareFault, InterlockError)
from ..params import RobotGeometry
from ..safety import INSERTED_TOLERANCE_MM, check_move
from .plc_interface import AXES, INTERFACE_VERSION, Command, PlcError, name

__all__ = ["AdsAddress", "AdsRobot", "PlcStatus", "parse_ads_url"]

#: TwinCAT's AMS/TCP port.
DEFAULT_TCP_PORT = 48898

# ADS return codes that mean the link, not the request, failed (Beckhoff "ADS Return Codes").
_LINK_ERRORS = {
    0x6: "target port not found", 0x7: "target machine not found", 0x12: "port disabled",
    0x13: "port already connected", 0x18: "no route", 0x745: "timeout (no reply)",
    0x748: "port not open", 0x749: "no AMS address", 0x750: "internal error in ADS sync",
    0x751: "hash table overflow", 0x752: "key not found in hash", 0x753: "no more symbols in cache",
    0x2748: "connection refused", 0x274C: "connection timed out", 0x274D: "connection refused",
    0x2751: "host unreachable",
}

_STATUS = ("aActualPos", "nAckId", "bBusy", "bDone", "bError", "nErrorId", "sErrorText",
           "fExpectedDurationS", "bMoving", "aHomed", "bEStopLatched", "nDriveFault",
           "nWatchdogPlc")
_POLL_S = 0.005


@dataclass(frozen=True)
class AdsAddress:
    """Where the PLC is: AMS net id and port, and the host (with its AMS/TCP port).

    ``ads://AMS_NET_ID:AMS_PORT@HOST[:TCP_PORT]``, e.g. ``ads://5.80.201.232.1.1:851@192.168.1.10``
    (TwinCAT 3's PLC runtime is AMS port 851; the AMS/TCP port defaults to 48898).
    """

    net_id: str
    ams_port: int
    host: str
    tcp_port: int = DEFAULT_TCP_PORT

    @property
    def url(self) -> str:
        tail = "" if self.tcp_port == DEFAULT_TCP_PORT else f":{self.tcp_port}"
        return f"ads://{self.net_id}:{self.ams_port}@{self.host}{tail}"

    @property
    def route_ip(self) -> str:
        """What the ADS router connects to: ``HOST`` or ``HOST:TCP_PORT``."""
        return self.host if self.tcp_port == DEFAULT_TCP_PORT else f"{self.host}:{self.tcp_port}"


def parse_ads_url(url: str) -> AdsAddress:
    """Parse ``ads://AMS_NET_ID:AMS_PORT@HOST[:TCP_PORT]``.

    Raises
    ------
    ConfigError
        Naming the part that is wrong.

    Examples
    --------
    >>> parse_ads_url("ads://127.0.0.1.1.1:851@127.0.0.1:48900")
    AdsAddress(net_id='127.0.0.1.1.1', ams_port=851, host='127.0.0.1', tcp_port=48900)
    """
    form = "ads://AMS_NET_ID:AMS_PORT@HOST[:TCP_PORT], e.g. ads://5.80.201.232.1.1:851@192.168.1.10"
    if not isinstance(url, str) or not url.startswith("ads://"):
        raise ConfigError(f"robot address {url!r} is not an ADS URL: expected {form}")
    m = re.fullmatch(r"ads://([^:@/]*):([^@/]*)@([^:/]*)(?::([^/]*))?", url.strip())
    if m is None:
        raise ConfigError(f"robot address {url!r} is malformed: expected {form}")
    net_id, ams_port, host, tcp_port = m.groups()
    parts = net_id.split(".")
    if len(parts) != 6 or not all(p.isdigit() and int(p) <= 255 for p in parts):
        raise ConfigError(f"AMS net id {net_id!r} in {url!r} must be six numbers 0..255 joined by dots "
                          "(e.g. 5.80.201.232.1.1)")
    if not ams_port.isdigit() or not 1 <= int(ams_port) <= 65535:
        raise ConfigError(f"AMS port {ams_port!r} in {url!r} must be a number 1..65535 "
                          "(TwinCAT 3 PLC: 851)")
    if not host:
        raise ConfigError(f"host missing in {url!r}: expected {form}")
    if tcp_port is not None and (not tcp_port.isdigit() or not 1 <= int(tcp_port) <= 65535):
        raise ConfigError(f"TCP port {tcp_port!r} in {url!r} must be a number 1..65535 (TwinCAT: 48898)")
    return AdsAddress(net_id, int(ams_port), host, int(tcp_port) if tcp_port else DEFAULT_TCP_PORT)


@dataclass(frozen=True)
class PlcStatus:
    """One consistent reading of the PLC's side of the interface (one ADS sum read)."""

    joints: np.ndarray
    ack_id: int
    busy: bool
    done: bool
    error: bool
    error_id: int
    error_text: str
    expected_s: float
    moving: bool
    homed: np.ndarray
    estop_latched: bool
    drive_fault: int
    watchdog: int


def _ads_code(exc: BaseException) -> int | None:
    return getattr(exc, "err_code", None)


def _translate(exc: BaseException, what: str) -> DriverError:
    """An ADS or socket failure as a trusbot driver error carrying the ADS error code."""
    code = _ads_code(exc)
    if code is not None:
        text = _LINK_ERRORS.get(code)
        if text is not None:
            return DriverConnectionError(f"{what}: link to the PLC lost: ADS error {code} "
                                         f"(0x{code:X}, {text})")
        return DriverError(f"{what}: ADS error {code} (0x{code:X}): {exc}")
    if isinstance(exc, (OSError, RuntimeError)):  # adslib's port or socket gone
        return DriverConnectionError(f"{what}: link to the PLC lost: {type(exc).__name__}: {exc}")
    return DriverError(f"{what}: the PLC's reply cannot be read ({type(exc).__name__}: {exc})")


def _plc_error(command: str, status: PlcStatus) -> Exception:
    """The exception for a PLC refusal or a command that ended in a fault."""
    try:
        label = PlcError(status.error_id).name
    except ValueError:
        label = "UNKNOWN"
    msg = f"PLC: {command} failed (error {status.error_id} {label}): {status.error_text}"
    if status.error_id == PlcError.ESTOP_LATCHED:
        return EmergencyStopError(msg)
    if status.error_id in (PlcError.DRIVE_FAULT, PlcError.HOMING_SWITCH, PlcError.WATCHDOG,
                           PlcError.MECHANISM):
        return HardwareFault(msg)
    return InterlockError(msg)


class AdsRobot:
    """A :class:`~trusbot.driver.RobotDriver` for the robot's TwinCAT PLC over ADS.

    Parameters
    ----------
    address : str or AdsAddress
        ``ads://AMS_NET_ID:AMS_PORT@HOST[:TCP_PORT]``.
    geometry : RobotGeometry
        Whose joint limits :func:`~trusbot.safety.check_move` enforces.
    request_timeout_s : float
        How long one ADS request may wait for its reply.
    ack_timeout_s : float
        How long the PLC may take to acknowledge a command (a few PLC cycles).
    move_margin_s : float
        Added to a move's expected duration before :meth:`wait` times out.
    homing_timeout_s : float
        How long homing may take (the PLC cannot know before: a switch search).
    watchdog_period_s, watchdog_timeout_s : float
        How often trusbot counts its watchdog up; how long the PLC's may stand still.
    """

    def __init__(self, address: str | AdsAddress, geometry: RobotGeometry = RobotGeometry(), *,
                 request_timeout_s: float = 1.0, ack_timeout_s: float = 1.0,
                 move_margin_s: float = 2.0, homing_timeout_s: float = 120.0,
                 watchdog_period_s: float = 0.1, watchdog_timeout_s: float = 1.0) -> None:
        try:
            import pyads
        except ImportError:  # pragma: no cover - the extra is installed by make test
            raise ConfigError("the ADS driver needs pyads: pip install 'trusbot[hardware]'") from None
        self._pyads = pyads
        self.address = address if isinstance(address, AdsAddress) else parse_ads_url(address)
        self._geometry = geometry
        self.request_timeout_s = request_timeout_s
        self.ack_timeout_s = ack_timeout_s
        self.move_margin_s = move_margin_s
        self.homing_timeout_s = homing_timeout_s
        self.watchdog_period_s = watchdog_period_s
        self.watchdog_timeout_s = watchdog_timeout_s
        self._lock = threading.RLock()
        self._conn: Any = None
        self._handles: dict[str, int] = {}
        self._cmd_id = 0
        self._move_id: int | None = None
        self._move_deadline = 0.0
        self._link_fault: str | None = None
        self._estop_requested = False
        self._wd_count = 0
        self._wd_plc_last: int | None = None
        self._wd_plc_changed = time.monotonic()
        self._closing = threading.Event()
        self._connect()
        self._watchdog = threading.Thread(target=self._watchdog_loop, daemon=True,
                                          name=f"ads-watchdog-{self.address.url}")
        self._watchdog.start()

    # ------------------------------------------------------------------ the link
    def _connect(self) -> None:
        pyads = self._pyads
        a = self.address
        with self._lock:
            conn = pyads.Connection(a.net_id, a.ams_port, a.route_ip)
            try:
                conn.open()
                conn.set_timeout(int(self.request_timeout_s * 1000))
                version = conn.read_by_name(name("nInterfaceVersion"), pyads.PLCTYPE_UDINT)
                handles = {v: conn.get_handle(name(v)) for v in
                           ("aTargetPos", "nAxisMask", "nCmdWord", "nCmdId", "bEStop", "nWatchdogTrusbot",
                            "nWatchdogPlc", "aActualPos")}
                cmd_id = conn.read_by_name(name("nAckId"), pyads.PLCTYPE_UDINT)
                resolution = conn.read_by_name(name("aResolution"), pyads.PLCTYPE_LREAL * AXES)
            except Exception as exc:  # pyads raises ADSError, RuntimeError, OSError
                try:
                    conn.close()
                except Exception:
                    pass
                raise _translate(exc, f"cannot open {a.url}") from None
            if version != INTERFACE_VERSION:
                conn.close()
                raise DriverError(f"{a.url}: the PLC implements interface version {version}, "
                                  f"this trusbot needs {INTERFACE_VERSION} (docs/plc-interface.md)")
            resolution = np.asarray(resolution, float)
            if resolution.shape != (AXES,) or not np.all(np.isfinite(resolution) & (resolution >= 0)):
                conn.close()
                raise DriverError(f"{a.url}: the PLC's aResolution {resolution.tolist()} is not "
                                  f"{AXES} finite counts >= 0 (docs/plc-interface.md)")
            self._resolution = resolution
            self._conn, self._handles, self._cmd_id = conn, handles, int(cmd_id)
            self._wd_plc_last, self._wd_plc_changed = None, time.monotonic()

    @property
    def resolution(self) -> np.ndarray:
        """One encoder count per axis, rad or mm, as the PLC reports it (``aResolution``), (8,)."""
        return self._resolution.copy()

    def reconnect(self) -> None:
        """Reopen the link to the PLC. Faults stay: :meth:`reset` and :meth:`home` before moving."""
        with self._lock:
            self._drop_connection()
            self._connect()

    def _drop_connection(self) -> None:
        conn, self._conn = self._conn, None
        if conn is not None:
            try:
                conn.close()
            except Exception:
                pass

    def _io(self, what: str, fn, *args, **kwargs):
        """One ADS request under the lock; failures become driver errors with the ADS code."""
        with self._lock:
            if self._conn is None:
                raise DriverConnectionError(f"{what}: not connected to {self.address.url}: reconnect()")
            try:
                return fn(*args, **kwargs)
            except Exception as exc:
                err = _translate(exc, what)
                if isinstance(err, DriverConnectionError):
                    self._link_fault = str(err)
                raise err from None

    def _write(self, short: str, value, plc_type) -> None:
        self._io(f"writing {name(short)}", self._conn_write, short, value, plc_type)

    def _conn_write(self, short, value, plc_type) -> None:
        self._conn.write_by_name("", value, plc_type, handle=self._handles[short])

    def status(self) -> PlcStatus:
        """Read the PLC's side of the interface in one ADS sum read."""
        values = self._io("reading the PLC status", lambda: self._conn.read_list_by_name(
            [name(s) for s in _STATUS]))
        v = {s: values[name(s)] for s in _STATUS}
        for s, value in v.items():  # a sum read reports a failed variable as its error text
            if isinstance(value, str) and s != "sErrorText":
                raise DriverError(f"reading {name(s)}: the PLC answered {value!r} "
                                  "(does it implement docs/plc-interface.md?)")
        return PlcStatus(np.asarray(v["aActualPos"], float).reshape(AXES), int(v["nAckId"]),
                         bool(v["bBusy"]), bool(v["bDone"]), bool(v["bError"]), int(v["nErrorId"]),
                         str(v["sErrorText"]), float(v["fExpectedDurationS"]), bool(v["bMoving"]),
                         np.asarray(v["aHomed"], bool).reshape(AXES), bool(v["bEStopLatched"]),
                         int(v["nDriveFault"]), int(v["nWatchdogPlc"]))

    # ------------------------------------------------------------------ the watchdog
    def _watchdog_loop(self) -> None:
        pyads = self._pyads
        while not self._closing.wait(self.watchdog_period_s):
            with self._lock:
                if self._conn is None:
                    continue
                self._wd_count = self._wd_count % 0xFFFFFFFF + 1
                try:
                    self._write("nWatchdogTrusbot", self._wd_count, pyads.PLCTYPE_UDINT)
                    plc = self._io("reading nWatchdogPlc", self._conn.read_by_name, "",
                                   pyads.PLCTYPE_UDINT, handle=self._handles["nWatchdogPlc"])
                except DriverError:
                    continue
                now = time.monotonic()
                if plc != self._wd_plc_last:
                    self._wd_plc_last, self._wd_plc_changed = plc, now
                elif now - self._wd_plc_changed > self.watchdog_timeout_s and self._link_fault is None:
                    self._link_fault = (f"the PLC's watchdog counter has not changed for "
                                        f"{now - self._wd_plc_changed:.2f} s (limit "
                                        f"{self.watchdog_timeout_s:.2f} s): the PLC task is not running")

    # ------------------------------------------------------------------ commands
    def _command(self, word: Command, *, target: np.ndarray | None = None, mask: int | None = None) -> PlcStatus:
        """Send a command and wait for the PLC's acknowledgement; raise if it refused."""
        pyads = self._pyads
        with self._lock:
            if target is not None:
                self._write("aTargetPos", [float(x) for x in target], pyads.PLCTYPE_LREAL * AXES)
            if mask is not None:
                self._write("nAxisMask", mask, pyads.PLCTYPE_UDINT)
            self._write("nCmdWord", int(word), pyads.PLCTYPE_UDINT)
            self._cmd_id = self._cmd_id % 0xFFFFFFFF + 1
            cmd_id = self._cmd_id
            self._write("nCmdId", cmd_id, pyads.PLCTYPE_UDINT)  # last: the PLC starts on its change
        deadline = time.monotonic() + self.ack_timeout_s
        while True:
            s = self.status()
            if s.ack_id == cmd_id:
                break
            if time.monotonic() > deadline:
                raise DriverTimeoutError(
                    f"PLC did not acknowledge command {cmd_id} ({word.name}) within "
                    f"{self.ack_timeout_s:.2f} s (nAckId = {s.ack_id}): nothing assumed done")
            time.sleep(_POLL_S)
        if s.error:
            raise _plc_error(word.name, s)
        return s

    def _check_ready(self, what: str) -> PlcStatus:
        if self._link_fault is not None:
            raise HardwareFault(f"{what} refused: {self._link_fault}; reconnect() if needed, "
                                "then reset() and home()")
        s = self.status()
        if s.estop_latched or self._estop_requested:
            raise EmergencyStopError(f"{what} refused: the emergency stop is latched: reset() and home() first")
        if s.drive_fault:
            raise HardwareFault(f"{what} refused: drive fault word 16#{s.drive_fault:X} "
                                f"({s.error_text or 'see the PLC'}): reset() and home() first")
        return s

    def home(self, *, wait: bool = True) -> None:
        """Home all axes (the PLC retracts the needle first); see :class:`~trusbot.driver.RobotDriver`."""
        self._check_ready("homing")
        s = self._command(Command.HOME, mask=(1 << AXES) - 1)
        self._move_id = self._cmd_id
        self._move_deadline = time.monotonic() + max(s.expected_s + self.move_margin_s, self.homing_timeout_s)
        if not wait:
            return
        self.wait()
        if not self.homed:
            raise HardwareFault("homing ended but the PLC does not report every axis homed")

    def move_joints(self, target: np.ndarray, *, wait: bool = True) -> float:
        target = np.asarray(target, float).reshape(AXES)
        s = self._check_ready("move")
        if not s.homed.all():
            retraction = (np.all(np.abs(target[:7] - s.joints[:7]) <= 1e-12)
                          and target[7] <= max(s.joints[7], INSERTED_TOLERANCE_MM))
            if not retraction:
                raise InterlockError("move refused: the robot is not homed: call home() first "
                                     "(only a needle retraction may move before)")
        check_move(s.joints, target, self._geometry, self._resolution)
        s = self._command(Command.MOVE, target=target)
        self._move_id = self._cmd_id
        self._move_deadline = time.monotonic() + s.expected_s + self.move_margin_s
        if wait:
            self.wait()
        return s.expected_s

    def read_joints(self) -> np.ndarray:
        values = self._io("reading aActualPos", lambda: self._conn.read_by_name(
            "", self._pyads.PLCTYPE_LREAL * AXES, handle=self._handles["aActualPos"]))
        return np.asarray(values, float).reshape(AXES)

    def is_moving(self) -> bool:
        return self.status().moving

    def wait(self, timeout_s: float | None = None) -> None:
        if self._move_id is None:
            return
        deadline = self._move_deadline if timeout_s is None else time.monotonic() + timeout_s
        allowed_s = max(0.0, deadline - time.monotonic())
        move_id = self._move_id
        while True:
            if self._link_fault is not None:
                self._move_id = None
                raise HardwareFault(f"move {move_id} not confirmed: {self._link_fault}")
            s = self.status()
            if s.ack_id != move_id:  # another command took over (a stop, a new move)
                self._move_id = None
                return
            if s.error:
                self._move_id = None
                raise _plc_error(f"command {move_id}", s)
            if s.done and not s.busy:
                self._move_id = None
                return
            if time.monotonic() > deadline:
                self._move_id = None
                try:
                    self.stop()
                except DriverError:
                    pass
                raise DriverTimeoutError(
                    f"the PLC did not report command {move_id} done within "
                    f"{allowed_s:.2f} s; "
                    "a stop was sent and the position is not assumed reached")
            time.sleep(_POLL_S)

    def stop(self) -> None:
        self._command(Command.STOP)
        self._move_id = None

    def emergency_stop(self) -> None:
        """Set ``bEStop`` and confirm that the PLC latched it (DriverTimeoutError if not)."""
        self._estop_requested = True
        self._write("bEStop", True, self._pyads.PLCTYPE_BOOL)
        self._move_id = None
        deadline = time.monotonic() + self.ack_timeout_s
        while not self.status().estop_latched:
            if time.monotonic() > deadline:
                raise DriverTimeoutError(f"the PLC did not latch the emergency stop within "
                                         f"{self.ack_timeout_s:.2f} s")
            time.sleep(_POLL_S)

    def reset(self) -> None:
        """Release the emergency stop, clear the PLC's faults and the driver's link fault."""
        self._write("bEStop", False, self._pyads.PLCTYPE_BOOL)
        self._command(Command.RESET)
        self._estop_requested = False
        with self._lock:
            self._link_fault = None
            self._wd_plc_last, self._wd_plc_changed = None, time.monotonic()

    def close(self) -> None:
        """Stop the robot if it moves, set the watchdog to 0 (left cleanly), release the link."""
        self._closing.set()
        with self._lock:
            if self._conn is not None:
                try:
                    if self._link_fault is None and self.status().moving:
                        self.stop()
                    # 0: trusbot has left cleanly; the PLC holds the axes, no watchdog fault
                    self._write("nWatchdogTrusbot", 0, self._pyads.PLCTYPE_UDINT)
                except DriverError:
                    pass
            self._drop_connection()
        if self._watchdog.is_alive() and threading.current_thread() is not self._watchdog:
            self._watchdog.join(timeout=2.0)

    def __enter__(self) -> AdsRobot:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ state
    @property
    def geometry(self) -> RobotGeometry:
        return self._geometry

    @property
    def homed(self) -> bool:
        return bool(self.status().homed.all())

    @property
    def estop_latched(self) -> bool:
        return self._estop_requested or self.status().estop_latched

    @property
    def fault(self) -> str | None:
        """The link fault, the PLC's drive fault, or ``None``; never raises (a lost link is a fault)."""
        if self._link_fault is not None:
            return self._link_fault
        try:
            s = self.status()
        except DriverError as exc:
            return str(exc)
        if s.drive_fault:
            return f"drive fault word 16#{s.drive_fault:X}: {s.error_text}"
        return None

"""The TwinCAT ADS driver: :class:`AdsRobot` drives the robot's PLC through pyads.

The PLC implements ``docs/plc-interface.md`` (:mod:`trusbot.drivers.plc_interface`);
this driver is trusbot's side of it. What it guarantees (DESIGN.md §9):

- every move is checked by :func:`trusbot.safety.check_move` against the encoder
  positions before it is sent, and refused (nothing sent) when a rule breaks;
- **arrival is measured, never assumed**: a move or homing is done only when
  ``nAckId`` is its command's id, the PLC says done (``bDone``, not ``bBusy``) and
  the encoders read the target within ``arrival_counts`` encoder counts (homing: every
  axis homed, the needle out). A stop on the PLC's side (the panel), a STOP from a
  second ADS client (an HMI), a command that ended neither done nor in error, ``bDone``
  with the encoders elsewhere, no acknowledgement, or no end within trusbot's own bound
  (:class:`~trusbot.drivers.robot_driver.MotionBounds`: the move's length at the axes' speeds, never
  ``fExpectedDurationS``) each raise an error that names the cause;
- **readings are checked before they are believed**: every status read goes through
  :func:`trusbot.safety.check_reading` (NaN, inf, beyond the limits), an axis that should
  move but reads the same for ``frozen_s`` while the PLC says busy is frozen, and
  ``fExpectedDurationS`` must be finite, >= 0 and within trusbot's bound;
- **every detected fault stops motion first**: STOP is sent (``bEStop`` if even STOP
  is not acknowledged), then the fault is latched (:attr:`AdsRobot.fault`) and raised;
  nothing moves again until :meth:`AdsRobot.reset` and :meth:`AdsRobot.home`. How long
  each stop took is kept in :attr:`AdsRobot.stops` (:class:`StopRecord`);
- a monitor thread counts ``nWatchdogTrusbot`` up every 0.1 s, watches the PLC's
  counter, and watches the move under way even when nobody waits for it;
- **links come back**: a lost link (:class:`~trusbot.errors.DriverLinkError`, ADS error
  -1 and socket errors included) is a latched fault; the monitor reconnects by itself
  with backoff and, if a move or homing was under way, sends STOP as soon as it can.
  A PLC never reached is :class:`~trusbot.errors.PlcUnreachableError` ("cannot reach
  the PLC at ads://NETID:PORT@HOST:TCP_PORT");
- requests are retried on an ADS reply timeout (all are idempotent); the reply timeout
  is a parameter (``request_timeout_s``, default 1 s, ``retries`` 2);
- the ADS library's own log lines (``Socket(): connect failed`` ...) never reach standard
  error by themselves: the command line routes them into the ``trusbot.ads.library`` logger
  (:mod:`trusbot.drivers.adslib_log`, shown with ``-v``); elsewhere they are silenced unless
  the ``trusbot.ads`` logger is enabled at INFO. The driver logs each ADS failure it meets
  there too, with its code.

Requires the ``hardware`` extra (``pip install 'trusbot[hardware]'``, pyads).
"""

from __future__ import annotations

import logging
import math
import re
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .robot_driver import MotionBounds
from ..errors import (ConfigError, DriverError, DriverLinkError, DriverTimeoutError,
                      EmergencyStopError, HardwareFault, InterlockError, MoveNotArrivedError,
                      PlcUnreachableError, ReadingFault, TrusbotError)
from ..params import JOINT_NAMES, RobotGeometry
from ..safety import check_move, check_reading, check_unhomed_move, needle_inserted
from .adslib_log import library_log_level, sync_library_log
from .plc_interface import AXES, INTERFACE_VERSION, Command, PlcError, name

__all__ = ["AdsAddress", "AdsRobot", "PlcStatus", "StopRecord", "parse_ads_url"]

log = logging.getLogger("trusbot.ads")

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
_MONITOR_S = 0.02
_ADS_TIMEOUT = 0x745


@dataclass(frozen=True)
class AdsAddress:
    """Where the PLC is: AMS net id and port, and the host (with its AMS/TCP port).

    ``ads://AMS_NET_ID:AMS_PORT@HOST[:TCP_PORT]``, e.g. ``ads://5.80.201.232.1.1:851@192.168.1.10``
    (TwinCAT 3's PLC runtime is AMS port 851; the AMS/TCP port defaults to 48898).

    Attributes
    ----------
    net_id : str
        AMS net id, six numbers 0..255 joined by dots.
    ams_port : int
        AMS port of the PLC runtime (TwinCAT 3: 851).
    host : str
        Host name or IP address of the PLC.
    tcp_port : int
        AMS/TCP port (48898 by default).
    url : str
        The address as ``ads://…``, its TCP port written only when it is not the default.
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
    def full_url(self) -> str:
        """The URL with its TCP port always written (what messages name).

        Returns
        -------
        str
            ``ads://NET_ID:AMS_PORT@HOST:TCP_PORT``.
        """
        return f"ads://{self.net_id}:{self.ams_port}@{self.host}:{self.tcp_port}"

    @property
    def route_ip(self) -> str:
        """What the ADS router connects to: ``HOST`` or ``HOST:TCP_PORT``.

        Returns
        -------
        str
            ``HOST`` for the default TCP port, else ``HOST:TCP_PORT``.
        """
        return self.host if self.tcp_port == DEFAULT_TCP_PORT else f"{self.host}:{self.tcp_port}"


def parse_ads_url(url: str) -> AdsAddress:
    """Parse ``ads://AMS_NET_ID:AMS_PORT@HOST[:TCP_PORT]``.

    Parameters
    ----------
    url : str
        The robot address; trailing white space is ignored, a leading one refused.

    Returns
    -------
    AdsAddress
        Its parts; the TCP port is 48898 when the URL gives none. The host is not resolved.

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


@dataclass(frozen=True)
class StopRecord:
    """One fault that stopped the robot: when it was detected and when the STOP got through.

    Attributes
    ----------
    reason : str
    detected : float
        ``time.monotonic()`` when the driver detected the fault, s.
    stop_written : float or None
        When the STOP command's id was written (None: the link was down).
    stop_acked : float or None
        When the PLC acknowledged the STOP (None: it did not; ``bEStop`` was set instead).
    """

    reason: str
    detected: float
    stop_written: float | None
    stop_acked: float | None


@dataclass
class _Watch:
    """A MOVE or HOME under way, watched until it ends."""

    cmd_id: int
    word: Command
    start: np.ndarray
    target: np.ndarray | None  # None: homing
    bound_s: float
    sent: float
    acked: bool = False
    still_before: bool = False  # no axis moved when it was sent: motion before its ACK is its own
    last_q: np.ndarray | None = None
    last_change: np.ndarray = field(default_factory=lambda: np.zeros(AXES))


def _ads_code(exc: BaseException) -> int | None:
    return getattr(exc, "err_code", None)


def _is_link_failure(exc: BaseException) -> bool:
    """Whether an ADS or socket failure means the link, not the request, failed."""
    code = _ads_code(exc)
    if code is not None:
        # -1 and other negative codes: adslib's socket gone; >= 0x2700: a socket error (WSA*)
        return code in _LINK_ERRORS or code < 0 or code >= 0x2700
    return isinstance(exc, (OSError, RuntimeError))


def _translate(exc: BaseException, what: str, url: str) -> DriverError:
    """An ADS or socket failure as a trusbot driver error carrying the ADS error code."""
    code = _ads_code(exc)
    if _is_link_failure(exc):
        detail = (f"ADS error {code} (0x{code & 0xFFFFFFFF:X}, {_LINK_ERRORS.get(code, 'connection broken')})"
                  if code is not None else f"{type(exc).__name__}: {exc}")
        return DriverLinkError(f"{what}: link to the PLC at {url} lost: {detail}")
    if code is not None:
        return DriverError(f"{what}: ADS error {code} (0x{code:X}): {exc}")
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
    if status.error_id == PlcError.STOPPED:
        return MoveNotArrivedError(msg + "; the position is not assumed reached", command_id=status.ack_id,
                                   cause="stopped on the PLC's side (its panel)")
    if status.error_id in (PlcError.DRIVE_FAULT, PlcError.HOMING_SWITCH, PlcError.WATCHDOG,
                           PlcError.MECHANISM):
        return HardwareFault(msg)
    return InterlockError(msg)


class AdsRobot:
    """A :class:`~trusbot.drivers.robot_driver.RobotDriver` for the robot's TwinCAT PLC over ADS.

    Parameters
    ----------
    address : str or AdsAddress
        ``ads://AMS_NET_ID:AMS_PORT@HOST[:TCP_PORT]``.
    geometry : RobotGeometry
        Whose joint limits :func:`~trusbot.safety.check_move` enforces.
    request_timeout_s : float
        How long one ADS request may wait for its reply, s. A request is tried again
        ``retries`` times on a reply timeout (ADS error 1861) before the link counts as lost:
        every request of this driver is idempotent (reads; writes of absolute values, the
        command id last), so a loaded machine's slow reply costs time, not the collection.
        A link whose socket is gone (ADS error -1) is lost after one timeout.
    ack_timeout_s : float
        How long the PLC may take to acknowledge a command (a few PLC cycles), s.
    bounds : MotionBounds
        trusbot's own bound of a move's and homing's duration.
    move_margin_s : float, optional
        Shortcut for ``bounds.margin_s``.
    watchdog_period_s, watchdog_timeout_s : float
        How often trusbot counts its watchdog up; how long the PLC's may stand still, s.
    frozen_s : float
        How long an axis that should move may read the same while the PLC says busy, s.
    arrival_counts : float
        How many encoder counts from its target an axis may stop and count as arrived.
    retries : int
        How many times a request that timed out is tried again (see ``request_timeout_s``);
        taken as ``int(retries)``, not otherwise checked.
    reconnect_max_s : float
        Longest wait between two reconnection attempts (backoff from 0.1 s, doubling), s.
    """

    def __init__(self, address: str | AdsAddress, geometry: RobotGeometry = RobotGeometry(), *,
                 request_timeout_s: float = 1.0, ack_timeout_s: float = 2.0,
                 bounds: MotionBounds = MotionBounds(), move_margin_s: float | None = None,
                 watchdog_period_s: float = 0.1, watchdog_timeout_s: float = 1.0, frozen_s: float = 1.0,
                 arrival_counts: float = 1.0, retries: int = 2, reconnect_max_s: float = 2.0) -> None:
        try:
            import pyads
        except ImportError:  # pragma: no cover - the extra is installed by make test
            raise ConfigError("the ADS driver needs pyads: pip install 'trusbot[hardware]'") from None
        for label, value in (("request_timeout_s", request_timeout_s), ("ack_timeout_s", ack_timeout_s),
                             ("watchdog_period_s", watchdog_period_s), ("watchdog_timeout_s", watchdog_timeout_s),
                             ("frozen_s", frozen_s), ("arrival_counts", arrival_counts),
                             ("reconnect_max_s", reconnect_max_s)):
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"{label} = {value} must be a finite number > 0")
        library_log_level(log)
        self._pyads = pyads
        self.address = address if isinstance(address, AdsAddress) else parse_ads_url(address)
        self._geometry = geometry
        if move_margin_s is not None:
            bounds = MotionBounds(bounds.speeds, bounds.factor, move_margin_s)
        self.bounds = bounds
        self.request_timeout_s = request_timeout_s
        self.ack_timeout_s = ack_timeout_s
        self.watchdog_period_s = watchdog_period_s
        self.watchdog_timeout_s = watchdog_timeout_s
        self.frozen_s = frozen_s
        self.arrival_counts = arrival_counts
        self.retries = int(retries)
        self.reconnect_max_s = reconnect_max_s
        self._lock = threading.RLock()
        self._conn: Any = None
        self._handles: dict[str, int] = {}
        self._cmd_id = 0
        self._own_ids: deque[int] = deque(maxlen=64)
        self._seen_ack: int | None = None
        self._watch: _Watch | None = None
        self._outcome: tuple[int, Exception | None, bool] | None = None  # (id, error, told)
        self._fault: str | None = None
        self._stop_when_back = False
        self._stopping = False
        self._estop_requested = False
        self._wd_count = 0
        self._wd_written = 0.0
        self._wd_plc_last: int | None = None
        self._wd_plc_changed = time.monotonic()
        self._reconnect_delay = 0.1
        self._reconnect_at = 0.0
        self.stops: list[StopRecord] = []
        self._closing = threading.Event()
        self._connect(first=True)
        self._monitor = threading.Thread(target=self._monitor_loop, daemon=True,
                                         name=f"ads-monitor-{self.address.url}")
        self._monitor.start()

    # ------------------------------------------------------------------ the link
    def _connect(self, *, first: bool = False) -> None:
        pyads = self._pyads
        a = self.address
        url = a.full_url
        with self._lock:
            conn = pyads.Connection(a.net_id, a.ams_port, a.route_ip)
            try:
                conn.open()
                conn.set_timeout(int(self.request_timeout_s * 1000))
                version = conn.read_by_name(name("nInterfaceVersion"), pyads.PLCTYPE_UDINT)
                handles = {v: conn.get_handle(name(v)) for v in
                           ("aTargetPos", "nAxisMask", "nCmdWord", "nCmdId", "bEStop", "nWatchdogTrusbot",
                            "nWatchdogPlc", "aActualPos")}
                cmd_id = conn.read_by_name(name("nCmdId"), pyads.PLCTYPE_UDINT)
                ack_id = conn.read_by_name(name("nAckId"), pyads.PLCTYPE_UDINT)
                resolution = conn.read_by_name(name("aResolution"), pyads.PLCTYPE_LREAL * AXES)
                plc_wd = conn.read_by_name(name("nWatchdogPlc"), pyads.PLCTYPE_UDINT)
            except Exception as exc:  # pyads raises ADSError, RuntimeError, OSError
                try:
                    conn.close()
                except Exception:
                    pass
                sync_library_log(0.5)  # the ADS library's lines about it first, then ours
                log.info("connecting to %s failed: %s", url, exc)
                if first or not _is_link_failure(exc):
                    err = _translate(exc, f"cannot reach the PLC at {url}", url)
                    if _is_link_failure(exc):
                        raise PlcUnreachableError(f"cannot reach the PLC at {url}: {str(err).split(' lost: ')[-1]}"
                                                  ) from None
                    raise err from None
                raise _translate(exc, f"reconnecting to {url}", url) from None
            if version != INTERFACE_VERSION:
                conn.close()
                raise DriverError(f"{url}: the PLC implements interface version {version}, "
                                  f"this trusbot needs {INTERFACE_VERSION} (docs/plc-interface.md)")
            resolution = np.asarray(resolution, float)
            if resolution.shape != (AXES,) or not np.all(np.isfinite(resolution) & (resolution >= 0)):
                conn.close()
                raise DriverError(f"{url}: the PLC's aResolution {resolution.tolist()} is not "
                                  f"{AXES} finite counts >= 0 (docs/plc-interface.md)")
            self._resolution = resolution
            self._conn, self._handles = conn, handles
            self._cmd_id = max(self._cmd_id, int(cmd_id), int(ack_id))
            self._seen_ack = int(ack_id)
            self._wd_plc_last, self._wd_plc_changed = int(plc_wd), time.monotonic()
        self._check_plc_alive_at_connect(int(plc_wd))

    def _check_plc_alive_at_connect(self, first_count: int) -> None:
        """A PLC whose task does not run is a fault from the start (not after the first moves)."""
        deadline = time.monotonic() + self.watchdog_timeout_s
        while time.monotonic() < deadline:
            try:
                count = self._io("reading nWatchdogPlc", lambda: self._conn.read_by_name(
                    "", self._pyads.PLCTYPE_UDINT, handle=self._handles["nWatchdogPlc"]), retry=True)
            except DriverError:
                return
            if count != first_count:
                return
            time.sleep(_POLL_S)
        self._latch(f"the PLC's watchdog counter stood still for {self.watchdog_timeout_s:.2f} s after "
                    "connecting: the PLC task is not running")

    @property
    def resolution(self) -> np.ndarray:
        """One encoder count per axis, rad or mm, as the PLC reports it (``aResolution``), (8,).

        Returns
        -------
        ndarray, shape (8,)
            ``JOINT_NAMES`` order, rad or mm; a copy, read from the PLC when connecting.
        """
        return self._resolution.copy()

    def reconnect(self) -> None:
        """Reopen the link to the PLC now (the monitor also does by itself). Faults stay:
        :meth:`reset` and :meth:`home` before moving."""
        with self._lock:
            self._drop_connection()
            self._connect()
            self._after_reconnect()

    def _after_reconnect(self) -> None:
        self._reconnect_delay = 0.1
        log.warning("link to the PLC at %s is back", self.address.full_url)
        if self._estop_requested:  # an emergency stop asked while the link was down: obeyed now
            try:
                self._write("bEStop", True, self._pyads.PLCTYPE_BOOL)
            except DriverError as exc:
                log.error("could not set bEStop after reconnecting: %s", exc)
        if self._stop_when_back:
            self._stop_when_back = False
            self._send_stop("the link came back after a loss during a move", time.monotonic())

    def _drop_connection(self) -> None:
        conn, self._conn = self._conn, None
        if conn is not None:
            try:
                conn.close()
            except Exception:
                pass

    @property
    def connected(self) -> bool:
        """Whether the link to the PLC is open now.

        Returns
        -------
        bool
            True while the driver holds an open ADS connection (no request is made).
        """
        return self._conn is not None

    def _io(self, what: str, fn, *args, retry: bool = True, **kwargs):
        """One ADS request under the lock; failures become driver errors with the ADS code.

        ``retry``: tried again on a reply timeout before the link counts as lost (idempotent).
        """
        with self._lock:
            for attempt in range(self.retries + 1 if retry else 1):
                if self._conn is None:
                    raise DriverLinkError(f"{what}: link to the PLC at {self.address.full_url} lost: "
                                          "reconnecting")
                try:
                    return fn(*args, **kwargs)
                except Exception as exc:
                    log.info("%s: %s (attempt %d)", what, exc, attempt + 1)
                    if retry and _ads_code(exc) == _ADS_TIMEOUT and attempt < self.retries:
                        continue
                    err = _translate(exc, what, self.address.full_url)
                    if isinstance(err, DriverLinkError):
                        self._link_lost(str(err))
                    raise err from None
            raise AssertionError("unreachable")  # pragma: no cover

    def _link_lost(self, reason: str) -> None:
        """The link failed: drop it, latch the fault, stop when it is back if a move was under way."""
        with self._lock:
            if self._conn is None:
                return
            self._drop_connection()
            now = time.monotonic()
            self._reconnect_delay, self._reconnect_at = 0.1, now + 0.1
            w = self._watch
            if w is not None:
                self._stop_when_back = True
                err: Exception = DriverLinkError(f"{reason}, during command {w.cmd_id} ({w.word.name}): "
                                                 "the robot will be stopped when the link is back; reset() and "
                                                 "home() before moving")
                self._end_watch(err)
                self._latch(str(err))
            else:
                self._latch(f"{reason}; reset() and home() before moving")
            self.stops.append(StopRecord(reason, now, None, None))
            log.error("%s", reason)

    def _write(self, short: str, value, plc_type) -> None:
        self._io(f"writing {name(short)}", self._conn_write, short, value, plc_type)

    def _conn_write(self, short, value, plc_type) -> None:
        self._conn.write_by_name("", value, plc_type, handle=self._handles[short])

    def status(self) -> PlcStatus:
        """Read the PLC's side of the interface in one ADS sum read (not checked: see :meth:`poll`).

        Returns
        -------
        PlcStatus
            The raw values (joints (8,) rad and mm as the encoders read them).

        Raises
        ------
        DriverError
            When the PLC answers a variable with an error text (it does not implement the
            interface); :class:`~trusbot.errors.DriverLinkError` when the link is lost.
        """
        values = self._io("reading the PLC status", lambda: self._conn.read_list_by_name(
            [name(s) for s in _STATUS]), retry=True)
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

    def poll(self) -> PlcStatus:
        """Read the status and check it (readings, watchdog, the move under way); raise a fault.

        Returns
        -------
        PlcStatus
            The reading, once checked.

        Raises
        ------
        ReadingFault, HardwareFault
            A reading that cannot be believed, a stale PLC watchdog (the robot was stopped).
        DriverLinkError
            The link is lost.
        """
        with self._lock:
            s = self.status()
            err = self._observe(s)
        if err is not None:
            raise err
        return s

    # ------------------------------------------------------------------ faults
    def _latch(self, reason: str) -> None:
        if self._fault is None:
            self._fault = reason

    def _fail(self, err: Exception, *, stop: bool = True) -> Exception:
        """A detected fault: stop first, then latch it and end the watched move with it."""
        detected = time.monotonic()
        with self._lock:
            if stop:
                self._send_stop(str(err), detected)
            self._latch(str(err))
            self._end_watch(err)
        log.error("fault: %s", err)
        return err

    def _send_stop(self, reason: str, detected: float) -> None:
        """STOP, acknowledged within ack_timeout_s; if not even that, bEStop (needs no handshake)."""
        if self._stopping:
            return
        self._stopping = True
        written = acked = None
        try:
            if self._conn is None:
                self._stop_when_back = True
                return
            cmd_id = self._send(Command.STOP)
            written = time.monotonic()
            deadline = written + self.ack_timeout_s
            while time.monotonic() < deadline:
                if self.status().ack_id == cmd_id:
                    acked = time.monotonic()
                    break
                time.sleep(_POLL_S)
            if acked is None:
                log.error("the PLC did not acknowledge the STOP: setting bEStop")
                self._estop_requested = True
                self._write("bEStop", True, self._pyads.PLCTYPE_BOOL)
        except DriverError as exc:
            log.error("could not stop the robot (%s): %s", reason, exc)
        finally:
            self._stopping = False
            self.stops.append(StopRecord(reason, detected, written, acked))

    def _end_watch(self, err: Exception | None, *, told: bool = False) -> None:
        w, self._watch = self._watch, None
        if w is not None:
            self._outcome = (w.cmd_id, err, told)

    def _observe(self, s: PlcStatus) -> Exception | None:
        """Check one status reading (under the lock); on a fault, stop and return the error."""
        now = time.monotonic()
        if s.watchdog != self._wd_plc_last:
            self._wd_plc_last, self._wd_plc_changed = s.watchdog, now
        elif now - self._wd_plc_changed > self.watchdog_timeout_s and (self._fault is None
                                                                        or self._watch is not None):
            return self._fail(HardwareFault(
                f"the PLC's watchdog counter has not changed for {now - self._wd_plc_changed:.2f} s "
                f"(limit {self.watchdog_timeout_s:.2f} s): the PLC task is not running; robot stopped"))
        try:
            check_reading(s.joints, self._geometry, what="the PLC's encoders")
        except ReadingFault as exc:
            if self._fault is None or self._watch is not None:
                return self._fail(exc)
            return None
        if s.ack_id != self._seen_ack:
            self._seen_ack = s.ack_id
            if s.ack_id not in self._own_ids:
                err = self._foreign(s)
                if err is not None:
                    return err
        w = self._watch
        if w is None:
            return None
        if s.ack_id != w.cmd_id:
            return None  # not yet acknowledged (the commanding thread waits for it)
        if not w.acked:
            w.acked = True
            w.last_q, w.last_change = s.joints.copy(), np.full(AXES, now)
            bound = w.bound_s
            if not (math.isfinite(s.expected_s) and 0.0 <= s.expected_s <= bound) and not s.error:
                return self._fail(ReadingFault(
                    f"the PLC expects command {w.cmd_id} ({w.word.name}) to take {s.expected_s} s, not a "
                    f"duration trusbot believes (finite, >= 0, within its bound {bound:.2f} s): robot stopped",
                    variable="fExpectedDurationS", value=s.expected_s))
        if s.error:
            err = _plc_error(f"command {w.cmd_id} ({w.word.name})", s)
            if s.moving:  # the command ended in error but the axes go on: stop them first
                self._send_stop(str(err), time.monotonic())
            self._end_watch(err)
            return err
        if not s.busy:
            return self._ended(w, s)
        res = self._resolution
        assert w.last_q is not None
        changed = s.joints != w.last_q
        w.last_change[changed] = now
        w.last_q = s.joints.copy()
        if w.target is not None:
            should = (np.abs(w.target - w.start) > 2 * res) & (np.abs(w.target - s.joints) > 2 * res)
            stuck = should & (now - w.last_change > self.frozen_s)
            if stuck.any():
                k = int(np.flatnonzero(stuck)[0])
                return self._fail(ReadingFault(
                    f"the encoder of axis {k + 1} ({JOINT_NAMES[k]}) reads {s.joints[k]:.6g} unchanged for "
                    f"{now - w.last_change[k]:.2f} s while the PLC says command {w.cmd_id} is running, "
                    f"{abs(w.target[k] - s.joints[k]):.6g} from its target: frozen; robot stopped",
                    variable=f"aActualPos[{k + 1}]", value=float(s.joints[k])))
        elif s.moving and now - w.last_change.max() > self.frozen_s:
            return self._fail(ReadingFault(
                f"no encoder has changed for {now - w.last_change.max():.2f} s while the PLC says it is "
                f"moving (homing, command {w.cmd_id}): frozen; robot stopped", variable="aActualPos"))
        if now - w.sent > w.bound_s:
            return self._fail(DriverTimeoutError(
                f"the PLC did not report command {w.cmd_id} ({w.word.name}) done within {w.bound_s:.2f} s, "
                "trusbot's bound (the move's length at the axes' speeds, MotionBounds); a stop was sent and "
                "the position is not assumed reached"))
        return None

    def _ended(self, w: _Watch, s: PlcStatus) -> Exception | None:
        """The PLC says command ``w`` is no longer busy: did it arrive?"""
        q = s.joints
        if not s.done:
            err = MoveNotArrivedError(
                f"command {w.cmd_id} ({w.word.name}) ended neither done nor in error (bBusy, bDone and "
                f"bError FALSE) with the encoders at {_fmt(q)}: "
                + ("but bMoving says the axes still moved: a stop was sent" if s.moving
                   else "stopped on the PLC's side")
                + "; the position is not assumed reached", command_id=w.cmd_id, cause="ended not done")
            if s.moving:  # an end that is no stop of the axes: stop them first
                self._send_stop(str(err), time.monotonic())
            self._end_watch(err)
            return err
        if w.target is None:
            if s.homed.all() and not needle_inserted(q):
                self._end_watch(None)
                return None
            return self._fail(ReadingFault(
                f"the PLC reports homing (command {w.cmd_id}) done, but aHomed = {s.homed.astype(int).tolist()} "
                f"and the needle reads {q[7]:.4g} mm: the flags contradict each other; robot stopped",
                variable="bDone"))
        off = np.abs(q - w.target) - self.arrival_counts * self._resolution * (1 + 1e-6) - 1e-12
        if (off <= 0).all():
            self._end_watch(None)
            return None
        k = int(np.argmax(off / np.maximum(self._resolution, 1e-12)))
        return self._fail(ReadingFault(
            f"the PLC reports command {w.cmd_id} (MOVE) done, but the encoders read {JOINT_NAMES[k]} = "
            f"{q[k]:.6g}, {abs(q[k] - w.target[k]):.6g} from its target {w.target[k]:.6g} (allowed "
            f"{self.arrival_counts:g} count = {self.arrival_counts * self._resolution[k]:.3g}): bDone contradicts "
            "the encoders; robot stopped", variable="bDone", value=float(q[k])))

    def _foreign(self, s: PlcStatus) -> Exception | None:
        """The PLC took a command trusbot did not send: another ADS client (an HMI) commands it."""
        try:
            word_value = self._io("reading nCmdWord", lambda: self._conn.read_by_name(
                "", self._pyads.PLCTYPE_UDINT, handle=self._handles["nCmdWord"]), retry=True)
        except DriverError:
            word_value = -1
        try:
            word = Command(word_value).name
        except ValueError:
            word = f"word {word_value}"
        who = f"command {s.ack_id} ({word}) that trusbot did not send: another ADS client (an HMI?)"
        w = self._watch
        if word_value == Command.STOP:
            if w is not None:
                err = MoveNotArrivedError(
                    f"command {w.cmd_id} ({w.word.name}) was stopped by {who}, with the encoders at {_fmt(s.joints)}; "
                    "the position is not assumed reached", command_id=w.cmd_id, cause="STOP from another client")
                self._end_watch(err)
                return err
            return None
        return self._fail(HardwareFault(f"the PLC took {who}: robot stopped; reset() and home() before moving"))

    # ------------------------------------------------------------------ the monitor
    def _monitor_loop(self) -> None:
        pyads = self._pyads
        while not self._closing.wait(_MONITOR_S):
            try:
                with self._lock:
                    if self._closing.is_set():
                        return
                    if self._conn is None:
                        self._try_reconnect()
                        continue
                    now = time.monotonic()
                    if now - self._wd_written >= self.watchdog_period_s:
                        self._wd_count = self._wd_count % 0xFFFFFFFF + 1
                        self._write("nWatchdogTrusbot", self._wd_count, pyads.PLCTYPE_UDINT)
                        self._wd_written = now
                    self._observe(self.status())
            except DriverError:
                continue
            except Exception:  # never let the monitor die silently
                log.exception("ADS monitor")

    def _try_reconnect(self) -> None:
        now = time.monotonic()
        if now < self._reconnect_at:
            return
        try:
            self._connect()
        except DriverError as exc:
            self._reconnect_delay = min(2 * self._reconnect_delay, self.reconnect_max_s)
            self._reconnect_at = time.monotonic() + self._reconnect_delay
            log.info("reconnecting to %s: %s (next try in %.1f s)", self.address.full_url, exc,
                     self._reconnect_delay)
            return
        self._after_reconnect()

    # ------------------------------------------------------------------ commands
    def _send(self, word: Command, *, target: np.ndarray | None = None, mask: int | None = None) -> int:
        """Write a command (parameters, word, then a fresh id); return its id."""
        pyads = self._pyads
        with self._lock:
            current = self._io("reading nCmdId", lambda: self._conn.read_by_name(
                "", pyads.PLCTYPE_UDINT, handle=self._handles["nCmdId"]), retry=True)
            if target is not None:
                self._write("aTargetPos", [float(x) for x in target], pyads.PLCTYPE_LREAL * AXES)
            if mask is not None:
                self._write("nAxisMask", mask, pyads.PLCTYPE_UDINT)
            self._write("nCmdWord", int(word), pyads.PLCTYPE_UDINT)
            cmd_id = max(self._cmd_id, int(current), self._seen_ack or 0) % 0xFFFFFFFF + 1
            self._cmd_id = cmd_id
            self._own_ids.append(cmd_id)
            w = self._watch
            if w is not None and word != Command.STOP:
                self._end_watch(MoveNotArrivedError(
                    f"command {w.cmd_id} ({w.word.name}) was taken over by command {cmd_id} ({word.name})",
                    command_id=w.cmd_id, cause="taken over"), told=True)
            self._write("nCmdId", cmd_id, pyads.PLCTYPE_UDINT)  # last: the PLC starts on its change
            return cmd_id

    def _command(self, word: Command, *, target: np.ndarray | None = None, mask: int | None = None,
                 watch: _Watch | None = None) -> PlcStatus:
        """Send a command and wait for the PLC's acknowledgement; raise if it refused.

        No acknowledgement within ``ack_timeout_s`` is a fault: STOP is sent (the command
        may be running all the same), then :class:`~trusbot.errors.DriverTimeoutError`.
        """
        with self._lock:
            cmd_id = self._send(word, target=target, mask=mask)
            if watch is not None:
                watch.cmd_id, watch.sent = cmd_id, time.monotonic()
                self._watch = watch
        deadline = time.monotonic() + self.ack_timeout_s
        while True:
            with self._lock:
                s = self.status()
                err = self._observe(s)
                if err is not None:
                    raise err
                if s.ack_id == cmd_id:
                    break
                outcome = self._outcome
                if watch is not None and outcome is not None and outcome[0] == cmd_id:
                    # the monitor thread saw this command acknowledged and ended first
                    self._outcome = (cmd_id, outcome[1], True)
                    if outcome[1] is not None:
                        raise outcome[1]
                    return s
                if watch is None and 0 < (s.ack_id - cmd_id) % 0x100000000 < 0x80000000:
                    break  # taken, and a later command after it (another client's, a stop of a fault)
                w = self._watch
                if w is not None and w.cmd_id == cmd_id and w.still_before:
                    moved = np.abs(s.joints - w.start) > 2 * self._resolution
                    if moved.any():
                        k = int(np.flatnonzero(moved)[0])
                        raise self._fail(DriverTimeoutError(
                            f"PLC did not acknowledge command {cmd_id} ({word.name}) (nAckId = {s.ack_id}), "
                            f"but the axes move ({JOINT_NAMES[k]} {abs(s.joints[k] - w.start[k]):.4g} from where "
                            "it stood): a stop was sent, nothing is assumed done"))
                if time.monotonic() > deadline:
                    err = DriverTimeoutError(
                        f"PLC did not acknowledge command {cmd_id} ({word.name}) within "
                        f"{self.ack_timeout_s:.2f} s (nAckId = {s.ack_id}): it may be running all the same; "
                        "a stop was sent, nothing is assumed done")
                    if word == Command.STOP:
                        self._latch(str(err))
                        self._estop_requested = True
                        self._write("bEStop", True, self._pyads.PLCTYPE_BOOL)
                        self.stops.append(StopRecord(str(err), time.monotonic(), None, None))
                        raise err
                    raise self._fail(err)
            time.sleep(_POLL_S)
        if s.error:
            with self._lock:
                if self._watch is not None and self._watch.cmd_id == cmd_id:
                    self._end_watch(None, told=True)
            raise _plc_error(word.name, s)
        return s

    def _check_ready(self, what: str) -> PlcStatus:
        if self._fault is not None:
            raise HardwareFault(f"{what} refused: {self._fault}; reset() and home() first")
        if self._conn is None:
            raise DriverLinkError(f"{what} refused: link to the PLC at {self.address.full_url} lost")
        s = self.poll()
        if self._fault is not None:
            raise HardwareFault(f"{what} refused: {self._fault}; reset() and home() first")
        if s.estop_latched or self._estop_requested:
            raise EmergencyStopError(f"{what} refused: the emergency stop is latched: reset() and home() first")
        if s.drive_fault:
            raise HardwareFault(f"{what} refused: drive fault word 16#{s.drive_fault:X} "
                                f"({s.error_text or 'see the PLC'}): reset() and home() first")
        with self._lock:
            outcome = self._outcome
            if outcome is not None and outcome[1] is not None and not outcome[2]:
                self._outcome = (outcome[0], outcome[1], True)
                err = outcome[1]
                raise type(err)(f"{what} refused: the last move did not arrive and nobody was told: {err}") \
                    if isinstance(err, MoveNotArrivedError) else err
        return s

    def home(self, *, wait: bool = True) -> None:
        """Home all axes (the PLC retracts the needle first); see :class:`~trusbot.drivers.robot_driver.RobotDriver`.

        Parameters
        ----------
        wait : bool
            Return when homing has ended, and raise :class:`~trusbot.errors.HardwareFault` if
            the PLC then does not report every axis homed (True); or once the PLC has
            acknowledged the HOME command (False).
        """
        s = self._check_ready("homing")
        watch = _Watch(0, Command.HOME, s.joints.copy(), None, self.bounds.homing_s(self._geometry), 0.0,
                       still_before=not s.moving and self._watch is None)
        self._command(Command.HOME, mask=(1 << AXES) - 1, watch=watch)
        if not wait:
            return
        self.wait()
        if not self.homed:
            raise HardwareFault("homing ended but the PLC does not report every axis homed")

    def move_joints(self, target: np.ndarray, *, wait: bool = True) -> float:
        """Send a MOVE to ``target``; see :meth:`trusbot.drivers.robot_driver.RobotDriver.move_joints`.

        Before homing only a needle retraction is allowed (the other seven joints within
        1e-12 of where they are, the insertion not deeper than now).

        Parameters
        ----------
        target : array_like, 8 values
            Joints in ``JOINT_NAMES`` order, rad and mm, checked by
            :func:`~trusbot.safety.check_move` (one encoder count of tolerance).
        wait : bool
            Return when the move has arrived (True) or once the PLC acknowledged it (False).

        Returns
        -------
        float
            The PLC's ``fExpectedDurationS`` for this move, s, as it acknowledged it: for
            information only (the driver's own bound is ``bounds.move_s``).
        """
        target = np.asarray(target, float).reshape(AXES)
        s = self._check_ready("move")
        if not s.homed.all():
            check_unhomed_move(s.joints, target)
        check_move(s.joints, target, self._geometry, self._resolution)
        watch = _Watch(0, Command.MOVE, s.joints.copy(), target.copy(), self.bounds.move_s(s.joints, target), 0.0,
                       still_before=not s.moving and self._watch is None)
        s = self._command(Command.MOVE, target=target, watch=watch)
        if wait:
            self.wait()
        return s.expected_s

    def read_joints(self) -> np.ndarray:
        """Present joint values from the encoders, (8,), checked before they are returned.

        Raises :class:`~trusbot.errors.ReadingFault` (after a STOP) for a reading that
        cannot be a position of the robot.

        Returns
        -------
        ndarray, shape (8,)
            ``aActualPos``, ``JOINT_NAMES`` order, rad and mm.
        """
        values = self._io("reading aActualPos", lambda: self._conn.read_by_name(
            "", self._pyads.PLCTYPE_LREAL * AXES, handle=self._handles["aActualPos"]), retry=True)
        q = np.asarray(values, float).reshape(AXES)
        try:
            check_reading(q, self._geometry, what="the PLC's encoders")
        except ReadingFault as exc:
            raise self._fail(exc) from None
        return q

    def is_moving(self) -> bool:
        """True while the command under way has not ended (whatever ``bMoving`` says) or an axis
        moves. Faults found here are latched (:attr:`fault`) and the move's end is kept for
        :meth:`wait`; only a lost link raises.

        Returns
        -------
        bool
            True while a watched command is under way or the PLC's ``bMoving`` is set.
        """
        with self._lock:
            s = self.status()
            self._observe(s)
            return self._watch is not None or s.moving

    def wait(self, timeout_s: float | None = None) -> None:
        """Block until the watched command ends; see :meth:`trusbot.drivers.robot_driver.RobotDriver.wait`.

        Parameters
        ----------
        timeout_s : float or None
            The longest to wait, s, after which a STOP is sent and
            :class:`~trusbot.errors.DriverTimeoutError` raised. None: no deadline of its own;
            every status check (this loop's and the monitor thread's) still ends the command
            with a :class:`~trusbot.errors.DriverTimeoutError` at its :class:`MotionBounds` bound.
        """
        with self._lock:
            w = self._watch
            if w is None:
                return self._take_outcome(None)
            cmd_id = w.cmd_id
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            with self._lock:
                if self._watch is None or self._watch.cmd_id != cmd_id:
                    return self._take_outcome(cmd_id)
                try:
                    s = self.status()
                except DriverLinkError:
                    self._take_outcome(cmd_id)  # the move's own account of the loss
                    raise
                self._observe(s)
                if self._watch is None or self._watch.cmd_id != cmd_id:
                    return self._take_outcome(cmd_id)
                if deadline is not None and time.monotonic() > deadline:
                    raise self._fail(DriverTimeoutError(
                        f"the PLC did not report command {cmd_id} done within {timeout_s:.2f} s; "
                        "a stop was sent and the position is not assumed reached"))
            time.sleep(_POLL_S)

    def _take_outcome(self, waited_for: int | None) -> None:
        """Raise how the last watched command ended, unless it arrived.

        A caller that waited for command ``waited_for`` hears of its end whatever it was; one
        that waited for nothing hears only of an end nobody was told of (a stop this driver
        sent, or a move taken over by the next, is no news to its caller).
        """
        outcome = self._outcome
        if outcome is None:
            return
        cmd_id, err, told = outcome
        self._outcome = (cmd_id, err, True)
        if err is not None and (cmd_id == waited_for or not told):
            raise err

    def stop(self) -> None:
        """Controlled stop where the axes are; a move being waited for raises MoveNotArrivedError.

        With the link down it raises :class:`~trusbot.errors.DriverLinkError`, and the STOP is
        sent as soon as the link is back.
        """
        with self._lock:
            w = self._watch
            try:
                self._command(Command.STOP)
            except DriverLinkError:
                self._stop_when_back = True  # the request stands: STOP as soon as the link is back
                raise
            if w is not None and self._watch is w:
                self._end_watch(MoveNotArrivedError(
                    f"command {w.cmd_id} ({w.word.name}) was stopped by trusbot's stop(); the position is "
                    "not assumed reached", command_id=w.cmd_id, cause="stop()"), told=True)

    def emergency_stop(self) -> None:
        """Set ``bEStop`` and confirm that the PLC latched it (DriverTimeoutError if not).

        With the link down it raises :class:`~trusbot.errors.DriverLinkError`, and the
        request stands: ``bEStop`` is set as soon as the link is back.
        """
        self._estop_requested = True
        self._write("bEStop", True, self._pyads.PLCTYPE_BOOL)
        with self._lock:
            if self._watch is not None:
                self._end_watch(EmergencyStopError(
                    f"emergency stop during command {self._watch.cmd_id}: the robot stopped before its target"))
        deadline = time.monotonic() + self.ack_timeout_s
        while not self.status().estop_latched:
            if time.monotonic() > deadline:
                raise DriverTimeoutError(f"the PLC did not latch the emergency stop within "
                                         f"{self.ack_timeout_s:.2f} s")
            time.sleep(_POLL_S)

    def reset(self) -> None:
        """Release the emergency stop, clear the PLC's faults and the driver's latched fault."""
        if self._conn is None:
            raise DriverLinkError(f"reset refused: link to the PLC at {self.address.full_url} lost "
                                  "(reconnecting)")
        self._write("bEStop", False, self._pyads.PLCTYPE_BOOL)
        self._command(Command.RESET)
        with self._lock:
            self._estop_requested = False
            self._fault = None
            self._outcome = None
            self._watch = None
            self._wd_plc_last, self._wd_plc_changed = None, time.monotonic()

    def close(self) -> None:
        """Stop the robot if it moves, set the watchdog to 0 (left cleanly), release the link."""
        self._closing.set()
        with self._lock:
            if self._conn is not None:
                try:
                    if self._watch is not None or self.status().moving:
                        self.stop()
                    # 0: trusbot has left cleanly; the PLC holds the axes, no watchdog fault
                    self._write("nWatchdogTrusbot", 0, self._pyads.PLCTYPE_UDINT)
                except DriverError:
                    pass
            self._drop_connection()
        if self._monitor.is_alive() and threading.current_thread() is not self._monitor:
            self._monitor.join(timeout=2.0)

    def __enter__(self) -> AdsRobot:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ state
    @property
    def geometry(self) -> RobotGeometry:
        """The geometry given when the driver was made.

        Returns
        -------
        RobotGeometry
            Whose joint limits :func:`~trusbot.safety.check_move` enforces.
        """
        return self._geometry

    @property
    def homed(self) -> bool:
        """Whether the PLC reports every axis homed (``aHomed``), read now.

        Returns
        -------
        bool
            All eight ``aHomed`` flags set. A lost link raises
            :class:`~trusbot.errors.DriverLinkError` here (one ADS read).
        """
        return bool(self.status().homed.all())

    @property
    def estop_latched(self) -> bool:
        """Whether an emergency stop is requested by this driver or latched by the PLC.

        Returns
        -------
        bool
            True from :meth:`emergency_stop` until :meth:`reset`, or while the PLC's
            ``bEStopLatched`` is set (read now: a lost link raises
            :class:`~trusbot.errors.DriverLinkError` unless this driver requested the stop).
        """
        return self._estop_requested or self.status().estop_latched

    @property
    def fault(self) -> str | None:
        """The latched fault, the PLC's drive fault, or ``None``; never raises (a lost link is a fault).

        Returns
        -------
        str or None
            The latched fault's words, else what :meth:`poll` raised, else the PLC's drive
            fault word (hexadecimal) and its error text; None when there is none.
        """
        if self._fault is not None:
            return self._fault
        try:
            s = self.poll()
        except TrusbotError as exc:
            return str(exc)
        if self._fault is not None:
            return self._fault
        if s.drive_fault:
            return f"drive fault word 16#{s.drive_fault:X}: {s.error_text}"
        return None


def _fmt(q: np.ndarray) -> str:
    return "[" + ", ".join(f"{v:.6g}" for v in q) + "]"

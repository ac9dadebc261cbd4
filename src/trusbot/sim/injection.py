"""Faults below any PLC program: what the ADS device serves, the machine's panel, an HMI.

A real PLC and a real link answer in ways the interface does not promise: a stop from
the machine's own panel, a STOP written by a second ADS client (an HMI), a ``bMoving``
that comes late, an encoder that reads NaN, an acknowledgement that never comes, a
``bDone`` that never comes or an absurd expected duration. :class:`FaultInjector` makes
each of them happen to whatever PLC program publishes into the device's
:class:`~trusbot.sim.ads_server.SymbolTable` (the Python PLC of :mod:`trusbot.sim.plc`,
the Structured Text one), through three hooks that need nothing of that program:

- **served values** (:meth:`SymbolTable.serve_as`): ADS clients read a lie, the PLC
  program its own true value (its interlocks stay a second, honest line of defence):
  ``encoder_nan|inf|negative|frozen[:AXIS]``, ``moving_flag_late[:MS]``, ``ack_never``,
  ``done_never[:DURATION]``, ``done_early[:N]``;
- **the axes** (:meth:`VirtualRobot.panel_stop`): ``panel_stop[:N]``, the machine's stop
  button, which halts the twin's axes and sets the panel input the PLC program reads;
- **a second ADS client** (:class:`AdsHmi`, its own AMS/TCP connection): ``hmi_stop[:N]``
  writes ``nCmdWord := STOP``, ``nCmdId := nCmdId + 1`` as an HMI would.

"The N-th move" counts MOVE commands with motion (a travel of more than ten counts on
some axis) acknowledged since the last homing ended; "half-way" is when the encoders
(their true values) have covered half of that move's travel. Encoder faults last until
the next RESET is acknowledged (the encoder interface starts again); the others strike
once. Everything here is watched from the device's table, never from the PLC's code.
"""

from __future__ import annotations

import logging
import math
import socket
import struct
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from ..drivers.plc_interface import Command, name
from ..errors import ConfigError
from ..params import JOINT_NAMES
from ..twin.robot import VirtualRobot
from .ads_server import AdsDevice, SymbolTable

__all__ = ["FaultInjector", "AdsHmi", "INJECTED_FAULTS", "DONE_NEVER_DURATIONS", "parse_axis"]

log = logging.getLogger("trusbot.sim")

#: The faults :class:`FaultInjector` makes, with what their argument is.
INJECTED_FAULTS = {
    "panel_stop": "N: the N-th move after homing (default 1)",
    "hmi_stop": "N: the N-th move after homing (default 1)",
    "done_early": "N: the N-th move after homing (default 1)",
    "moving_flag_late": "MS: bMoving comes this many milliseconds late (default 40)",
    "encoder_nan": "AXIS: a JOINT_NAMES name or 1..8 (default needle_insertion_mm)",
    "encoder_inf": "AXIS (default needle_insertion_mm)",
    "encoder_negative": "AXIS (default needle_insertion_mm)",
    "encoder_frozen": "AXIS (default needle_insertion_mm)",
    "ack_never": "no argument",
    "done_never": "DURATION: nan, huge or negative as fExpectedDurationS (default: the PLC's own)",
}
#: ``done_never``'s durations, s.
DONE_NEVER_DURATIONS = {"nan": math.nan, "huge": 1e12, "negative": -5.0}
_MOTION_COUNTS = 10
_POLL_S = 0.002


def parse_axis(arg: str | None) -> int:
    """An axis as ``--inject`` names it: a JOINT_NAMES name or 1..8 (default: the needle), 0-based."""
    if arg is None:
        return 7
    if arg in JOINT_NAMES:
        return JOINT_NAMES.index(arg)
    if arg.isdigit() and 1 <= int(arg) <= 8:
        return int(arg) - 1
    raise ConfigError(f"axis {arg!r}: one of {', '.join(JOINT_NAMES)} or 1..8")


@dataclass
class _Targeted:
    """An injection aimed at one command: the next MOVE or HOME acknowledged after it was armed."""

    fault: str
    arg: object = None
    armed_ack: int = 0
    command_id: int | None = None
    acked_at: float = 0.0
    fired: bool = False
    extra: dict = field(default_factory=dict)


class FaultInjector:
    """Injects :data:`INJECTED_FAULTS` into a device's table, its twin's axes and a second client.

    Parameters
    ----------
    table : SymbolTable
        The device's variables (``GVL_Trusbot``), written by any PLC program.
    robot : VirtualRobot
        The twin whose axes the PLC program drives (for the panel's stop).
    device : AdsDevice
        Where the HMI connects.
    net_id : str
        The device's AMS net id.
    """

    def __init__(self, table: SymbolTable, robot: VirtualRobot, device: AdsDevice, *,
                 net_id: str = "127.0.0.1.1.1") -> None:
        self.table = table
        self.robot = robot
        self.device = device
        self.net_id = net_id
        self._encoders: dict[int, tuple[str, float]] = {}
        self._late_s: float | None = None
        self._targeted: list[_Targeted] = []  # ack_never, done_never, by command id
        self._by_move: list[_Targeted] = []   # panel_stop, hmi_stop, done_early, by move count
        self._last_ack = int(table.get(name("nAckId")))
        self._ack_word = 0
        self._acked_at = time.monotonic()
        self._moves_since_home = 0
        self._move: dict | None = None  # the present MOVE: id, start, target
        self._home_id: int | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.fired: list[tuple[str, float]] = []  # (fault, time.monotonic()) as each struck
        for var in ("aActualPos", "bMoving", "nAckId", "bBusy", "bDone", "bError", "fExpectedDurationS"):
            table.serve_as(name(var), self._server_for(var))

    # ---------------------------------------------------------------- life cycle
    def start(self) -> FaultInjector:
        if self._thread is None:
            self._thread = threading.Thread(target=self._watch, daemon=True, name="fault-injector")
            self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread.is_alive():
            self._thread.join(timeout=2.0)

    def arm(self, fault: str, arg: str | None = None) -> None:
        """Arm ``fault`` (one of :data:`INJECTED_FAULTS`, its argument as ``--inject`` gives it)."""
        with self.table.lock:
            self._observe()
            if fault.startswith("encoder_"):
                axis = parse_axis(arg)
                true = float(self.table.get(name("aActualPos"))[axis])
                self._encoders[axis] = (fault, true)
                self._fired(fault)
            elif fault == "moving_flag_late":
                self._late_s = (40.0 if arg is None else float(arg)) / 1000.0
            elif fault in ("ack_never", "done_never"):
                value = DONE_NEVER_DURATIONS[arg] if arg is not None else None
                self._targeted.append(_Targeted(fault, value, self._last_ack))
            elif fault in ("panel_stop", "hmi_stop", "done_early"):
                n = 1 if arg is None else int(arg)
                self._by_move.append(_Targeted(fault, n, extra={"base": self._moves_since_home}))
            else:
                raise ConfigError(f"unknown injected fault {fault!r}: one of {', '.join(INJECTED_FAULTS)}")

    def clear(self) -> None:
        """Take back every injection (the PLC and its encoders tell the truth again)."""
        with self.table.lock:
            self._encoders.clear()
            self._late_s = None
            self._targeted.clear()
            self._by_move.clear()

    def _fired(self, fault: str) -> None:
        self.fired.append((fault, time.monotonic()))
        log.info("injected %s", fault)

    # ---------------------------------------------------------------- what clients read
    def _claim(self) -> None:
        """Aim the armed command injections at a newly acknowledged MOVE or HOME."""
        t = self.table
        ack = int(t.get(name("nAckId")))
        if ack == self._last_ack:
            return
        word = int(t.get(name("nCmdWord")))
        self._last_ack, self._ack_word, self._acked_at = ack, word, time.monotonic()
        # an injection whose command is over has struck: forget it (the watcher then rests)
        self._targeted = [i for i in self._targeted if i.command_id is None]
        self._by_move = [i for i in self._by_move if not i.fired]
        if word == Command.RESET:
            self._encoders.clear()
        if word in (Command.MOVE, Command.HOME):
            for inj in self._targeted:
                if inj.command_id is None:
                    inj.command_id, inj.acked_at = ack, self._acked_at
                    self._fired(inj.fault)
        if word == Command.MOVE and not t.get(name("bError")):
            self._move = {"id": ack, "start": np.asarray(t.get(name("aActualPos")), float),
                          "target": np.asarray(t.get(name("aTargetPos")), float)}
        elif word == Command.HOME:
            self._home_id, self._move = ack, None
        else:
            self._move = None

    def _aimed(self, fault: str) -> _Targeted | None:
        ack = self._last_ack
        for inj in self._targeted:
            if inj.fault == fault and inj.command_id == ack:
                return inj
        return None

    def _server_for(self, var: str):
        def serve(true):
            self._claim()
            if var == "aActualPos":
                return self._encoder_values(true)
            if var == "nAckId":
                inj = self._aimed("ack_never")
                return inj.armed_ack if inj is not None else true
            early = next((i for i in self._by_move if i.fault == "done_early" and i.fired
                          and i.command_id == self._last_ack), None)
            if early is not None and var in ("bBusy", "bDone", "bMoving"):
                return var == "bDone"
            never = self._aimed("done_never")
            if never is not None:
                if var == "bDone":
                    return False
                if var == "bBusy":
                    return not self.table.get(name("bError"))
                if var == "fExpectedDurationS" and never.arg is not None:
                    return never.arg
            if (var == "bMoving" and self._late_s is not None and self._ack_word in (Command.MOVE, Command.HOME)
                    and time.monotonic() - self._acked_at < self._late_s):
                return False
            return true
        return serve

    def _encoder_values(self, true: list) -> list:
        q = list(true)
        for axis, (fault, frozen) in self._encoders.items():
            q[axis] = {"encoder_nan": math.nan, "encoder_inf": math.inf,
                       "encoder_negative": -abs(q[axis]) - 1.0, "encoder_frozen": frozen}[fault]
        return q

    # ---------------------------------------------------------------- the watcher
    def _observe(self) -> None:
        """Follow the commands: count moves after homing, time the N-th move's half-way point."""
        t = self.table
        self._claim()
        if self._home_id is not None and self._last_ack == self._home_id and t.get(name("bDone")):
            self._moves_since_home, self._home_id = 0, None
            for inj in self._by_move:  # "the N-th move after homing": counted from this homing
                inj.extra["base"] = 0
        move = self._move
        if move is None or self._last_ack != move["id"]:
            return
        travel = np.abs(move["target"] - move["start"])
        moving = travel > _MOTION_COUNTS * np.asarray(t.get(name("aResolution")), float)
        if not moving.any():
            return
        if not move.get("counted"):
            move["counted"] = True
            self._moves_since_home += 1
        q = np.asarray(t.get(name("aActualPos")), float)
        progress = float(np.max(np.abs(q - move["start"])[moving] / travel[moving]))
        if progress < 0.5:
            return
        for inj in self._by_move:
            if not inj.fired and inj.extra["base"] + inj.arg == self._moves_since_home:
                inj.fired, inj.command_id = True, move["id"]
                self._fired(inj.fault)
                if inj.fault == "panel_stop":
                    self.robot.panel_stop()
                elif inj.fault == "hmi_stop":
                    threading.Thread(target=self._hmi_stop, daemon=True, name="hmi").start()

    def _hmi_stop(self) -> None:
        try:
            with AdsHmi("127.0.0.1", self.device.tcp_port, self.net_id) as hmi:
                hmi.stop()
        except OSError as exc:  # the link may be down: the HMI could not stop either
            log.warning("the injected HMI could not write its STOP: %s", exc)

    def _watch(self) -> None:
        while not self._stop.wait(_POLL_S):
            if not self._by_move and not self._targeted:
                continue
            with self.table.lock:
                self._observe()


class AdsHmi:
    """A second ADS client on its own AMS/TCP connection, as an HMI panel PC would be.

    It speaks raw AMS/TCP (symbol handles, reads, writes), independent of the pyads
    connection trusbot's driver holds in the same process.
    """

    _HNDBYNAME, _VALBYHND = 0xF003, 0xF005
    _READ, _WRITE, _READWRITE = 2, 3, 9

    def __init__(self, host: str, port: int, net_id: str, *, ams_port: int = 851,
                 timeout_s: float = 2.0) -> None:
        self._sock = socket.create_connection((host, port), timeout=timeout_s)
        self._target = bytes(int(p) for p in net_id.split(".")) + struct.pack("<H", ams_port)
        self._source = bytes([10, 19, 19, 19, 1, 1]) + struct.pack("<H", 32999)
        self._invoke = 0

    def __enter__(self) -> AdsHmi:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._sock.close()

    def _request(self, command: int, data: bytes) -> bytes:
        self._invoke += 1
        header = self._target + self._source + struct.pack("<HHIII", command, 0x0004, len(data), 0, self._invoke)
        self._sock.sendall(struct.pack("<HI", 0, len(header) + len(data)) + header + data)
        raw = self._recv(6)
        length = struct.unpack_from("<I", raw, 2)[0]
        frame = self._recv(length)
        err = struct.unpack_from("<I", frame, 32)[0] if length >= 36 else 0
        if err:
            raise OSError(f"ADS error {err}")
        return frame[32:]

    def _recv(self, n: int) -> bytes:
        buf = b""
        while len(buf) < n:
            chunk = self._sock.recv(n - len(buf))
            if not chunk:
                raise OSError("the ADS device closed the connection")
            buf += chunk
        return buf

    def _handle(self, symbol: str) -> int:
        raw = symbol.encode() + b"\0"
        reply = self._request(self._READWRITE, struct.pack("<IIII", self._HNDBYNAME, 0, 4, len(raw)) + raw)
        return struct.unpack_from("<I", reply, 8)[0]

    def read_udint(self, symbol: str) -> int:
        reply = self._request(self._READ, struct.pack("<III", self._VALBYHND, self._handle(symbol), 4))
        return struct.unpack_from("<I", reply, 8)[0]

    def write_udint(self, symbol: str, value: int) -> None:
        reply = self._request(self._WRITE, struct.pack("<IIII", self._VALBYHND, self._handle(symbol), 4, value))
        err = struct.unpack_from("<I", reply, 0)[0]
        if err:
            raise OSError(f"writing {symbol}: ADS error {err}")

    def stop(self) -> int:
        """Write a STOP command as the HMI does (word first, then a new id); return its id."""
        cmd_id = max(self.read_udint(name("nCmdId")), self.read_udint(name("nAckId"))) % 0xFFFFFFFF + 1
        self.write_udint(name("nCmdWord"), int(Command.STOP))
        self.write_udint(name("nCmdId"), cmd_id)
        return cmd_id

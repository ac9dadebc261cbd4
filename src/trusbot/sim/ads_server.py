"""An ADS device on loopback: a symbol table served over AMS/TCP like a TwinCAT runtime.

Built on :mod:`pyads.testserver` (its TCP server and its AMS packet parsing and
building); what this module adds is what a TwinCAT PLC runtime does and the
test server's handlers do not:

- a symbol table with TwinCAT's symbol services (handle by name, value by handle,
  release, symbol info by name, ADS sum read and write), names case-insensitive;
- real ADS error codes in the reply (symbol not found, invalid size, write to a
  variable the device owns, unsupported service) instead of an exception in
  the server's thread;
- proper AMS/TCP framing (a request may arrive in pieces, or two in one read);
- a lock shared with the PLC program, so that one request sees one PLC cycle;
- dropping the link on purpose (fault injection);
- served values (:meth:`SymbolTable.serve_as`): what ADS clients read of a variable may be
  made to differ from what the PLC program wrote, the hook of :mod:`trusbot.sim.injection`
  (a NaN encoder, a late flag, an acknowledgement that never comes). The PLC program's own
  ``get`` always sees the true value, so its interlocks stay independent of the lie. Any PLC
  program that publishes into a :class:`SymbolTable` (the Python one, the Structured Text
  one) gets the same injections.
"""

from __future__ import annotations

import re
import select
import socket
import struct
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pyads import constants as c
from pyads.testserver import AdsTestServer
from pyads.testserver.handler import AbstractHandler, AmsPacket, AmsResponseData
from pyads.testserver.testserver import AdsClientConnection

__all__ = ["Symbol", "SymbolTable", "AdsDevice", "ADSERR"]

#: The ADS error codes this device answers with (Beckhoff InfoSys, "ADS Return Codes").
ADSERR = {
    "SRVNOTSUPP": 0x701,       # 1793: service not supported by server
    "INVALIDGRP": 0x702,       # 1794: invalid index group
    "INVALIDOFFSET": 0x703,    # 1795: invalid index offset
    "INVALIDACCESS": 0x704,    # 1796: reading or writing not permitted
    "INVALIDSIZE": 0x705,      # 1797: parameter size not correct
    "SYMBOLNOTFOUND": 0x710,   # 1808: symbol not found
    "NOTIFYHNDINVALID": 0x714,  # 1812: notification / handle invalid
    "INVALIDDATA": 0x706,      # 1798: invalid data values
}

_PLC_GROUP = 0x4040  # TwinCAT's PLC memory area (%M), where GVL symbols live
_ADS_STATE_RUN = 5


@dataclass
class Symbol:
    """One variable of the device: its ADS type, its bytes, who may write it."""

    name: str
    plc_type: str
    ads_type: int
    size: int
    offset: int
    writable: bool
    value: bytearray


_SCALAR = {"LREAL": (c.ADST_REAL64, 8, "<d"), "UDINT": (c.ADST_UINT32, 4, "<I"),
           "BOOL": (c.ADST_BIT, 1, "<?")}


def _layout(plc_type: str) -> tuple[int, int, str, int]:
    """(ADS type id, size in bytes, struct format of one element, element count) of a type."""
    m = re.fullmatch(r"ARRAY\[1\.\.(\d+)\] OF (\w+)", plc_type)
    if m:
        ads_type, size, fmt = _SCALAR[m.group(2)]
        n = int(m.group(1))
        return ads_type, size * n, fmt, n
    m = re.fullmatch(r"STRING\((\d+)\)", plc_type)
    if m:
        return c.ADST_STRING, int(m.group(1)) + 1, "", 1
    ads_type, size, fmt = _SCALAR[plc_type]
    return ads_type, size, fmt, 1


class SymbolTable:
    """The device's variables, by name (case-insensitive), handle and index offset.

    ``get``/``set`` are the PLC program's side and take Python values; the ADS
    services read and write raw bytes. All access happens under :attr:`lock`.
    """

    def __init__(self) -> None:
        self.lock = threading.RLock()
        self._by_name: dict[str, Symbol] = {}
        self._by_offset: dict[int, Symbol] = {}
        self._handles: dict[int, Symbol] = {}
        self._next_handle = 0x1000
        self._next_offset = 0
        self._served: dict[str, Callable[[Any], Any]] = {}

    def add(self, name: str, plc_type: str, *, writable: bool) -> None:
        ads_type, size, _, _ = _layout(plc_type)
        sym = Symbol(name, plc_type, ads_type, size, self._next_offset, writable, bytearray(size))
        self._next_offset += (size + 7) // 8 * 8
        self._by_name[name.lower()] = sym
        self._by_offset[sym.offset] = sym

    # ------------------------------------------------------------ the PLC program's side
    def get(self, name: str):
        sym = self._by_name[name.lower()]
        _, _, fmt, n = _layout(sym.plc_type)
        if sym.ads_type == c.ADST_STRING:
            return bytes(sym.value).split(b"\0", 1)[0].decode("latin-1")
        values = struct.unpack("<" + fmt[1] * n, bytes(sym.value))
        return list(values) if n > 1 else values[0]

    def set(self, name: str, value) -> None:
        sym = self._by_name[name.lower()]
        _, _, fmt, n = _layout(sym.plc_type)
        if sym.ads_type == c.ADST_STRING:
            # a PLC STRING is single-byte; keep to ASCII so that any ADS client decodes it
            text = str(value).replace("°", " deg").replace("Δ", "delta").replace("ρ", "rho")
            raw = text.replace("−", "-").encode("ascii", errors="replace")[: sym.size - 1]
            sym.value[:] = raw + b"\0" * (sym.size - len(raw))
            return
        values = list(value) if n > 1 else [value]
        sym.value[:] = struct.pack("<" + fmt[1] * n, *values)

    def serve_as(self, name: str, fn) -> None:
        """Make ADS reads of ``name`` return ``fn(true_value)`` (``None``: the true value again).

        ``fn`` runs under :attr:`lock`, at every ADS read of the variable (by handle, offset
        or sum read), and returns a value of the variable's type.
        """
        if name.lower() not in self._by_name:
            raise KeyError(name)
        if fn is None:
            self._served.pop(name.lower(), None)
        else:
            self._served[name.lower()] = fn

    def served_bytes(self, sym: Symbol) -> bytes:
        """What an ADS client reads of ``sym`` now: its bytes, or its served value's."""
        fn = self._served.get(sym.name.lower())
        if fn is None:
            return bytes(sym.value)
        true = bytes(sym.value)
        value = fn(self.get(sym.name))
        self.set(sym.name, value)
        served = bytes(sym.value)
        sym.value[:] = true
        return served

    # ------------------------------------------------------------ ADS symbol services
    def lookup(self, raw_name: bytes) -> Symbol | None:
        return self._by_name.get(raw_name.split(b"\0", 1)[0].decode("latin-1").strip().lower())

    def new_handle(self, sym: Symbol) -> int:
        self._next_handle += 1
        self._handles[self._next_handle] = sym
        return self._next_handle

    def release(self, handle: int) -> bool:
        return self._handles.pop(handle, None) is not None

    def resolve(self, group: int, offset: int) -> Symbol | None:
        if group == c.ADSIGRP_SYM_VALBYHND:
            return self._handles.get(offset)
        if group == _PLC_GROUP:
            return self._by_offset.get(offset)
        return None

    @staticmethod
    def info(sym: Symbol) -> bytes:
        """The ADS symbol entry (AdsSymbolEntry) of ``sym``, as INFOBYNAMEEX answers."""
        name, typ, comment = sym.name.encode(), sym.plc_type.encode(), b""
        length = 30 + len(name) + 1 + len(typ) + 1 + len(comment) + 1
        return struct.pack("<IIIIIIHHH", length, _PLC_GROUP, sym.offset, sym.size, sym.ads_type,
                           0x8, len(name), len(typ), len(comment)) + name + b"\0" + typ + b"\0" + comment + b"\0"


class _Handler(AbstractHandler):
    """Answers ADS requests from a :class:`SymbolTable`, with ADS error codes."""

    def __init__(self, table: SymbolTable, device_name: str) -> None:
        self.table = table
        self.device_name = device_name

    def handle_request(self, request: AmsPacket) -> AmsResponseData:
        h = request.ams_header
        command = struct.unpack("<H", h.command_id)[0]
        state = struct.pack("<H", struct.unpack("<H", h.state_flags)[0] | 0x0001)
        data = h.data
        with self.table.lock:
            if command == c.ADSCOMMAND_READ:
                body = self._read(*struct.unpack_from("<III", data))
            elif command == c.ADSCOMMAND_WRITE:
                group, offset, length = struct.unpack_from("<III", data)
                body = struct.pack("<I", self._write(group, offset, data[12:12 + length]))
            elif command == c.ADSCOMMAND_READWRITE:
                group, offset, rlen, wlen = struct.unpack_from("<IIII", data)
                body = self._read_write(group, offset, rlen, data[16:16 + wlen])
            elif command == c.ADSCOMMAND_READSTATE:
                body = struct.pack("<IHH", 0, _ADS_STATE_RUN, 0)
            elif command == c.ADSCOMMAND_READDEVICEINFO:
                body = struct.pack("<IBBH", 0, 3, 1, 4024) + self.device_name.encode()[:15].ljust(16, b"\0")
            elif command == c.ADSCOMMAND_WRITECTRL:
                body = struct.pack("<I", ADSERR["SRVNOTSUPP"])
            else:  # notifications and the rest: not offered by this device
                body = struct.pack("<I", ADSERR["SRVNOTSUPP"])
        return AmsResponseData(state, b"\0\0\0\0", body)

    @staticmethod
    def _reply(err: int, payload: bytes = b"") -> bytes:
        return struct.pack("<II", err, len(payload)) + payload

    def _value(self, group: int, offset: int, length: int) -> tuple[int, bytes]:
        sym = self.table.resolve(group, offset)
        if sym is None:
            if group in (c.ADSIGRP_SYM_VALBYHND, _PLC_GROUP):
                return (ADSERR["NOTIFYHNDINVALID"] if group == c.ADSIGRP_SYM_VALBYHND
                        else ADSERR["INVALIDOFFSET"]), b""
            return ADSERR["INVALIDGRP"], b""
        if length > sym.size:
            return ADSERR["INVALIDSIZE"], b""
        return 0, self.table.served_bytes(sym)[:length]

    def _read(self, group: int, offset: int, length: int) -> bytes:
        err, payload = self._value(group, offset, length)
        return self._reply(err, payload)

    def _write(self, group: int, offset: int, value: bytes) -> int:
        if group == c.ADSIGRP_SYM_RELEASEHND:
            handle = struct.unpack("<I", value[:4])[0] if len(value) >= 4 else offset
            return 0 if self.table.release(handle) else ADSERR["NOTIFYHNDINVALID"]
        sym = self.table.resolve(group, offset)
        if sym is None:
            return ADSERR["INVALIDGRP"] if group not in (c.ADSIGRP_SYM_VALBYHND, _PLC_GROUP) \
                else ADSERR["NOTIFYHNDINVALID"]
        if not sym.writable:
            return ADSERR["INVALIDACCESS"]
        if len(value) != sym.size:
            return ADSERR["INVALIDSIZE"]
        sym.value[:] = value
        return 0

    def _read_write(self, group: int, offset: int, rlen: int, wdata: bytes) -> bytes:
        if group in (c.ADSIGRP_SYM_HNDBYNAME, c.ADSIGRP_SYM_INFOBYNAMEEX):
            sym = self.table.lookup(wdata)
            if sym is None:
                return self._reply(ADSERR["SYMBOLNOTFOUND"])
            if group == c.ADSIGRP_SYM_HNDBYNAME:
                return self._reply(0, struct.pack("<I", self.table.new_handle(sym)))
            return self._reply(0, self.table.info(sym)[:rlen])
        if group == c.ADSIGRP_SUMUP_READ:
            items = [struct.unpack_from("<III", wdata, 12 * i) for i in range(offset)]
            errors, values = [], []
            for g, o, n in items:
                err, payload = self._value(g, o, n)
                errors.append(err)
                values.append(payload if not err else b"\0" * n)
            return self._reply(0, struct.pack(f"<{offset}I", *errors) + b"".join(values))
        if group == c.ADSIGRP_SUMUP_WRITE:
            items = [struct.unpack_from("<III", wdata, 12 * i) for i in range(offset)]
            pos, errors = 12 * offset, []
            for g, o, n in items:
                errors.append(self._write(g, o, wdata[pos:pos + n]))
                pos += n
            return self._reply(0, struct.pack(f"<{offset}I", *errors))
        return self._reply(ADSERR["SRVNOTSUPP"])


class _FramedConnection(AdsClientConnection):
    """One client: AMS/TCP frames reassembled from the byte stream (6-byte header + length)."""

    def run(self) -> None:
        buf = bytearray()
        self._run = True
        while self._run:
            try:
                ready, _, _ = select.select([self.client], [], [], 0.1)
            except (OSError, ValueError):
                break
            if not ready:
                continue
            try:
                chunk = self.client.recv(65536)
            except OSError:
                break
            if not chunk:
                break
            buf += chunk
            while len(buf) >= 6:
                length = struct.unpack_from("<I", buf, 2)[0]
                if len(buf) < 6 + length:
                    break
                frame, buf = bytes(buf[:6 + length]), buf[6 + length:]
                if length < 32:
                    continue  # not an AMS packet: discard it
                request = self.construct_request(frame)
                self.server.requests += 1
                response = self.handler.handle_request(request)
                try:
                    self.client.sendall(self.construct_response(response, request))
                except OSError:
                    self._run = False
                    break
        self._run = False
        try:
            self.client.close()
        except OSError:
            pass

    def stop(self) -> None:
        self._run = False
        if threading.current_thread() is not self:
            self.join(timeout=2.0)


class AdsDevice(AdsTestServer):
    """pyads' test server with the TwinCAT symbol services of :class:`SymbolTable`.

    Parameters
    ----------
    table : SymbolTable
    host : str
        Loopback address to listen on.
    port : int
        TCP port (0: a free one; see :attr:`tcp_port`). TwinCAT's is 48898.
    """

    def __init__(self, table: SymbolTable, *, host: str = "127.0.0.1", port: int = 0,
                 device_name: str = "trusbot-sim") -> None:
        super().__init__(handler=_Handler(table, device_name), ip_address=host, port=port,
                         logging=False)
        self.request_history: deque = deque(maxlen=1)  # upstream's list grows without bound
        self.requests = 0
        self.server.listen(5)  # at once: a client may connect before the thread runs
        self.tcp_port = self.server.getsockname()[1]
        self._refuse_until = 0.0
        self.name = f"ads-device-{self.tcp_port}"

    def drop_links(self, refuse_s: float = 0.0) -> None:
        """Close every client's connection now; refuse new ones for ``refuse_s`` seconds."""
        self._refuse_until = time.monotonic() + refuse_s
        for client in list(self.clients):
            try:
                client.client.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            client.stop()
        self.clients: list = []

    def run(self) -> None:
        self._run = True
        while self._run:
            try:
                ready, _, _ = select.select([self.server], [], [], 0.1)
            except (OSError, ValueError):
                break
            if not ready:
                continue
            try:
                sock, address = self.server.accept()
            except OSError:
                continue
            if time.monotonic() < self._refuse_until:
                sock.close()
                continue
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            client = _FramedConnection(handler=self.handler, client=sock, address=address, server=self)
            client.daemon = True
            client.start()
            self.clients = [cl for cl in self.clients if cl.is_alive()] + [client]

    def stop(self) -> None:
        self._run = False
        self.drop_links()
        try:
            self.server.close()
        except OSError:
            pass


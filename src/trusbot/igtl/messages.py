"""OpenIGTLink messages for the BRP bridge: pyigtl's, plus STATUS and a checked framing.

pyigtl packs and parses TRANSFORM, STRING and POINT well and we use it for those.
It lacks STATUS, and its receive path neither checks the CRC nor bounds the body
size, so this module adds :class:`StatusMessage` (registered with pyigtl, so a
pyigtl client decodes it too) and :func:`read_message`, which validates each
message before it is parsed: header fields, a body-size limit, the CRC-64
(ECMA-182, as OpenIGTLink), and the content's length for the fixed-size types.
"""

from __future__ import annotations

import socket
import struct
import time
from dataclasses import dataclass
from enum import IntEnum

import numpy as np
import pyigtl
from pyigtl.messages import CRC64, MessageBase, message_type_to_class_constructor

__all__ = ["Status", "StatusMessage", "MessageError", "FramingError", "read_message",
           "pack", "HEADER_SIZE", "MAX_BODY_BYTES", "MESSAGE_GRACE_S", "MIN_BYTES_PER_S",
           "string_message", "transform_message", "image_message", "reading_is_valid",
           "status_message"]

HEADER_SIZE = 58
#: Largest body accepted (a BRP bridge exchanges messages of < 1 kB).
MAX_BODY_BYTES = 1 << 20
#: Once its first byte has arrived, a message must arrive whole within
#: ``MESSAGE_GRACE_S + body_size / MIN_BYTES_PER_S`` seconds (a navigator on loopback
#: or a LAN sends a BRP message in well under a millisecond). A slower sender (say
#: 1 byte/s) is broken or hostile, and would hold the robot's only navigation link:
#: the link is closed.
MESSAGE_GRACE_S = 2.0
MIN_BYTES_PER_S = 10_000.0
_HEADER = struct.Struct("> H 12s 20s I I Q Q")


class Status(IntEnum):
    """OpenIGTLink status codes (igtlStatusMessage.h)."""

    INVALID = 0
    OK = 1
    UNKNOWN_ERROR = 2
    PANICK_MODE = 3
    NOT_FOUND = 4
    ACCESS_DENIED = 5
    BUSY = 6
    TIME_OUT = 7
    OVERFLOW = 8
    CHECKSUM_ERROR = 9
    CONFIG_ERROR = 10
    RESOURCE_ERROR = 11
    UNKNOWN_INSTRUCTION = 12
    NOT_READY = 13
    MANUAL_MODE = 14
    DISABLED = 15
    NOT_PRESENT = 16
    UNKNOWN_VERSION = 17
    HARDWARE_FAILURE = 18
    SHUT_DOWN = 19


def _ascii(text: str) -> bytes:
    text = text.replace("°", " deg").replace("Δ", "delta").replace("ρ", "rho").replace("−", "-")
    return text.encode("ascii", errors="replace")


class StatusMessage(MessageBase):
    """OpenIGTLink STATUS: code (uint16), subcode (int64), error name (char[20]), text."""

    def __init__(self, code: int = Status.OK, subcode: int = 0, error_name: str = "",
                 status_string: str = "", timestamp=None, device_name=None) -> None:
        MessageBase.__init__(self, timestamp=timestamp, device_name=device_name)
        self._message_type = "STATUS"
        self.code = int(code)
        self.subcode = int(subcode)
        self.error_name = error_name
        self.status_string = status_string
        self._valid_message = True

    def content_asstring(self):
        return f"Code: {self.code} ({self.error_name}) {self.status_string}"

    def _pack_content(self):
        return (struct.pack("> H q 20s", self.code, self.subcode, _ascii(self.error_name)[:20])
                + _ascii(self.status_string) + b"\0")

    def _unpack_content(self, content):
        self.code, self.subcode, name = struct.unpack("> H q 20s", content[:30])
        self.error_name = name.split(b"\0", 1)[0].decode("ascii", errors="replace")
        self.status_string = content[30:].split(b"\0", 1)[0].decode("ascii", errors="replace")


message_type_to_class_constructor.setdefault("STATUS", StatusMessage)


class MessageError(ValueError):
    """A message that was read whole but cannot be used (bad CRC, bad content): drop it."""


class FramingError(ConnectionError):
    """The byte stream cannot be trusted any more (truncated, oversized): close the link."""


@dataclass(frozen=True)
class Header:
    version: int
    type: str
    device: str
    body_size: int
    crc: int


def _recv_exact(sock: socket.socket, n: int, *, deadline: float | None, what: str = "bytes") -> bytes:
    buf = bytearray()
    while len(buf) < n:
        if deadline is not None and time.monotonic() > deadline:
            raise FramingError(f"too slow or truncated: {len(buf)} of {n} {what} arrived in time "
                               f"(a message must arrive whole within {MESSAGE_GRACE_S:g} s + its size at "
                               f"{MIN_BYTES_PER_S:g} bytes/s of its first byte)")
        try:
            chunk = sock.recv(n - len(buf))
        except TimeoutError:
            if not buf and deadline is None:
                raise
            continue
        if not chunk:
            if buf:
                raise FramingError(f"truncated message: the link closed after {len(buf)} of {n} bytes")
            raise ConnectionResetError("the client closed the link")
        buf += chunk
    return bytes(buf)


def _text(raw: bytes, what: str) -> str:
    raw = raw.split(b"\0", 1)[0].rstrip(b" ")
    try:
        text = raw.decode("ascii")
    except UnicodeDecodeError:
        raise MessageError(f"{what} is not ASCII") from None
    if not text.isprintable():
        raise MessageError(f"{what} {text!r} has control characters")
    return text


_FIXED_CONTENT = {"TRANSFORM": 48}


#: The numeric fields of the message types read as readings, checked finite by :func:`read_message`.
_NUMBERS = {"TRANSFORM": ("matrix",), "POSITION": ("positions", "quaternions")}


def read_message(sock: socket.socket, *, body_timeout_s: float = MESSAGE_GRACE_S,
                 min_bytes_per_s: float = MIN_BYTES_PER_S, max_body: int = MAX_BODY_BYTES) -> MessageBase:
    """Read, check and parse one message from ``sock``.

    The message's ``timestamp`` is the header's (the sender's clock, s since 1970: when the
    data was generated, 0 when the sender does not say), not the time it was read.

    Waiting for a message has no limit; once its first byte has arrived, the
    header must follow within ``body_timeout_s`` and the body within a further
    ``body_size / min_bytes_per_s`` seconds (see :data:`MIN_BYTES_PER_S`).

    Raises
    ------
    socket.timeout
        Nothing arrived (not an error).
    ConnectionResetError
        The client closed the link between messages.
    FramingError
        Truncated, too slow or oversized: the stream is out of step and the link must close.
    MessageError
        A whole message that is invalid (wrong CRC, unknown type, bad content):
        skip it and read on.
    """
    first = _recv_exact(sock, 1, deadline=None)
    deadline = time.monotonic() + body_timeout_s
    raw = first + _recv_exact(sock, HEADER_SIZE - 1, deadline=deadline, what="header bytes")
    version, mtype, device, stamp_s, stamp_frac, size, crc = _HEADER.unpack(raw)
    if size > max_body:
        raise FramingError(f"oversized message: a body of {size} bytes exceeds the {max_body}-byte limit")
    body = _recv_exact(sock, size, deadline=deadline + size / min_bytes_per_s, what="body bytes")
    header = Header(version, _text(mtype, "message type"), _text(device, "device name"), size, crc)
    if version not in (1, 2):
        raise MessageError(f"{header.type} '{header.device}': unknown header version {version}")
    if CRC64(body) != crc:
        raise MessageError(f"{header.type} '{header.device}': CRC-64 mismatch, message dropped")
    message = MessageBase.create_message(header.type)
    if message is None:
        raise MessageError(f"unsupported message type {header.type!r} ('{header.device}')")
    expected = _FIXED_CONTENT.get(header.type)
    if expected is not None and version == 1 and size != expected:
        raise MessageError(f"{header.type} '{header.device}': body of {size} bytes, expected {expected}")
    try:
        message.unpack({"header_version": version, "message_type": header.type,
                        "device_name": header.device, "timestamp": stamp_s + stamp_frac / 2.0**32,
                        "body_size": size}, body)
    except Exception as exc:  # pyigtl raises anything on bad content
        raise MessageError(f"{header.type} '{header.device}': malformed content ({exc})") from None
    for field in _NUMBERS.get(header.type, ()):  # a reading's numbers: NaN or inf is no reading
        if not np.all(np.isfinite(np.asarray(getattr(message, field), float))):
            raise MessageError(f"{header.type} '{header.device}': non-finite values ({field})")
    return message


def pack(message: MessageBase) -> bytes:
    """The bytes of a message (header version 1, understood by every OpenIGTLink peer)."""
    return message.pack()


def string_message(device: str, text: str) -> pyigtl.StringMessage:
    """A STRING; characters beyond ASCII are sent escaped (``\\xe9``), as pyigtl packs ASCII only."""
    safe = text.encode("ascii", errors="backslashreplace").decode("ascii")
    return pyigtl.StringMessage(safe, device_name=device)


def transform_message(device: str, matrix: np.ndarray, *, timestamp: float | None = None,
                      valid: bool = True) -> pyigtl.TransformMessage:
    """A TRANSFORM of a 4×4 ``matrix`` (mm), stamped ``timestamp`` (s since 1970) when given.

    ``valid=False`` marks it as PLUS Server marks a tool out of view: header version 2 with the
    metadata ``<device>TransformStatus = INVALID`` (:func:`reading_is_valid` reads it back).
    """
    extra = {} if timestamp is None else {"timestamp": timestamp}
    message = pyigtl.TransformMessage(np.asarray(matrix, dtype=float), device_name=device, **extra)
    if not valid:
        message.header_version = 2
        message.metadata = {f"{device}TransformStatus": "INVALID"}
    return message


def image_message(device: str, frame: np.ndarray, ijk_to_world: np.ndarray) -> pyigtl.ImageMessage:
    """An IMAGE of one slice: ``frame`` (rows, cols) uint8, i along its columns and j along its
    rows, with its 4×4 ijk-to-world matrix (mm per pixel in its columns; world RAS)."""
    return pyigtl.ImageMessage(np.asarray(frame)[None, :, :], ijk_to_world_matrix=np.asarray(ijk_to_world, float),
                               world_coordinate_system="ras", device_name=device)


def reading_is_valid(message: MessageBase) -> bool:
    """False when the message's metadata flags its data invalid (a ``...Status`` other than ``OK``)."""
    meta = getattr(message, "metadata", {}) or {}
    return not any(k.endswith("Status") and str(v).upper() != "OK" for k, v in meta.items())


def status_message(device: str, code: int, error_name: str = "", text: str = "") -> StatusMessage:
    return StatusMessage(code, 0, error_name, text, device_name=device)

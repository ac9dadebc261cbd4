"""Reading input files with bounds: size, kind of file, encoding, nesting, number length.

Every file trusbot reads goes through here, so that no input can make a command
read without end, block, or fail with an internal error:

- only regular files are read (a FIFO would block, ``/dev/zero`` never ends); a
  folder, device, FIFO or socket is refused by name;
- sizes are bounded: :data:`MAX_CSV_BYTES` and :data:`MAX_CSV_ROWS` for
  measurement and pose tables, :data:`MAX_JSON_BYTES` for calibration files,
  :data:`MAX_TOML_BYTES` for geometry files;
- text is UTF-8 (a byte-order mark is allowed); anything else is refused with
  the line and column of the first byte that is not UTF-8;
- JSON and TOML may nest at most :data:`MAX_NESTING` levels, and integers have at
  most :data:`MAX_INT_DIGITS` digits (a float64 holds about 1.8e308 anyway);
  JSON objects may not repeat a key (the last one would silently win).

Every refusal is a :class:`~trusbot.errors.DataFileError` (exit code 2 in the CLI).
"""

from __future__ import annotations

import codecs
import json
import os
import re
import stat
import tomllib
from pathlib import Path
from typing import Any

from ..errors import ConfigError, DataFileError

__all__ = ["parse_number", "MAX_CSV_BYTES", "MAX_CSV_ROWS", "MAX_JSON_BYTES", "MAX_TOML_BYTES", "MAX_NESTING",
           "MAX_INT_DIGITS", "read_bytes", "read_text", "decode_utf8", "load_json", "parse_json",
           "load_toml", "parse_toml", "file_kind"]

#: Largest CSV file read (bytes): 32 MiB, about 200,000 rows of a measurement file.
MAX_CSV_BYTES = 32 * 2**20
#: Most data rows in a CSV file.
MAX_CSV_ROWS = 200_000
#: Largest JSON file read (bytes): 4 MiB (a calibration file is about 2 KiB).
MAX_JSON_BYTES = 4 * 2**20
#: Largest TOML file read (bytes): 1 MiB (a geometry file is about 1 KiB).
MAX_TOML_BYTES = 2**20
#: Deepest nesting of arrays and objects (tables) in JSON and TOML.
MAX_NESTING = 64
#: Most digits of an integer in JSON and TOML.
MAX_INT_DIGITS = 100


def parse_number(text: str) -> float:
    """``float(text)`` for a number written as a person writes one: ``1_000`` (which Python's
    ``float`` and ``int`` take) and blanks inside are refused.

    Raises
    ------
    ConfigError
        Not a number (NaN and inf are numbers here: the caller bounds them); a ValueError,
        as ``float`` raises.

    >>> parse_number(" 2.5e3")
    2500.0
    """
    if "_" in text:
        raise ConfigError(f"{text!r}: '_' in a number")
    try:
        return float(text)
    except ValueError:
        raise ConfigError(f"{text!r} is not a number") from None


def _size(n: int) -> str:
    return f"{n / 2**20:g} MiB" if n >= 2**20 else f"{n} bytes"


def file_kind(mode: int) -> str:
    """'a folder', 'a FIFO (named pipe)', 'a device' ... for a ``st_mode`` that is no regular file."""
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "a special file"


def read_bytes(path: str | Path, *, max_bytes: int, what: str = "file") -> bytes:
    """The contents of a regular file of at most ``max_bytes`` bytes.

    The file is opened without blocking (a FIFO is refused, not waited on) and read
    up to ``max_bytes + 1`` bytes, so a file that grows while read is also bounded.

    Raises
    ------
    DataFileError
        Missing or unreadable file, not a regular file, larger than ``max_bytes``.
    """
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags)
    except OSError as exc:
        raise DataFileError(path, f"cannot read: {exc.strerror or exc}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise DataFileError(path, f"is {file_kind(st.st_mode)}, not a regular file; "
                                f"trusbot reads a {what} only from a regular file")
        too_big = DataFileError(path, f"is larger than {_size(max_bytes)}, the most trusbot reads "
                                f"for a {what}")
        if st.st_size > max_bytes:
            raise too_big
        os.set_blocking(fd, True)
        chunks, total = [], 0
        while total <= max_bytes:
            chunk = os.read(fd, min(1 << 20, max_bytes + 1 - total))
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
        if total > max_bytes:
            raise too_big
        return b"".join(chunks)
    except OSError as exc:
        raise DataFileError(path, f"cannot read: {exc.strerror or exc}") from None
    finally:
        os.close(fd)


def _line_column(text: str, index: int) -> tuple[int, int]:
    """1-based line and column of character ``index``."""
    line = text.count("\n", 0, index) + 1
    return line, index - (text.rfind("\n", 0, index) + 1) + 1


def decode_utf8(data: bytes, source: str | Path, *, bom: bool = True) -> str:
    """``data`` as UTF-8 text (a leading byte-order mark dropped when ``bom``).

    Raises
    ------
    DataFileError
        The first byte that is not UTF-8, with its line and column.
    """
    if bom and data.startswith(codecs.BOM_UTF8):
        data = data[len(codecs.BOM_UTF8):]
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        start = data.rfind(b"\n", 0, exc.start) + 1
        line = data.count(b"\n", 0, exc.start) + 1
        column = len(data[start:exc.start].decode("utf-8", "replace")) + 1
        raise DataFileError(source, f"byte 0x{data[exc.start]:02x} at column {column} is not UTF-8; "
                            "save the file as UTF-8 text", line=line) from None


def read_text(path: str | Path, *, max_bytes: int, what: str = "file", bom: bool = True) -> str:
    """A UTF-8 text file, bounded (see :func:`read_bytes`, :func:`decode_utf8`)."""
    return decode_utf8(read_bytes(path, max_bytes=max_bytes, what=what), path, bom=bom)


# --------------------------------------------------------------------------- JSON
_JSON_TOKENS = re.compile(r'"(?:[^"\\]|\\.)*"|[\[\]{}]')


class _Refused(Exception):
    """Raised inside the JSON decoder's hooks; turned into a DataFileError with a position."""

    def __init__(self, literal: str | None, reason: str) -> None:
        super().__init__(reason)
        self.literal = literal  # where to point in the text (None: nowhere precise)
        self.reason = reason


def _parse_int(literal: str) -> int:
    digits = len(literal.lstrip("-"))
    if digits > MAX_INT_DIGITS:
        raise _Refused(literal, f"an integer of {digits} digits; numbers have at most "
                       f"{MAX_INT_DIGITS} digits")
    return int(literal)


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise _Refused(None, f"key {json.dumps(key)} appears twice in one object")
        out[key] = value
    return out


def _check_nesting(text: str, source: str | Path, limit: int) -> None:
    depth = 0
    for m in _JSON_TOKENS.finditer(text):
        token = m.group()
        if token in "[{":
            depth += 1
            if depth > limit:
                line, column = _line_column(text, m.start())
                raise DataFileError(source, f"nested deeper than {limit} levels (at column {column})",
                                    line=line)
        elif token in "]}":
            depth -= 1


def parse_json(text: str, source: str | Path = "<json>") -> Any:
    """Decode JSON text with the bounds of this module.

    Raises
    ------
    DataFileError
        Invalid JSON (line and column), too deep, a too-long integer, a repeated key.
    """
    _check_nesting(text, source, MAX_NESTING)
    try:
        return json.loads(text, parse_int=_parse_int, object_pairs_hook=_unique_keys)
    except json.JSONDecodeError as exc:
        raise DataFileError(source, f"not valid JSON: {exc.msg} (at column {exc.colno})",
                            line=exc.lineno) from None
    except _Refused as exc:
        found = -1 if exc.literal is None else text.find(exc.literal)
        if found < 0:
            raise DataFileError(source, exc.reason) from None
        line, column = _line_column(text, found)
        raise DataFileError(source, f"{exc.reason} (at column {column})", line=line) from None
    except RecursionError:  # pragma: no cover - the nesting check comes first
        raise DataFileError(source, f"nested deeper than {MAX_NESTING} levels") from None


def load_json(path: str | Path, *, max_bytes: int = MAX_JSON_BYTES, what: str = "JSON file") -> Any:
    """Read and decode a JSON file with the bounds of this module."""
    return parse_json(read_text(path, max_bytes=max_bytes, what=what), path)


# --------------------------------------------------------------------------- TOML
def _check_toml_values(value: Any, source: str | Path, where: str, depth: int = 0) -> None:
    if depth > MAX_NESTING:
        raise DataFileError(source, f"{where}: nested deeper than {MAX_NESTING} levels")
    if isinstance(value, dict):
        for key, item in value.items():
            _check_toml_values(item, source, f"{where}.{key}" if where else str(key), depth + 1)
    elif isinstance(value, list):
        for i, item in enumerate(value):
            _check_toml_values(item, source, f"{where}[{i}]", depth + 1)
    elif isinstance(value, int) and not isinstance(value, bool):
        digits = len(str(abs(value)))
        if digits > MAX_INT_DIGITS:
            raise DataFileError(source, f"{where} is an integer of {digits} digits; numbers have "
                                f"at most {MAX_INT_DIGITS} digits")


_TOML_POSITION = re.compile(r"\(at line (\d+), column (\d+)\)")


def parse_toml(text: str, source: str | Path = "<toml>") -> dict[str, Any]:
    """Decode TOML text with the bounds of this module.

    Raises
    ------
    DataFileError
        Invalid TOML (with its line), too deep, a too-long integer.
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        message = str(exc)
        m = _TOML_POSITION.search(message)
        if m:
            reason = message[:m.start()].strip()
            raise DataFileError(source, f"not valid TOML: {reason} (at column {m.group(2)})",
                                line=int(m.group(1))) from None
        raise DataFileError(source, f"not valid TOML: {message}") from None
    except RecursionError:
        raise DataFileError(source, f"nested deeper than {MAX_NESTING} levels") from None
    except ValueError:  # an integer beyond Python's digit limit for int()
        raise DataFileError(source, f"an integer with more than {MAX_INT_DIGITS} digits; "
                            f"numbers have at most {MAX_INT_DIGITS} digits") from None
    _check_toml_values(data, source, "")
    return data


def load_toml(path: str | Path, *, max_bytes: int = MAX_TOML_BYTES,
              what: str = "TOML file") -> dict[str, Any]:
    """Read and decode a TOML file with the bounds of this module."""
    return parse_toml(read_text(path, max_bytes=max_bytes, what=what), path)

"""What the ST runtime gives a program besides its own code: arrays, the standard functions
it calls, Tc2_Standard's ``TON`` and the helpers the compiled code uses for IEC 61131-3's
integer widths, strings and time.

Values are Python values: BOOL ``bool``; the integer types ``int`` (wrapped to their width on
assignment); REAL/LREAL ``float``; STRING ``str``; TIME ``int`` milliseconds; arrays
:class:`StArray`. Every ST identifier is lowered and prefixed ``v_`` in Python (ST is not case
sensitive, and ``IN`` is a pin of ``TON``), so a function block here names its pins ``v_in``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from ..errors import PlcRuntimeError

__all__ = ["StArray", "Ton", "INTEGER_BITS", "SIGNED", "wrap_integer", "FUNCTIONS", "CONSTANTS", "copy_value",
           "st_div", "st_mod", "st_not", "st_string", "real_text"]

#: Bits of each integer type, and which are signed.
INTEGER_BITS = {"SINT": 8, "USINT": 8, "BYTE": 8, "INT": 16, "UINT": 16, "WORD": 16, "DINT": 32, "UDINT": 32,
                "DWORD": 32, "LINT": 64, "ULINT": 64, "LWORD": 64}
SIGNED = {"SINT", "INT", "DINT", "LINT"}


class StArray:
    """An ``ARRAY[lo..hi] OF T``: indexed from ``lo``, an index outside the bounds stops the task."""

    __slots__ = ("lo", "data")

    def __init__(self, lo: int, data: list) -> None:
        self.lo = lo
        self.data = data

    def __getitem__(self, index: int):
        i = index - self.lo
        if not 0 <= i < len(self.data):
            raise PlcRuntimeError(f"array index {index} outside [{self.lo}..{self.lo + len(self.data) - 1}]")
        return self.data[i]

    def __setitem__(self, index: int, value) -> None:
        i = index - self.lo
        if not 0 <= i < len(self.data):
            raise PlcRuntimeError(f"array index {index} outside [{self.lo}..{self.lo + len(self.data) - 1}]")
        self.data[i] = value

    def copy(self) -> StArray:
        return StArray(self.lo, [copy_value(v) for v in self.data])

    def __repr__(self) -> str:
        return f"StArray({self.lo}, {self.data!r})"


def copy_value(value):
    """ST's value semantics: an assigned array is copied (function block instances are never assigned)."""
    return value.copy() if isinstance(value, StArray) else value


def wrap_integer(value, type_name: str) -> int:
    """``value`` in the range of ``type_name`` (two's complement, as the PLC stores it)."""
    bits = INTEGER_BITS[type_name]
    v = int(value) & ((1 << bits) - 1)
    if type_name in SIGNED and v >= 1 << (bits - 1):
        v -= 1 << bits
    return v


def st_div(a, b):
    """``a / b``: integer division truncates toward zero (IEC), a real one is a real; 0 divisor stops."""
    if isinstance(a, int) and isinstance(b, int) and not isinstance(a, bool):
        if b == 0:
            raise PlcRuntimeError(f"integer division by zero ({a} / 0)")
        q = abs(a) // abs(b)
        return q if (a >= 0) == (b >= 0) else -q
    if b != 0:
        return a / b
    return math.nan if a == 0 or a != a else math.copysign(math.inf, a)  # the FPU's answer, no exception


def st_mod(a, b):
    if b == 0:
        raise PlcRuntimeError(f"MOD by zero ({a} MOD 0)")
    return a - st_div(a, b) * b


def st_not(x):
    """``NOT``: logical on BOOL, bitwise (32 bits) on an integer."""
    if isinstance(x, bool):
        return not x
    return ~int(x) & 0xFFFFFFFF


def real_text(x: float) -> str:
    """LREAL_TO_STRING: the shortest text that reads back as ``x`` (TwinCAT writes a few more digits)."""
    return repr(float(x))


def st_string(value: str, length: int) -> str:
    """A STRING(length) keeps ``length`` characters."""
    return value[:length]


class Ton:
    """Tc2_Standard's ``TON``: ``Q`` once ``IN`` has been TRUE for ``PT``; ``ET`` the time since (ms).

    Parameters
    ----------
    now_ms : callable
        The PLC task's clock, ms.
    """

    def __init__(self, now_ms: Callable[[], float]) -> None:
        self._now = now_ms
        self.v_in = False
        self.v_pt = 0
        self.v_q = False
        self.v_et = 0
        self._start: float | None = None

    def __call__(self) -> None:
        if not self.v_in:
            self._start, self.v_q, self.v_et = None, False, 0
            return
        now = self._now()
        if self._start is None:
            self._start = now
        self.v_et = int(min(now - self._start, self.v_pt))
        self.v_q = now - self._start >= self.v_pt


def _hex(value, digits=0, lower=False) -> str:
    """Tc2_Utilities' DWORD_TO_HEXSTR: ``value`` in hex, at least ``digits`` digits."""
    text = f"{int(value) & 0xFFFFFFFF:0{max(int(digits), 1)}X}"
    return text.lower() if lower else text


def _to_string(value) -> str:
    if isinstance(value, bool):
        return "TRUE" if value else "FALSE"
    if isinstance(value, float):
        return real_text(value)
    return str(value)


def _concat(*parts: str) -> str:
    return "".join(parts)[:255]


def _conversion(name: str) -> Callable[[Any], Any] | None:
    """``SRC_TO_DST`` conversions: to an integer type (reals rounded, as TwinCAT), a real, a STRING, TIME."""
    src, sep, dst = name.partition("_TO_")
    if not sep:
        return None
    if dst in INTEGER_BITS:
        if src in ("REAL", "LREAL"):
            return lambda x: wrap_integer(_round_half_even(x), dst)
        return lambda x: wrap_integer(x, dst)
    if dst in ("REAL", "LREAL"):
        return float
    if dst == "STRING":
        return _to_string
    if dst == "TIME":
        return lambda x: int(x) if src not in ("REAL", "LREAL") else int(_round_half_even(x))
    if dst == "BOOL":
        return lambda x: bool(x)
    return None


def _round_half_even(x: float) -> int:
    if not math.isfinite(x):
        raise PlcRuntimeError(f"{x} cannot be converted to an integer")
    return round(x)


#: The standard functions the program may call, by upper-case name.
FUNCTIONS: dict[str, Callable[..., Any]] = {
    "ABS": abs,
    "MAX": max,
    "MIN": min,
    "SQRT": math.sqrt,
    "LEN": len,
    "CONCAT": _concat,
    "SHL": lambda x, n: int(x) << int(n),
    "SHR": lambda x, n: int(x) >> int(n),
    "DWORD_TO_HEXSTR": _hex,
}
for _src in ("LREAL", "REAL", "UDINT", "DINT", "INT", "UINT", "DWORD", "WORD", "BYTE", "TIME", "BOOL", "SINT",
             "USINT", "LINT", "ULINT"):
    for _dst in ("LREAL", "REAL", "UDINT", "DINT", "INT", "UINT", "DWORD", "WORD", "BYTE", "TIME", "STRING",
                 "BOOL", "SINT", "USINT", "LINT", "ULINT"):
        if _src != _dst:
            _fn = _conversion(f"{_src}_TO_{_dst}")
            if _fn is not None:
                FUNCTIONS[f"{_src}_TO_{_dst}"] = _fn

#: Library constants by upper-case name (Tc2_MC2's are added by :mod:`trusbot.st.tc2_mc2`).
CONSTANTS: dict[str, Any] = {}

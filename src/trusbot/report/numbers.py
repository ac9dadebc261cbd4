"""How the report writes numbers: one format per kind of quantity, chosen here once.

A length in mm has three decimals (µm, the tracker's resolution), an angle in degrees two, in
radians four; a condition number or another wide-ranging ratio three significant digits, as
the library's own messages write it (``Observability.describe``: ``.3g``), so that one number
never appears in two forms on the page. A value that rounds to zero is written ``0.000`` (never
``-0.000``), and an exact zero as ``0``.
"""

from __future__ import annotations

import html
import math

__all__ = ["DECIMALS", "SIGNIFICANT", "fixed", "significant", "quantity"]

#: Decimals per unit of a quantity written in fixed point.
DECIMALS = {"mm": 3, "deg": 2, "rad": 4, "%": 1, "s": 2}

#: Significant digits of condition numbers and other ratios spanning decades.
SIGNIFICANT = 3


def fixed(value, decimals: int = 3) -> str:
    """``value`` with ``decimals`` decimals; never a negative zero, an exact zero as ``0``.

    >>> fixed(-0.0001), fixed(0.0), fixed(2.5, 2), fixed(True), fixed(float("nan"))
    ('0.000', '0', '2.50', 'yes', '—')
    """
    if isinstance(value, bool):
        return "yes" if value else "no"
    if not isinstance(value, (int, float)):
        return html.escape(str(value))
    if not math.isfinite(value):
        return "—"
    if value == 0:
        return "0"
    text = f"{value:.{decimals}f}"
    if text.lstrip("-").strip("0.") == "":
        text = text.lstrip("-")
    return text


def significant(value, digits: int = SIGNIFICANT) -> str:
    """``value`` to ``digits`` significant digits (``.3g``: 5.99e+03), as the library's messages.

    >>> significant(5993.2), significant(0.2754)
    ('5.99e+03', '0.275')
    """
    if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
        return f"{value:.{digits}g}"
    return fixed(value)


def quantity(value, unit: str) -> str:
    """``value`` in the format of its ``unit`` (:data:`DECIMALS`), with the unit.

    >>> quantity(-0.0000004, "rad"), quantity(12.3456, "deg"), quantity(0, "rad")
    ('0.0000 rad', '12.35°', '0 rad')
    """
    text = fixed(value, DECIMALS[unit])
    return f"{text}°" if unit == "deg" else f"{text} {unit}"

"""How the report writes numbers, chosen here once.

Values in fixed point (:func:`fixed`) never show a negative zero (``-0.000`` is ``0.000``) and
an exact zero is ``0`` (not ``0.0000 rad``); a condition number or another ratio spanning
decades has three significant digits (:func:`significant`), as the library's own messages
write it (``Observability.describe``: ``.3g``), so that one number never appears in two forms
on the page (5993 beside 5.99e+03).
"""

from __future__ import annotations

import html
import math

__all__ = ["SIGNIFICANT", "fixed", "significant"]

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

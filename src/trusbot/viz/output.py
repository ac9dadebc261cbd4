"""Writing figures: the file appears whole or not at all (through :mod:`trusbot.io.atomic`)."""

from __future__ import annotations

import io
from pathlib import Path

from matplotlib.figure import Figure

from ..errors import TrusbotError
from ..io.atomic import write_bytes_atomic

__all__ = ["save_figure", "IMAGE_SUFFIXES"]

#: Still-image formats :func:`save_figure` writes.
IMAGE_SUFFIXES = (".png", ".svg", ".pdf")


def save_figure(fig: Figure, path: str | Path, *, dpi: int = 110) -> Path:
    """Render ``fig`` and write it to ``path`` atomically (temporary file, then rename).

    Raises
    ------
    TrusbotError
        If the suffix is not one of :data:`IMAGE_SUFFIXES`.
    OutputFileError
        If the folder does not exist or cannot be written (from :mod:`trusbot.io.atomic`).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in IMAGE_SUFFIXES:
        raise TrusbotError(f"{path}: cannot write a figure as '{path.suffix or '(no extension)'}'; "
                           f"use one of {', '.join(IMAGE_SUFFIXES)}")
    buf = io.BytesIO()
    fig.savefig(buf, format=suffix[1:], dpi=dpi, bbox_inches="tight")
    write_bytes_atomic(path, buf.getvalue())
    return path

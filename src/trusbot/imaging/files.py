"""TRUS frames as files: PNG with the pixel size in a tEXt chunk, and NRRD (3D Slicer's format).

A PNG carries ``trusbot:pixel_mm`` (the pixel size, mm) and ``trusbot:plane`` as tEXt
chunks; an NRRD (``pynrrd``, import name ``nrrd``) carries ``space directions`` (the pixel
axes in mm) and ``space origin`` of the frame in the probe or base frame, so Slicer places
it. Reading checks what it reads: a file that is not a grey image or whose pixel size is
missing or not a positive finite number is refused (:class:`~trusbot.errors.DataFileError`).
Writes are atomic.
"""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np

from ..errors import DataFileError
from ..io.atomic import write_bytes_atomic

__all__ = ["write_png", "read_png", "write_nrrd", "read_image", "PIXEL_KEY"]

#: tEXt key of the pixel size, mm.
PIXEL_KEY = "trusbot:pixel_mm"


def write_png(path: str | Path, frame: np.ndarray, pixel_mm: float, plane: str = "sagittal") -> Path:
    """Write a uint8 frame (rows, cols) as a grey PNG with its pixel size; returns the path."""
    from PIL import Image, PngImagePlugin

    info = PngImagePlugin.PngInfo()
    info.add_text(PIXEL_KEY, repr(float(pixel_mm)))
    info.add_text("trusbot:plane", plane)
    buf = io.BytesIO()
    Image.fromarray(np.asarray(frame, np.uint8), mode="L").save(buf, format="PNG", pnginfo=info)
    write_bytes_atomic(path, buf.getvalue())
    return Path(path)


def read_png(path: str | Path) -> tuple[np.ndarray, float | None]:
    """A PNG's grey pixels (rows, cols) and its pixel size in mm (None when it carries none)."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            im.load()
            text = dict(getattr(im, "text", {}) or {})
            data = np.asarray(im if im.mode in ("L", "I;16", "I", "F") else im.convert("L"))
    except FileNotFoundError:
        raise DataFileError(path, "no such file") from None
    except (UnidentifiedImageError, OSError, ValueError) as exc:
        raise DataFileError(path, f"not an image ({exc})") from None
    raw = text.get(PIXEL_KEY)
    if raw is None:
        return data, None
    try:
        pixel = float(raw)
    except ValueError:
        raise DataFileError(path, f"its {PIXEL_KEY} is {raw!r}, not a number") from None
    if not (math.isfinite(pixel) and pixel > 0):
        raise DataFileError(path, f"its {PIXEL_KEY} = {pixel} is not a positive finite size")
    return data, pixel


def write_nrrd(path: str | Path, frame: np.ndarray, pixel_mm: float, *,
               image_to_space: np.ndarray | None = None) -> Path:
    """Write a frame as NRRD: one slice, ``space directions`` = the pixel axes (mm) in the space.

    ``image_to_space`` (4, 4) maps the image's (x, y, 0) mm to the space's (e.g. the probe
    frame's image-to-probe transform); default the identity.
    """
    import nrrd

    T = np.eye(4) if image_to_space is None else np.asarray(image_to_space, float)
    # the array is written as (columns, rows, 1): NRRD's fastest axis first, as Slicer reads it
    data = np.asarray(frame, np.uint8).T[:, :, None]
    header = {"space": "right-anterior-superior",
              "space directions": [list(T[:3, 0] * pixel_mm), list(T[:3, 1] * pixel_mm), list(T[:3, 2])],
              "space origin": list(T[:3, 3]), "kinds": ["domain", "domain", "domain"],
              "encoding": "raw"}
    buf = io.BytesIO()
    nrrd.write(buf, data, header)
    write_bytes_atomic(path, buf.getvalue())
    return Path(path)


def read_image(path: str | Path, pixel_mm: float | None = None) -> tuple[np.ndarray, float]:
    """A frame from PNG (or any image Pillow reads) or NRRD, and its pixel size, mm.

    ``pixel_mm`` given overrides the file's (a PNG without one needs it); a file that says
    another size than the one given is refused, rather than one silently chosen.
    """
    p = Path(path)
    if p.suffix.lower() in (".nrrd", ".nhdr"):
        import nrrd

        try:
            data, header = nrrd.read(str(p))
        except FileNotFoundError:
            raise DataFileError(path, "no such file") from None
        except Exception as exc:  # pynrrd raises its own NRRDError and ValueError alike
            raise DataFileError(path, f"not an NRRD image ({exc})") from None
        data = np.asarray(data)
        if data.ndim == 3 and data.shape[2] == 1:
            data = data[:, :, 0]
        if data.ndim != 2:
            raise DataFileError(path, f"an NRRD of shape {data.shape} is not one 2-D frame")
        dirs = np.asarray(header.get("space directions", [[np.nan] * 3] * 2)[:2], float)
        size = np.linalg.norm(dirs, axis=1)
        file_pixel = float(size[0]) if np.all(np.isfinite(size)) and abs(size[0] - size[1]) < 1e-9 else None
        data = data.T  # back to (rows, cols)
    else:
        data, file_pixel = read_png(p)
    if pixel_mm is not None and file_pixel is not None and abs(pixel_mm - file_pixel) > 1e-9 * max(pixel_mm, 1):
        raise DataFileError(path, f"the file's pixel size is {file_pixel} mm, not the {pixel_mm} mm given")
    pixel = pixel_mm if pixel_mm is not None else file_pixel
    if pixel is None:
        raise DataFileError(path, "carries no pixel size: give it (--pixel-mm)")
    return data, float(pixel)

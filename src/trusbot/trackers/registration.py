"""A tracker's registration file: ``base_from_tracker``, the 4×4 rigid map of the tracker's frame
into the robot's (mm), as ``collect --registration`` reads it for any tracker.

Four rows of four numbers (commas or spaces; ``#`` lines are comments), or JSON: a 4×4 list, or
an object whose ``base_from_tracker`` is one.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..errors import DataFileError
from ..io.reading import MAX_JSON_BYTES, parse_json, read_text

__all__ = ["read_registration", "rigid_problem"]


def read_registration(path: str | Path) -> np.ndarray:
    """A 4×4 rigid ``base_from_tracker`` (mm): four rows of four numbers, or a JSON 4×4 list.

    Raises
    ------
    DataFileError
        Unreadable, not 4×4, non-finite, not rigid (rotation not orthonormal within 1e-6,
        or a last row other than 0 0 0 1).
    """
    path = Path(path)
    text = read_text(path, max_bytes=MAX_JSON_BYTES, what="registration file")
    try:
        if text.lstrip().startswith(("[", "{")):
            data = parse_json(text, path)
            if isinstance(data, dict):
                data = data.get("base_from_tracker")
            T = np.asarray(data, float)
        else:
            T = np.asarray([[float(x) for x in re.split(r"[,\s]+", line.strip())]
                            for line in text.splitlines() if line.strip() and not line.lstrip().startswith("#")])
    except DataFileError:
        raise
    except (ValueError, TypeError):
        raise DataFileError(path, "the registration must be a 4x4 matrix of numbers (mm)") from None
    problem = rigid_problem(T)
    if problem is not None:
        raise DataFileError(path, problem)
    return T


def rigid_problem(T: np.ndarray, name: str = "the registration") -> str | None:
    """Why ``T`` (called ``name``) is not a 4×4 rigid transform (mm), in words; None if it is.

    Parameters
    ----------
    T : ndarray
        The transform to check: 4×4, finite, last row 0 0 0 1, rotation orthonormal within 1e-6
        with det R > 0.
    name : str
        What ``T`` is, for the words.

    Returns
    -------
    str or None
    """
    T = np.asarray(T, float)
    if T.shape != (4, 4):
        return f"{name} must be 4x4, this one is {'x'.join(map(str, T.shape))}"
    if not np.all(np.isfinite(T)):
        return f"{name} has non-finite values"
    if not np.allclose(T[3], [0, 0, 0, 1]):
        return f"{name}'s last row is {T[3].tolist()}, not [0, 0, 0, 1]"
    err = float(np.max(np.abs(T[:3, :3] @ T[:3, :3].T - np.eye(3))))
    if err > 1e-6 or np.linalg.det(T[:3, :3]) < 0:
        return f"{name} is not rigid (R Rᵀ deviates from I by {err:.2e}, or det R < 0)"
    return None

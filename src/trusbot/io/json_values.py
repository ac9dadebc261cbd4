"""JSON output of numpy values (arrays, scalars, booleans) for ``json.dumps(default=...)``."""

from __future__ import annotations

import numpy as np

__all__ = ["json_default"]


def json_default(o):
    """``default`` hook for :func:`json.dumps`: numpy arrays and scalars as plain Python.

    >>> import json
    >>> json.dumps({"a": np.arange(2), "b": np.float64(1.5), "c": np.bool_(True)}, default=json_default)
    '{"a": [0, 1], "b": 1.5, "c": true}'
    """
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")

"""The registration file of ``trusbot register`` (JSON, schema ``trusbot/registration-1``).

It lives here rather than in io/ because reading it rebuilds a :class:`Registration`.

``{"schema": "trusbot/registration-1", "base_from_image": 4×4, "image_from_base": 4×4,
"fre_mm", "fle_mm", "sigma_mm", "sigma_source", "fiducials_base_mm": N×3,
"fiducials_image_mm": N×3, "fiducial_joints": N×8 or null, "image_sigma_axes_mm": 3 or null,
"checks": [...], ...}``, mm (``sigma_source`` ``"given (per image axis)"``: the FLE was given as σ
per image axis, ``image_sigma_axes_mm``). ``image_from_base`` is what the
BRP ``CLB_`` message carries. The fiducials are kept so that the TRE can be predicted
at any target.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from .registration import Registration, register
from ..errors import DataFileError
from ..io.atomic import write_text_atomic
from ..io.reading import load_json

__all__ = ["REGISTRATION_SCHEMA", "read_registration", "write_registration",
           "registration_from_dict", "registration_to_dict"]

REGISTRATION_SCHEMA = "trusbot/registration-1"


def registration_to_dict(reg: Registration) -> dict[str, Any]:
    """The JSON document (schema first).

    Parameters
    ----------
    reg : Registration
        The registration to write.

    Returns
    -------
    dict
        ``{"schema": "trusbot/registration-1", **reg.to_dict()}`` (lists of floats, mm).
    """
    return {"schema": REGISTRATION_SCHEMA, **reg.to_dict()}


def _matrix(source: str, data: dict, key: str, shape: tuple[int, ...] | None) -> np.ndarray:
    try:
        M = np.asarray(data[key], dtype=float)
    except KeyError:
        raise DataFileError(source, f"missing '{key}'", column=key) from None
    except (TypeError, ValueError):
        raise DataFileError(source, f"'{key}' must be an array of numbers", column=key) from None
    if (shape is not None and M.shape != shape) or not np.all(np.isfinite(M)):
        raise DataFileError(source, f"'{key}' must be a finite {shape or 'N×3'} array, got shape "
                            f"{M.shape}", column=key)
    return M


def registration_from_dict(data: Any, source: str = "<registration>") -> Registration:
    """Validate a decoded registration document and rebuild the :class:`Registration`.

    The transform is refitted from the stored fiducials and must agree with the stored
    ``base_from_image`` (to 1 µm): a file edited by hand does not silently disagree with them.

    Parameters
    ----------
    data : Any
        The decoded JSON document.
    source : str
        What messages call it (the file's path).

    Returns
    -------
    Registration
        Refitted by :func:`~trusbot.calibration.registration.register` from the stored fiducials,
        with the stored FLE when it was given, else estimated again (the stored checks and
        numbers other than these are not read back; the checks are recomputed at α = 0.01).

    Raises
    ------
    DataFileError
        Naming the key: wrong schema, missing or malformed arrays, a ``sigma_mm`` that is not
        a positive number, fiducials the registration refuses, a transform that disagrees.
    """
    if not isinstance(data, dict):
        raise DataFileError(source, "a registration file must hold a JSON object")
    if data.get("schema") != REGISTRATION_SCHEMA:
        raise DataFileError(source, f"unknown schema {data.get('schema')!r}; expected "
                            f"'{REGISTRATION_SCHEMA}'", column="schema")
    T = _matrix(source, data, "base_from_image", (4, 4))
    base = _matrix(source, data, "fiducials_base_mm", None)
    image = _matrix(source, data, "fiducials_image_mm", None)
    if base.ndim != 2 or base.shape[1:] != (3,) or base.shape != image.shape:
        raise DataFileError(source, "fiducials_base_mm and fiducials_image_mm must be N×3 of the same N",
                            column="fiducials_base_mm")
    sigma = data.get("sigma_mm")
    if isinstance(sigma, bool) or not isinstance(sigma, (int, float)) or not (math.isfinite(sigma) and sigma > 0):
        raise DataFileError(source, f"'sigma_mm' = {sigma!r} must be a positive number", column="sigma_mm")
    given = data.get("sigma_source") in ("given", "given (per image axis)")
    base_cov = None
    if data.get("base_covariance_mm2") is not None:
        base_cov = _matrix(source, data, "base_covariance_mm2", (base.shape[0], 3, 3))
    joints = None
    if data.get("fiducial_joints") is not None:
        joints = _matrix(source, data, "fiducial_joints", (base.shape[0], 8))
    image_sigma = data.get("image_sigma_mm")
    fle: float | np.ndarray | None = None
    if data.get("sigma_source") == "given (per image axis)":
        fle = _matrix(source, data, "image_sigma_axes_mm", (3,))
    elif given and base_cov is not None:
        if isinstance(image_sigma, bool) or not isinstance(image_sigma, (int, float)):
            raise DataFileError(source, "'image_sigma_mm' must be a number", column="image_sigma_mm")
        fle = math.sqrt(3.0) * float(image_sigma)
    elif given:
        fle = math.sqrt(3.0) * sigma
    try:
        reg = register(image, base, fle_mm=fle, base_covariance_mm2=base_cov, fiducial_joints=joints)
    except ValueError as exc:
        raise DataFileError(source, str(exc)) from None
    worst = float(np.max(np.abs(reg.to_base(image) - (image @ T[:3, :3].T + T[:3, 3]))))
    if worst > 1e-3:
        raise DataFileError(source, f"base_from_image disagrees with the fiducials by {worst:.4f} mm "
                            "(edited by hand?): register again", column="base_from_image")
    return reg


def read_registration(path: str | Path) -> Registration:
    """Read and validate a registration file (DataFileError naming the problem).

    Parameters
    ----------
    path : str or Path
        A JSON file of schema ``trusbot/registration-1``.

    Returns
    -------
    Registration
        As :func:`registration_from_dict`.
    """
    path = Path(path)
    # bounded, regular files only, UTF-8 and JSON errors with their line (as every input)
    return registration_from_dict(load_json(path, what="registration file"), str(path))


def write_registration(path: str | Path, reg: Registration) -> None:
    """Write a registration file atomically.

    Parameters
    ----------
    path : str or Path
        The file to write (replaced whole, never left half-written).
    reg : Registration
        What to write (:func:`registration_to_dict`, indented JSON).
    """
    write_text_atomic(path, json.dumps(registration_to_dict(reg), indent=2) + "\n")

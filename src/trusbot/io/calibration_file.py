"""The calibration file (DESIGN.md §7): JSON, schema ``trusbot/calibration-1``.

``{"schema": "trusbot/calibration-1", "stages": {"top": {...7 names}, "bottom": {...}},
"assembly": {"dx_t", ..., "dz_b"}, ...}``. Missing parts mean zero; unknown
parameter names, non-numbers and other schemas are refused; extra top-level keys
(method, std, created, data hash) are kept in ``Calibration.meta``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from ..errors import DataFileError
from ..params import STAGE_NAMES, AssemblyErrors, Calibration, StageErrors
from .atomic import write_text_atomic
from .reading import load_json

__all__ = ["SCHEMA", "read_calibration", "write_calibration", "calibration_from_dict",
           "calibration_to_dict"]

SCHEMA = "trusbot/calibration-1"


def _numbers(path, section: str, body: Any, names: tuple[str, ...]) -> dict[str, float]:
    if not isinstance(body, dict):
        raise DataFileError(path, f"'{section}' must be an object of {{name: number}}", column=section)
    out = {}
    for key, value in body.items():
        if key not in names:
            raise DataFileError(path, f"unknown parameter '{key}' in '{section}'; expected "
                                f"{', '.join(names)}", column=f"{section}.{key}")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise DataFileError(path, f"'{section}.{key}' = {value!r} is not a finite number",
                                column=f"{section}.{key}")
        out[key] = float(value)
    return out


def calibration_from_dict(data: Any, source: str = "<calibration>") -> Calibration:
    """Validate a decoded calibration document and build a :class:`Calibration`."""
    if not isinstance(data, dict):
        raise DataFileError(source, "a calibration file must hold a JSON object")
    schema = data.get("schema")
    if schema != SCHEMA:
        raise DataFileError(source, f"unknown schema {schema!r}; expected '{SCHEMA}'", column="schema")
    stages = data.get("stages", {})
    if not isinstance(stages, dict):
        raise DataFileError(source, "'stages' must be an object with 'top' and/or 'bottom'", column="stages")
    for name in stages:
        if name not in STAGE_NAMES:
            raise DataFileError(source, f"unknown stage '{name}'; expected top, bottom",
                                column=f"stages.{name}")
    parts = {name: StageErrors(**_numbers(source, f"stages.{name}", stages.get(name, {}), StageErrors.NAMES))
             for name in STAGE_NAMES}
    assembly = AssemblyErrors(**_numbers(source, "assembly", data.get("assembly", {}), AssemblyErrors.NAMES))
    meta = {k: v for k, v in data.items() if k not in ("schema", "stages", "assembly")}
    return Calibration(top=parts["top"], bottom=parts["bottom"], assembly=assembly, meta=meta)


def read_calibration(path: str | Path) -> Calibration:
    """Read and validate a calibration file.

    Raises
    ------
    DataFileError
        Unreadable, too large or non-regular file, not UTF-8, invalid or too deeply
        nested JSON (with its line), repeated keys, unknown schema, unknown
        names or non-numbers.
    """
    path = Path(path)
    return calibration_from_dict(load_json(path, what="calibration file"), str(path))


def calibration_to_dict(calibration: Calibration) -> dict[str, Any]:
    """The JSON document of a calibration (schema first, then the numbers, then meta)."""
    doc: dict[str, Any] = {
        "schema": SCHEMA,
        "stages": {name: calibration.stage(name).as_dict() for name in STAGE_NAMES},
        "assembly": calibration.assembly.as_dict(),
    }
    for key, value in calibration.meta.items():
        if key not in doc:
            doc[key] = value
    return doc


def write_calibration(path: str | Path, calibration: Calibration) -> None:
    """Write a calibration file atomically."""
    write_text_atomic(path, json.dumps(calibration_to_dict(calibration), indent=2) + "\n")

"""The calibration file (DESIGN.md §7): JSON, schema ``trusbot/calibration-1``.

``{"schema": "trusbot/calibration-1", "stages": {"top": {...7 names}, "bottom": {...}},
"assembly": {"dx_t", ..., "dz_b"}, "probe": {...9 names}, "needle": {...6 names}, ...}``
(the serial parts, :class:`~trusbot.params.ProbeErrors` and
:class:`~trusbot.params.NeedleErrors`, are optional: files written before them load
unchanged, their serial parts zero). Missing parts mean zero; unknown
parameter names, non-numbers and other schemas are refused; extra top-level keys
(method, std, ...) are kept in ``Calibration.meta``. ``provenance``
(:class:`~trusbot.io.provenance.Provenance`: robot id, date, trusbot's version, the
geometry's hash, the data files' SHA-256 and tag lines, the calibrations it started from) is
written into every file; a file without it still loads, its robot unknown.

Every value is checked for physical plausibility on read and on write
(:func:`trusbot.tolerances.check_calibration`: 10 × the manufacturing tolerance,
and a mechanism that can move). :func:`load_calibration` also returns a
:class:`CalibrationSource` — which file, which parts it holds and which defaulted
to zero — so that every output that depends on a calibration can name it.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Iterable

from ..errors import ConfigError, DataFileError
from ..params import STAGE_NAMES, AssemblyErrors, Calibration, NeedleErrors, ProbeErrors, RobotGeometry, StageErrors
from ..tolerances import check_calibration
from .atomic import write_text_atomic
from .provenance import Provenance
from .reading import load_json

__all__ = ["SCHEMA", "read_calibration", "write_calibration", "calibration_from_dict",
           "calibration_to_dict", "CalibrationSource", "LoadedCalibration", "load_calibration"]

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


#: Plausibility bound of |c̄ F| (cf_x, cf_y), rad/mm: 10 × the prior sd of
#: :func:`trusbot.calibration.compliance.compliance_prior_sd` (a drive 10 × softer than the softest
#: belt-and-gearhead train under the heaviest driver).
COMPLIANCE_LIMIT_RAD_PER_MM = 1.0e-3


def _compliance(path, body: Any) -> dict:
    """Check the ``compliance`` part: ``{stage: {"parameters": {cf_x, cf_y, c_asym}, "std", "names",
    "covariance"}}`` (files without it are kinematic calibrations)."""
    from ..kinematics.compliance import StageCompliance
    if not isinstance(body, dict):
        raise DataFileError(path, "'compliance' must be an object of {stage: {...}}", column="compliance")
    out = {}
    for stage, part in body.items():
        where = f"compliance.{stage}"
        if stage not in STAGE_NAMES:
            raise DataFileError(path, f"unknown stage '{stage}' in 'compliance'; expected top, bottom",
                                column=where)
        if not isinstance(part, dict) or "parameters" not in part:
            raise DataFileError(path, f"'{where}' must be an object with 'parameters'", column=where)
        values = _numbers(path, f"{where}.parameters", part["parameters"], StageCompliance.NAMES)
        for name in ("cf_x", "cf_y"):
            if abs(values.get(name, 0.0)) > COMPLIANCE_LIMIT_RAD_PER_MM:
                raise DataFileError(path, f"'{where}.parameters.{name}' = {values[name]:g} rad/mm is beyond "
                                    f"the plausible ±{COMPLIANCE_LIMIT_RAD_PER_MM:g} rad/mm",
                                    column=f"{where}.parameters.{name}")
        if not -1.0 < values.get("c_asym", 0.0) < 1.0:
            raise DataFileError(path, f"'{where}.parameters.c_asym' = {values['c_asym']:g} must lie in (-1, 1)",
                                column=f"{where}.parameters.c_asym")
        entry = dict(part)
        entry["parameters"] = values
        cov = part.get("covariance")
        if cov is not None:
            names = part.get("names")
            n = len(names) if isinstance(names, list) else -1
            ok = (isinstance(cov, list) and len(cov) == n
                  and all(isinstance(row, list) and len(row) == n for row in cov)
                  and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                          for row in cov for v in row))
            if not ok:
                raise DataFileError(path, f"'{where}.covariance' must be a square list of finite numbers, "
                                    "one row per name in 'names'", column=f"{where}.covariance")
        out[stage] = entry
    return out


def calibration_from_dict(data: Any, source: str = "<calibration>",
                          geometry: RobotGeometry = RobotGeometry()) -> Calibration:
    """Validate a decoded calibration document and build a :class:`Calibration`.

    ``geometry`` (the design by default) is what the errors modify; the values are
    checked for plausibility against it.
    """
    return _parse(data, source, geometry)[0]


def _parse(data: Any, source: str, geometry: RobotGeometry
           ) -> tuple[Calibration, CalibrationSource]:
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
    probe = ProbeErrors(**_numbers(source, "probe", data.get("probe", {}), ProbeErrors.NAMES))
    needle = NeedleErrors(**_numbers(source, "needle", data.get("needle", {}), NeedleErrors.NAMES))
    meta = {k: v for k, v in data.items() if k not in ("schema", "stages", "assembly", "probe", "needle")}
    if "compliance" in meta:
        meta["compliance"] = _compliance(source, meta["compliance"])
    calibration = Calibration(top=parts["top"], bottom=parts["bottom"], assembly=assembly,
                              probe=probe, needle=needle, meta=meta)
    check_calibration(calibration, geometry, source=source)
    bodies = {f"stages.{n}": (stages.get(n), StageErrors.NAMES) for n in STAGE_NAMES}
    bodies["assembly"] = (data.get("assembly"), AssemblyErrors.NAMES)
    bodies["probe"] = (data.get("probe"), ProbeErrors.NAMES)
    bodies["needle"] = (data.get("needle"), NeedleErrors.NAMES)
    present = tuple(part for part, (body, _) in bodies.items() if body)
    partial = {part: tuple(n for n in names if n not in body)
               for part, (body, names) in bodies.items() if body and any(n not in body for n in names)}
    provenance = Provenance.from_dict(data["provenance"], source) if "provenance" in data else None
    return calibration, CalibrationSource(path=source, present=present, partial=partial,
                                          provenance=provenance)


@dataclass(frozen=True)
class CalibrationSource:
    """Where a calibration came from, and what it did not hold (DESIGN.md §9).

    Attributes
    ----------
    path : str or None
        The file; None for the nominal model (no calibration file: all errors zero).
    present : tuple of str
        Parts the file holds, of :attr:`PARTS` (``"stages.top"``, ``"stages.bottom"``,
        ``"assembly"``, ``"probe"``, ``"needle"``).
    partial : dict of str to tuple of str
        For a present part, the parameters it lacks (they are zero).
    provenance : Provenance or None
        The file's provenance; None for the nominal model and for files written before it.

    Examples
    --------
    >>> s = CalibrationSource(path="top.json", present=("stages.top",))
    >>> s.defaulted
    ('stages.bottom', 'assembly', 'probe', 'needle')
    >>> s.missing(["stages.top", "assembly"])
    ['assembly']
    >>> CalibrationSource.nominal().describe()
    'nominal model (no calibration file: all errors zero)'
    """

    path: str | None
    present: tuple[str, ...] = ()
    partial: dict = field(default_factory=dict)
    provenance: Provenance | None = None

    PARTS: ClassVar[tuple[str, ...]] = ("stages.top", "stages.bottom", "assembly", "probe", "needle")

    @classmethod
    def nominal(cls) -> CalibrationSource:
        """The source of the nominal model (no file)."""
        return cls(path=None)

    @property
    def is_nominal(self) -> bool:
        return self.path is None

    @property
    def defaulted(self) -> tuple[str, ...]:
        """Parts not in the file, which count as zero."""
        return tuple(p for p in self.PARTS if p not in self.present)

    def missing(self, needed: Iterable[str]) -> list[str]:
        """Of the parts a computation ``needed``, those the file lacks or holds only in part.

        Empty for the nominal model, which is zero by choice, not by omission.
        """
        if self.is_nominal:
            return []
        needed = list(needed)
        unknown = [p for p in needed if p not in self.PARTS]
        if unknown:
            raise ConfigError(f"unknown calibration parts {unknown}; known: {', '.join(self.PARTS)}")
        return [p for p in needed if p not in self.present or p in self.partial]

    def warning(self, needed: Iterable[str], what: str) -> str | None:
        """The warning for ``what`` (e.g. "verify") when parts it needs are missing, else None."""
        missing = self.missing(needed)
        if not missing:
            return None
        absent = [p for p in missing if p not in self.partial]
        items = [f"has no {', '.join(absent)}"] if absent else []
        items += [f"{p} lacks {', '.join(self.partial[p])}" for p in missing if p in self.partial]
        return (f"{self.path} {'; '.join(items)}: {what} counts the missing values as zero "
                "(the nominal model there)")

    @property
    def robot_id(self) -> str | None:
        """The robot the file calibrates; None when unknown (no provenance, or no id given)."""
        return None if self.provenance is None else self.provenance.robot_id

    def describe(self) -> str:
        """One line naming the calibration, its robot, its parts and what defaulted to zero."""
        if self.is_nominal:
            return "nominal model (no calibration file: all errors zero)"
        parts = ", ".join(self.present) or "no parts"
        made = self.provenance.describe() if self.provenance else "unknown robot (a file without provenance)"
        out = f"{self.path} ({made}; {parts}"
        if self.defaulted:
            out += f"; zero: {', '.join(self.defaulted)}"
        if self.partial:
            out += "; " + "; ".join(f"{p} lacks {', '.join(n)} (zero)" for p, n in self.partial.items())
        return out + ")"

    def to_dict(self, needed: Iterable[str] | None = None) -> dict[str, Any]:
        """JSON form; with ``needed``, also ``missing_needed`` (the parts counted as zero)."""
        doc: dict[str, Any] = {"path": self.path, "nominal": self.is_nominal,
                               "robot_id": self.robot_id,
                               "provenance": None if self.provenance is None else self.provenance.to_dict(),
                               "present": list(self.present),
                               "defaulted_to_zero": [] if self.is_nominal else list(self.defaulted),
                               "partial": {k: list(v) for k, v in self.partial.items()}}
        if needed is not None:
            doc["missing_needed"] = self.missing(needed)
        return doc


@dataclass(frozen=True)
class LoadedCalibration:
    """A calibration and its :class:`CalibrationSource`."""

    calibration: Calibration
    source: CalibrationSource


def load_calibration(path: str | Path | None, geometry: RobotGeometry = RobotGeometry()) -> LoadedCalibration:
    """The calibration file at ``path`` with its provenance, or the nominal model for None.

    Raises
    ------
    DataFileError
        As :func:`read_calibration`.
    """
    if path is None:
        return LoadedCalibration(Calibration(), CalibrationSource.nominal())
    calibration, source = _parse(load_json(Path(path), what="calibration file"), str(path), geometry)
    return LoadedCalibration(calibration, source)


def read_calibration(path: str | Path, geometry: RobotGeometry = RobotGeometry()) -> Calibration:
    """Read and validate a calibration file.

    Parameters
    ----------
    path : str or Path
    geometry : RobotGeometry
        The designed robot the errors modify (default: the design), for the plausibility check.

    Raises
    ------
    DataFileError
        Unreadable, too large or non-regular file, not UTF-8, invalid or too deeply
        nested JSON (with its line), repeated keys, unknown schema, unknown
        names, non-numbers, or a value beyond its plausibility bound (the bound named).
    """
    return load_calibration(path, geometry).calibration


def calibration_to_dict(calibration: Calibration) -> dict[str, Any]:
    """The JSON document of a calibration (schema first, then the numbers, then meta).

    A part whose errors are all zero is left out: it means the same when missing, and the
    file then says which parts were identified (``calibrate stage top --out F`` writes only
    ``stages.top``), so that a command needing the others warns (:class:`CalibrationSource`).
    """
    stages = {name: calibration.stage(name).as_dict() for name in STAGE_NAMES
              if any(calibration.stage(name).as_array())}
    doc: dict[str, Any] = {"schema": SCHEMA, "stages": stages}
    for part in ("assembly", "probe", "needle"):
        errors = getattr(calibration, part)
        if any(errors.as_array()):
            doc[part] = errors.as_dict()
    for key, value in calibration.meta.items():
        if key not in doc:
            doc[key] = value
    return doc


def write_calibration(path: str | Path, calibration: Calibration,
                      geometry: RobotGeometry = RobotGeometry(), *,
                      provenance: Provenance | None = None) -> None:
    """Write a calibration file atomically, with its provenance.

    Parameters
    ----------
    path, calibration, geometry : the file, what it holds, the geometry the errors modify
    provenance : Provenance, optional
        Where it came from (:meth:`Provenance.create`). Without it the file says only what is
        known here: now, this version, the geometry's hash and the robot id of the provenance
        ``calibration.meta`` carries (if any); no data files, no chain.

    Raises
    ------
    DataFileError
        If a value is beyond its plausibility bound: such a file would be refused on read.
    """
    check_calibration(calibration, geometry, source=f"{path} (not written)")
    if provenance is None:
        old = calibration.meta.get("provenance")
        robot_id = old.get("robot_id") if isinstance(old, dict) else None
        provenance = Provenance.create(robot_id=robot_id, geometry=geometry)
    doc = calibration_to_dict(calibration)
    doc["provenance"] = provenance.to_dict()
    write_text_atomic(path, json.dumps(doc, indent=2) + "\n")

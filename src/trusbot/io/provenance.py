"""Where a calibration came from: the ``provenance`` object of a calibration file.

``{"robot_id": "trus-1", "created": "2026-12-19T20:31:07Z", "trusbot_version": "0.1.0",
"geometry_sha256": "…", "data": [{"path": "top.csv", "sha256": "…", "tag": "# trusbot: …"}],
"chain": [{"path": "cal-top.json", "sha256": "…", "robot_id": …, "created": …,
"trusbot_version": …, "data": […]}, …]}``

``chain`` lists the calibrations the file started from (``--params``), nearest first, each
with the data files it was made from: flat, so that a long history never nests deeply. The
robot id is the name the user gives the robot (``[robot] id`` of its geometry file, or
``--robot-id``); a calibration is refused for another robot id (:func:`check_robot`).
Files written before provenance load unchanged (their robot "unknown").
"""

from __future__ import annotations

import dataclasses
import datetime
import hashlib
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import ConfigError, DataFileError, OtherRobotError
from ..params import RobotGeometry
from .table import TAG_PREFIX
from .reading import MAX_CSV_BYTES, MAX_JSON_BYTES, load_toml, read_bytes

__all__ = ["Provenance", "DataRecord", "geometry_sha256", "data_record", "config_robot_id", "robot_id_from_mapping",
           "check_robot_id", "check_robot"]

#: What a robot id may be: 1–64 letters, digits, ``.``, ``_`` or ``-``.
ROBOT_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")


def check_robot_id(value: object, source: str = "--robot-id") -> str:
    """``value`` if it is a valid robot id, else :class:`~trusbot.errors.ConfigError`.

    >>> check_robot_id("trus-1")
    'trus-1'
    >>> check_robot_id("my robot")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    trusbot.errors.ConfigError: --robot-id 'my robot' is not a robot id: 1-64 letters, digits, ...
    """
    if not isinstance(value, str) or not ROBOT_ID.fullmatch(value):
        raise ConfigError(f"{source} {value!r} is not a robot id: 1-64 letters, digits, '.', '_' or '-', "
                          "starting with a letter or digit")
    return value


def config_robot_id(path: str | Path | None) -> str | None:
    """The ``[robot] id`` of a geometry TOML file, None without a file or without the key."""
    if path is None:
        return None
    return robot_id_from_mapping(load_toml(path, what="geometry file"), source=str(path))


def robot_id_from_mapping(data: dict[str, Any], source: str = "<geometry>") -> str | None:
    """The ``[robot] id`` of a geometry file's contents ``data``, None without the key.

    A :class:`~trusbot.errors.DataFileError` if ``[robot]`` is not a table of only ``id``, a
    :class:`~trusbot.errors.ConfigError` if the id is not one (:func:`check_robot_id`).
    """
    section = data.get("robot", {})
    if not isinstance(section, dict) or set(section) - {"id"}:
        raise DataFileError(source, "[robot] must be a table with only 'id' (the robot's name)",
                            column="robot")
    value = section.get("id")
    return None if value is None else check_robot_id(value, source=f"{source}: [robot] id")


def geometry_sha256(geometry: RobotGeometry) -> str:
    """SHA-256 of the geometry's numbers (canonical JSON of the dataclass, keys sorted).

    >>> geometry_sha256(RobotGeometry()) == geometry_sha256(RobotGeometry())
    True
    """
    text = json.dumps(dataclasses.asdict(geometry), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


@dataclass(frozen=True)
class DataRecord:
    """One data file a calibration was made from.

    Attributes
    ----------
    path : str
        The file as given on the command line.
    sha256 : str
        SHA-256 of its bytes (hex).
    tag : str or None
        Its ``# trusbot: ...`` tag line, None for a file without one.
    """

    path: str
    sha256: str
    tag: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"path": self.path, "sha256": self.sha256, "tag": self.tag}


def data_record(path: str | Path) -> DataRecord:
    """The :class:`DataRecord` of a data file (read with the CSV bounds)."""
    raw = read_bytes(path, max_bytes=MAX_CSV_BYTES, what="CSV file")
    tag = None
    for line in raw.decode("utf-8", errors="replace").lstrip("\ufeff").splitlines():
        if not line.lstrip().startswith("#"):
            break  # the tag line comes before the header
        if line.strip().startswith(TAG_PREFIX):
            tag = line.strip()
            break
    return DataRecord(path=str(path), sha256=hashlib.sha256(raw).hexdigest(), tag=tag)


@dataclass(frozen=True)
class Provenance:
    """Where a calibration came from (written as ``provenance`` in its file).

    Attributes
    ----------
    robot_id : str or None
        The robot's name; None when none was given (shown as "unknown robot").
    created : str
        When the file was made, ISO 8601 UTC to the second.
    trusbot_version : str
    geometry_sha256 : str
        :func:`geometry_sha256` of the geometry the errors modify.
    data : tuple of DataRecord
        The data files it was fitted to.
    chain : tuple of dict
        The calibrations it started from, nearest first (see the module docstring).
    """

    robot_id: str | None
    created: str
    trusbot_version: str
    geometry_sha256: str
    data: tuple[DataRecord, ...] = ()
    chain: tuple[dict, ...] = ()

    @classmethod
    def create(cls, *, robot_id: str | None, geometry: RobotGeometry, data_files: tuple[str, ...] = (),
               started_from: str | None = None, parent: Provenance | None = None) -> Provenance:
        """The provenance of a calibration made now.

        Parameters
        ----------
        robot_id : the robot's name; None takes the parent's
        geometry : the geometry the errors modify
        data_files : the data files fitted
        started_from : the ``--params`` file, if any; ``parent`` its provenance (None for a
            file without one)
        """
        from .. import __version__
        chain: tuple[dict, ...] = ()
        if started_from is not None:
            raw = read_bytes(started_from, max_bytes=MAX_JSON_BYTES, what="calibration file")
            entry: dict[str, Any] = {"path": str(started_from), "sha256": hashlib.sha256(raw).hexdigest()}
            if parent is not None:
                entry.update(robot_id=parent.robot_id, created=parent.created,
                             trusbot_version=parent.trusbot_version,
                             data=[d.to_dict() for d in parent.data])
            chain = (entry, *(parent.chain if parent is not None else ()))
        if robot_id is None and parent is not None:
            robot_id = parent.robot_id
        now = datetime.datetime.now(datetime.UTC).replace(microsecond=0)
        return cls(robot_id=robot_id, created=now.isoformat().replace("+00:00", "Z"),
                   trusbot_version=__version__, geometry_sha256=geometry_sha256(geometry),
                   data=tuple(data_record(p) for p in data_files), chain=chain)

    def to_dict(self) -> dict[str, Any]:
        return {"robot_id": self.robot_id, "created": self.created,
                "trusbot_version": self.trusbot_version, "geometry_sha256": self.geometry_sha256,
                "data": [d.to_dict() for d in self.data], "chain": [dict(c) for c in self.chain]}

    @classmethod
    def from_dict(cls, doc: Any, source: str = "<calibration>") -> Provenance:
        """Check and read the ``provenance`` object of a calibration file.

        Raises
        ------
        DataFileError
            Not an object, a field of the wrong type, an invalid robot id.
        """
        def bad(field: str, expected: str) -> DataFileError:
            return DataFileError(source, f"'provenance.{field}' must be {expected}", column=f"provenance.{field}")

        if not isinstance(doc, dict):
            raise DataFileError(source, "'provenance' must be an object", column="provenance")
        robot_id = doc.get("robot_id")
        if robot_id is not None:
            check_robot_id_in_file(robot_id, source)
        for key in ("created", "trusbot_version", "geometry_sha256"):
            if not isinstance(doc.get(key), str):
                raise bad(key, "a string")
        data = doc.get("data", [])
        if not isinstance(data, list) or not all(
                isinstance(d, dict) and isinstance(d.get("path"), str) and isinstance(d.get("sha256"), str)
                and isinstance(d.get("tag"), (str, type(None))) for d in data):
            raise bad("data", "a list of {path, sha256, tag}")
        chain = doc.get("chain", [])
        if not isinstance(chain, list) or not all(
                isinstance(c, dict) and isinstance(c.get("path"), str) and isinstance(c.get("sha256"), str)
                for c in chain):
            raise bad("chain", "a list of {path, sha256, ...}")
        return cls(robot_id=robot_id, created=doc["created"], trusbot_version=doc["trusbot_version"],
                   geometry_sha256=doc["geometry_sha256"],
                   data=tuple(DataRecord(d["path"], d["sha256"], d.get("tag")) for d in data),
                   chain=tuple(chain))

    def describe(self) -> str:
        """``robot trus-1, made 2026-12-19T20:31:07Z by trusbot 0.1.0``."""
        robot = f"robot {self.robot_id}" if self.robot_id else "unknown robot"
        return f"{robot}, made {self.created} by trusbot {self.trusbot_version}"


def check_robot_id_in_file(value: object, source: str) -> str:
    """A robot id read from a file: invalid ones are a :class:`~trusbot.errors.DataFileError`."""
    try:
        return check_robot_id(value, source="provenance.robot_id")
    except ConfigError as exc:
        raise DataFileError(source, str(exc), column="provenance.robot_id") from None


def check_robot(calibration_robot: str | None, robot: str | None, path: str, *,
                allow_other: bool = False) -> None:
    """Refuse a calibration of another robot (:class:`~trusbot.errors.OtherRobotError`).

    Only two known, different ids are refused: a file without provenance, or no robot id in
    use, cannot be compared (the commands print "unknown robot" then).

    >>> check_robot("trus-1", "trus-1", "cal.json")
    >>> check_robot(None, "trus-1", "old.json")
    >>> check_robot("trus-2", "trus-1", "cal.json")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    trusbot.errors.OtherRobotError: cal.json is a calibration of robot trus-2, not of robot trus-1 ...
    """
    if allow_other or calibration_robot is None or robot is None or calibration_robot == robot:
        return
    raise OtherRobotError(f"{path} is a calibration of robot {calibration_robot}, not of robot {robot} "
                          "(the robot in use: --robot-id or [robot] id of --config); "
                          "--allow-other-robot uses it all the same",
                          calibration_robot=calibration_robot, robot=robot)
